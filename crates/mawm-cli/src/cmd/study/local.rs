//! The local executor: a study's runs as `mawm train` child processes, a few at a time.
//!
//! Each run is an ordinary run directory. A run whose directory holds `summary.json` is
//! finished and skipped; one with a checkpoint is resumed (`mawm train --resume`); one that
//! started but never wrote a checkpoint is started again. A run that fails is reported with the
//! end of its log and does not stop the others. SIGINT/SIGTERM stops the study: the runs in
//! flight are interrupted (each writes its checkpoint) and nothing new starts.

use std::collections::VecDeque;
use std::fs::OpenOptions;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use super::plan::{Plan, RunSpec};

/// How many runs at once and with how many libtorch threads each.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Slots {
    pub jobs: usize,
    pub threads_per_run: usize,
}

impl Slots {
    /// Fills the machine: by default one thread per run and one run per core (a run's update
    /// is too small to use two cores well, and two runs use both fully); `--jobs` alone splits
    /// the cores among the runs, `--threads-per-run` alone fits as many runs as there are cores.
    pub fn for_machine(cores: usize, jobs: Option<usize>, threads: Option<usize>) -> Self {
        let cores = cores.max(1);
        match (jobs, threads) {
            (Some(j), Some(t)) => Self {
                jobs: j.max(1),
                threads_per_run: t.max(1),
            },
            (Some(j), None) => Self {
                jobs: j.max(1),
                threads_per_run: (cores / j.max(1)).max(1),
            },
            (None, Some(t)) => Self {
                jobs: (cores / t.max(1)).max(1),
                threads_per_run: t.max(1),
            },
            (None, None) => Self {
                jobs: cores,
                threads_per_run: 1,
            },
        }
    }
}

/// Where a run stands before the study starts it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    Finished,
    Resume,
    Fresh,
}

/// What a run's directory says about it.
pub fn start_of(dir: &Path) -> Start {
    if dir.join("summary.json").exists() {
        Start::Finished
    } else if mawm_core::checkpoint::has_checkpoint(&dir.join("checkpoint")) {
        Start::Resume
    } else {
        Start::Fresh
    }
}

/// The end of one run in this invocation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum Outcome {
    /// Finished before this invocation.
    Skipped,
    Finished {
        secs: f64,
        resumed: bool,
    },
    Failed {
        error: String,
    },
    /// Stopped by the user; resumes from its checkpoint next time.
    Interrupted,
    /// Not started (the study was stopped first).
    Pending,
    /// Left out of this invocation by `--env`/`--variant`.
    NotSelected,
}

/// One line of `status.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunStatus {
    pub env: String,
    pub variant: String,
    pub seed: u64,
    #[serde(flatten)]
    pub outcome: Outcome,
}

struct InFlight {
    index: usize,
    child: Child,
    started: Instant,
    resumed: bool,
    log: PathBuf,
}

/// Runs the queued runs of `start` (from [`initial`]) with `exe` (the `mawm` binary). Returns
/// one outcome per run, in plan order; `on_line` receives one line per run that ends.
#[allow(clippy::too_many_arguments)]
pub fn run_all(
    plan: &Plan,
    exe: &Path,
    device: &str,
    start: Initial,
    slots: Slots,
    logs: &Path,
    stop: &Arc<AtomicBool>,
    on_line: &mut dyn FnMut(&str, usize),
) -> Result<Vec<Outcome>> {
    std::fs::create_dir_all(logs).with_context(|| format!("creating {}", logs.display()))?;
    let Initial {
        mut outcomes,
        mut queue,
    } = start;
    let mut running: Vec<InFlight> = Vec::new();
    let mut forwarded = false;
    loop {
        if stop.load(Ordering::SeqCst) {
            queue.clear();
            if !forwarded {
                // A terminal's Ctrl-C reaches the children too; a SIGTERM to the study does
                // not: pass it on so each run writes its checkpoint.
                for r in &running {
                    interrupt(&r.child);
                }
                forwarded = true;
            }
        }
        while running.len() < slots.jobs {
            let Some(i) = queue.pop_front() else { break };
            let run = &plan.runs[i];
            let started = prepare(plan, run, device, logs)
                .and_then(|l| Ok((spawn(exe, &l, slots.threads_per_run)?, l)));
            match started {
                Ok((child, l)) => running.push(InFlight {
                    index: i,
                    child,
                    started: Instant::now(),
                    resumed: l.resumed,
                    log: l.log,
                }),
                Err(e) => {
                    outcomes[i] = Outcome::Failed {
                        error: format!("{e:#}"),
                    };
                    on_line(&line(run, &outcomes[i]), i);
                }
            }
        }
        if running.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
        let mut k = 0;
        while k < running.len() {
            match running[k].child.try_wait() {
                Ok(Some(status)) => {
                    let r = running.swap_remove(k);
                    let run = &plan.runs[r.index];
                    outcomes[r.index] = if status.success() {
                        Outcome::Finished {
                            secs: r.started.elapsed().as_secs_f64(),
                            resumed: r.resumed,
                        }
                    } else if status.code() == Some(130) || stop.load(Ordering::SeqCst) {
                        // 130: it wrote its checkpoint. A run that dies otherwise while the
                        // study is being stopped (e.g. signalled before its handler was up)
                        // counts as interrupted too: the next pass resumes or restarts it.
                        Outcome::Interrupted
                    } else {
                        failed(&status.to_string(), &r.log)
                    };
                    on_line(&line(run, &outcomes[r.index]), r.index);
                }
                Ok(None) => k += 1,
                Err(e) => return Err(e).context("waiting for a run"),
            }
        }
    }
    Ok(outcomes)
}

/// How one run is started: its `mawm` arguments and its log file. Preparing it clears the
/// directory of a run that was killed before its first checkpoint (nothing in it to keep).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Launch {
    pub args: Vec<String>,
    pub resumed: bool,
    pub log: PathBuf,
}

/// Where a run's output goes (`logs/<env>.<variant>.seed-<seed>.log`).
pub fn log_of(logs: &Path, run: &RunSpec) -> PathBuf {
    logs.join(format!(
        "{}.{}.seed-{}.log",
        super::plan::dir_name(&run.env),
        run.variant,
        run.seed
    ))
}

pub fn prepare(plan: &Plan, run: &RunSpec, device: &str, logs: &Path) -> Result<Launch> {
    let variant = plan
        .variant(&run.variant)
        .with_context(|| format!("variant `{}` missing from the plan", run.variant))?;
    let dir = plan.dir_of(run);
    let dir_s = dir
        .to_str()
        .with_context(|| format!("run directory {} is not UTF-8", dir.display()))?
        .to_string();
    let resumed = start_of(&dir) == Start::Resume;
    let steps = run.steps.to_string();
    let mut args: Vec<String> = Vec::new();
    // An offline study's budget is in updates.
    let budget = if plan.offline.is_some() {
        "--updates"
    } else {
        "--steps"
    };
    if resumed {
        args.extend(["train".into(), "--resume".into(), dir_s]);
        args.extend([budget.into(), steps, "--device".into(), device.into()]);
    } else {
        if dir.exists() {
            std::fs::remove_dir_all(&dir)
                .with_context(|| format!("clearing the unfinished {}", dir.display()))?;
        }
        if let Some(parent) = dir.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
        }
        args.extend(["train".into(), "--out".into(), dir_s]);
        match &plan.offline {
            Some(o) => {
                let path = |p: PathBuf| p.to_string_lossy().to_string();
                args.extend(["--offline".into(), path(o.data_of(&run.env))]);
                if let Some(h) = o.heldout_of(&run.env) {
                    args.extend(["--eval-data".into(), path(h)]);
                }
                for (_, h) in o.shifted_heldouts_of(&run.env) {
                    args.extend(["--eval-data".into(), path(h)]);
                }
            }
            None => args.extend(["--env".into(), run.env.clone()]),
        }
        args.extend(["--preset".into(), variant.preset.clone()]);
        args.extend(["--mode".into(), variant.mode.to_string()]);
        args.extend(["--seed".into(), run.seed.to_string(), budget.into(), steps]);
        args.extend(["--device".into(), device.into()]);
        for s in &variant.set {
            args.extend(["--set".into(), s.clone()]);
        }
    }
    Ok(Launch {
        args,
        resumed,
        log: log_of(logs, run),
    })
}

/// Where a study stands before anything starts: every run's outcome so far (finished ones
/// skipped, unselected ones left out, the rest pending) and the pending ones in plan order.
#[derive(Debug, Clone)]
pub struct Initial {
    pub outcomes: Vec<Outcome>,
    pub queue: VecDeque<usize>,
}

pub fn initial(plan: &Plan, selected: &[bool]) -> Initial {
    let mut outcomes = vec![Outcome::Pending; plan.runs.len()];
    let mut queue = VecDeque::new();
    for (i, r) in plan.runs.iter().enumerate() {
        if !selected.get(i).copied().unwrap_or(true) {
            outcomes[i] = Outcome::NotSelected;
            continue;
        }
        match start_of(&plan.dir_of(r)) {
            Start::Finished => outcomes[i] = Outcome::Skipped,
            _ => queue.push_back(i),
        }
    }
    Initial { outcomes, queue }
}

/// A run that exited with `status` (other than a stop), with the end of its log.
pub fn failed(status: &str, log: &Path) -> Outcome {
    Outcome::Failed {
        error: format!("{status}; end of {}:\n{}", log.display(), tail(log, 6)),
    }
}

fn spawn(exe: &Path, launch: &Launch, threads: usize) -> Result<Child> {
    let out = OpenOptions::new()
        .create(true)
        .append(true)
        .open(&launch.log)
        .with_context(|| format!("opening {}", launch.log.display()))?;
    let err = out.try_clone().context("duplicating the log handle")?;
    Command::new(exe)
        .args(&launch.args)
        .env("MAWM_THREADS", threads.to_string())
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))
}

fn interrupt(child: &Child) {
    // SAFETY: sends a signal to our own child's pid; no memory is touched.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGINT);
    }
}

pub fn line(run: &RunSpec, o: &Outcome) -> String {
    let what = match o {
        Outcome::Finished { secs, resumed } => {
            format!(
                "finished in {:.0} s{}",
                secs,
                if *resumed { " (resumed)" } else { "" }
            )
        }
        Outcome::Failed { error } => format!("FAILED: {error}"),
        Outcome::Interrupted => "interrupted (resumes from its checkpoint)".into(),
        Outcome::Skipped => "already finished".into(),
        Outcome::Pending => "not started".into(),
        Outcome::NotSelected => "not selected".into(),
    };
    format!("{} / {} / seed {}: {what}", run.env, run.variant, run.seed)
}

/// The last `n` lines of a log file.
pub fn tail(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slots_fill_the_machine() {
        assert_eq!(
            Slots::for_machine(2, None, None),
            Slots {
                jobs: 2,
                threads_per_run: 1
            }
        );
        assert_eq!(
            Slots::for_machine(16, Some(4), None),
            Slots {
                jobs: 4,
                threads_per_run: 4
            }
        );
        assert_eq!(
            Slots::for_machine(16, None, Some(4)),
            Slots {
                jobs: 4,
                threads_per_run: 4
            }
        );
        assert_eq!(
            Slots::for_machine(2, Some(3), Some(1)),
            Slots {
                jobs: 3,
                threads_per_run: 1
            }
        );
        assert_eq!(
            Slots::for_machine(0, None, Some(8)),
            Slots {
                jobs: 1,
                threads_per_run: 8
            }
        );
    }
}
