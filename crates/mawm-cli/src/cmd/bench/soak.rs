//! `mawm bench soak`: SIGKILL a `tiny` training at random moments and resume it each time.
//! Most kills come a random 0–400 ms after the run passes a random agent step
//! after its last checkpoint (up to 1.5 checkpoint intervals later, or further so that the
//! kills spread over the whole run), so they land in prefill, updates, evaluations and log
//! writes; every third waits for a checkpoint write to begin (a partly
//! written `step-*` directory or replay segment appears) and kills it there. After every kill: the newest
//! checkpoint must open (manifest, tensor file), every MCAP log of the run must open, and the
//! work lost (steps reached − steps of the newest checkpoint) must be at most one checkpoint
//! interval. At the end the run must have reached its budget once with the counters and the
//! final evaluation of an uninterrupted run of the same seed (exact resume).
//!
//! With `--damage N`, after each of the first N kills (the rest before the final resume, where
//! kills came before the first checkpoint) one random file of the newest checkpoint
//! (its tensors, its manifest, the `latest` pointer, or one of its replay segments) gets random
//! bytes flipped, is truncated or is deleted. Every damage must be found by the run's check
//! (`mawm check`); a damaged replay segment or the only checkpoint that verifies is then put
//! back (no good checkpoint would remain), the rest are left for the next resume to fall back
//! over — and the run must still end as the uninterrupted one does.

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use mawm_core::checkpoint;
use mawm_core::internals::Rng;
use serde::Serialize;
use tch::Device;

/// Agent steps between checkpoints in the soak's configuration.
pub const CHECKPOINT_EVERY: u64 = 25;

#[derive(Debug, Clone)]
pub struct Plan {
    pub kills: usize,
    pub steps: u64,
    pub seed: u64,
    /// Where the runs go (a temporary directory by default).
    pub dir: Option<PathBuf>,
    /// Files to damage, one after each of the first `damage` kills.
    pub damage: usize,
}

/// One file the soak damaged and what the check made of it.
#[derive(Debug, Clone, Serialize)]
pub struct Damage {
    /// Relative to the run's checkpoint root.
    pub file: String,
    /// `flipped N bytes`, `truncated to N bytes` or `deleted`.
    pub how: String,
    /// The check reported this file as damaged.
    pub detected: bool,
    /// Put back afterwards (a replay segment).
    pub restored: bool,
}

/// What one kill found.
#[derive(Debug, Clone, Serialize)]
pub struct Kill {
    /// The agent step the run had reported when it was killed.
    pub reached: u64,
    /// The agent step of the newest checkpoint afterwards (0: none yet).
    pub checkpoint: u64,
    pub lost_steps: u64,
    /// A partly written checkpoint or segment was left behind (the kill hit a checkpoint write).
    pub during_checkpoint_write: bool,
    pub logs_opened: usize,
}

#[derive(Debug, Serialize)]
pub struct Report {
    pub kills: Vec<Kill>,
    pub steps: u64,
    pub checkpoint_every: u64,
    pub max_lost_steps: u64,
    pub kills_during_checkpoint_write: usize,
    pub unreadable_checkpoints: usize,
    pub unreadable_logs: usize,
    /// What `--damage` did.
    pub damages: Vec<Damage>,
    /// The final counters equal the uninterrupted run's, and so does the final evaluation.
    pub counters_match: bool,
    pub final_eval_matches: bool,
    pub reference_secs: f64,
    pub soak_secs: f64,
    pub passed: bool,
}

fn train_args(out_or_resume: &[&str], steps: u64, seed: u64) -> Vec<String> {
    let mut a: Vec<String> = vec!["train".into()];
    a.extend(out_or_resume.iter().map(|s| s.to_string()));
    for s in [
        "train.batch_size=4",
        "train.batch_length=16",
        "train.prefill=60",
        "train.pretrain=10",
        "train.eval_every=50",
        "train.eval_episodes=1",
        "train.log_every=10",
        "train.image_every=10",
        &format!("train.checkpoint_every={CHECKPOINT_EVERY}"),
    ] {
        // A resumed run keeps its checkpoint's configuration.
        if out_or_resume[0] == "--out" {
            a.extend(["--set".into(), s.to_string()]);
        }
    }
    if out_or_resume[0] == "--out" {
        a.extend([
            "--preset".into(),
            "tiny".into(),
            "--seed".into(),
            seed.to_string(),
            "--env".into(),
            "dot".into(),
        ]);
    }
    a.extend([
        "--steps".into(),
        steps.to_string(),
        "--device".into(),
        "cpu".into(),
    ]);
    a
}

/// Starts `mawm ARGS` with one thread and a progress line per agent step, and a thread that
/// keeps the last reported step in the returned counter.
fn spawn(args: &[String]) -> Result<(Child, Arc<AtomicU64>)> {
    let exe = std::env::current_exe().context("locating the mawm binary")?;
    let mut child = Command::new(exe)
        .args(args)
        .env("MAWM_THREADS", "1")
        .env("MAWM_PROGRESS_SECS", "0")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .context("starting mawm train")?;
    let step = Arc::new(AtomicU64::new(0));
    let s = step.clone();
    let err = child.stderr.take().context("the child's stderr")?;
    std::thread::spawn(move || {
        for line in BufReader::new(err).lines().map_while(|l| l.ok()) {
            if let Some(rest) = line.strip_prefix("step ") {
                if let Some(n) = rest.split('/').next().and_then(|n| n.parse().ok()) {
                    s.store(n, Ordering::SeqCst);
                }
            }
        }
    });
    Ok((child, step))
}

/// Hidden entries of the checkpoint root and its replay directory: what an interrupted write
/// leaves (until the next checkpoint removes it).
fn leftovers(root: &Path) -> BTreeSet<PathBuf> {
    let mut out = BTreeSet::new();
    for d in [root.to_path_buf(), root.join("replay")] {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            if e.file_name().to_string_lossy().starts_with('.') {
                out.insert(e.path());
            }
        }
    }
    out
}

fn logs_open(run: &Path) -> (usize, usize) {
    let (mut ok, mut bad) = (0, 0);
    for e in std::fs::read_dir(run).into_iter().flatten().flatten() {
        let p = e.path();
        if p.extension().is_some_and(|x| x == "mcap") {
            match crate::logs::mcap::read_log(&p, false) {
                Ok(_) => ok += 1,
                Err(_) => bad += 1,
            }
        }
    }
    (ok, bad)
}

fn summary(run: &Path) -> Result<serde_json::Value> {
    let p = run.join("summary.json");
    let s = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    Ok(serde_json::from_str(&s)?)
}

/// What the kills and damages of a soak did to its run.
#[derive(Default)]
struct Interruptions {
    kills: Vec<Kill>,
    unreadable_checkpoints: usize,
    unreadable_logs: usize,
    damages: Vec<Damage>,
    damaged_steps: BTreeSet<String>,
}

impl Interruptions {
    /// Damages one more checkpoint file of the run, if one is left to damage, and says so.
    fn damage(&mut self, run: &Path, rng: &mut Rng) -> Result<()> {
        if let Some(d) = damage_once(&run.join("checkpoint"), rng, &mut self.damaged_steps)? {
            let seen = if d.detected {
                "detected"
            } else {
                "NOT DETECTED"
            };
            eprintln!(
                "damage {}: {} {} — {seen}",
                self.damages.len() + 1,
                d.file,
                d.how
            );
            self.damages.push(d);
        }
        Ok(())
    }
}

/// Kills the soak run `plan.kills` times, damaging a checkpoint after each kill until
/// `plan.damage` are damaged.
fn interrupt(plan: &Plan, run: &Path) -> Result<Interruptions> {
    let mut rng = Rng::new(plan.seed ^ 0x50a6);
    let mut done = Interruptions::default();
    while done.kills.len() < plan.kills {
        let (k, ck_ok, bad_logs) =
            kill_once(plan, run, done.kills.len(), &mut rng, &done.damaged_steps)?;
        done.unreadable_checkpoints += usize::from(!ck_ok);
        done.unreadable_logs += bad_logs;
        done.kills.push(k);
        if done.damages.len() < plan.damage {
            done.damage(run, &mut rng)?;
        }
    }
    // Kills before the first checkpoint leave nothing to damage: the rest now, before the
    // final resume (a few tries: two flips of one byte can cancel).
    for _ in 0..3 * plan.damage {
        if done.damages.len() >= plan.damage {
            break;
        }
        done.damage(run, &mut rng)?;
    }
    Ok(done)
}

pub fn run(plan: &Plan) -> Result<Report> {
    anyhow::ensure!(
        plan.steps > 4 * CHECKPOINT_EVERY,
        "--steps must exceed {}",
        4 * CHECKPOINT_EVERY
    );
    anyhow::ensure!(
        plan.damage <= plan.kills,
        "--damage {} needs at least as many --kills (one damage after each kill)",
        plan.damage
    );
    let tmp = tempfile::tempdir_in(plan.dir.clone().unwrap_or_else(std::env::temp_dir))
        .context("creating the soak's directory")?;
    let reference = tmp.path().join("reference");
    let run = tmp.path().join("soak");
    let r = reference.to_string_lossy().to_string();

    eprintln!("uninterrupted reference run of {} steps…", plan.steps);
    let t0 = Instant::now();
    let (mut child, _) = spawn(&train_args(&["--out", &r], plan.steps, plan.seed))?;
    if !child.wait()?.success() {
        bail!("the reference run failed");
    }
    let reference_secs = t0.elapsed().as_secs_f64();
    let want = summary(&reference)?;

    let t1 = Instant::now();
    let mut done = interrupt(plan, &run)?;
    eprintln!("resuming to the end…");
    let (mut child, _) = spawn(&resume_or_start(plan, &run)?)?;
    if !child.wait()?.success() {
        bail!("the final resume failed");
    }
    let got = summary(&run)?;
    let (_, bad) = logs_open(&run);
    done.unreadable_logs += bad;
    let counters_match = got["summary"]["counters"] == want["summary"]["counters"]
        && got["summary"]["counters"]["env_steps"] == plan.steps;
    let final_eval_matches = got["summary"]["final_eval"] == want["summary"]["final_eval"];
    let Interruptions {
        kills,
        unreadable_checkpoints,
        unreadable_logs,
        damages,
        ..
    } = done;
    let max_lost_steps = kills.iter().map(|k| k.lost_steps).max().unwrap_or(0);
    let kills_during_checkpoint_write = kills.iter().filter(|k| k.during_checkpoint_write).count();
    let passed = counters_match
        && final_eval_matches
        && unreadable_checkpoints == 0
        && unreadable_logs == 0
        && max_lost_steps <= CHECKPOINT_EVERY
        && damages.len() == plan.damage
        && damages.iter().all(|d| d.detected);
    Ok(Report {
        kills,
        steps: plan.steps,
        checkpoint_every: CHECKPOINT_EVERY,
        max_lost_steps,
        kills_during_checkpoint_write,
        unreadable_checkpoints,
        unreadable_logs,
        damages,
        counters_match,
        final_eval_matches,
        reference_secs,
        soak_secs: t1.elapsed().as_secs_f64(),
        passed,
    })
}

/// `mawm train` arguments that continue the soak run from its checkpoint, or start it afresh
/// where it was killed before its first one (nothing to keep).
fn resume_or_start(plan: &Plan, run: &Path) -> Result<Vec<String>> {
    let s = run.to_string_lossy().to_string();
    if checkpoint::has_checkpoint(&run.join("checkpoint")) {
        return Ok(train_args(&["--resume", &s], plan.steps, plan.seed));
    }
    if run.exists() {
        std::fs::remove_dir_all(run)?;
    }
    Ok(train_args(&["--out", &s], plan.steps, plan.seed))
}

/// The step to kill at after the checkpoint at `from`, and whether the kill aims inside a
/// checkpoint write (every third kill).
fn kill_target(plan: &Plan, from: u64, done: usize, rng: &mut Rng) -> (u64, bool) {
    if done % 3 == 2 {
        let next = (from / CHECKPOINT_EVERY + 1) * CHECKPOINT_EVERY - 1;
        return (next.min(plan.steps - 1), true);
    }
    // Up to 1.5 intervals past the checkpoint, or further where the kills left must spread
    // over the rest of the run.
    let left = (plan.kills - done) as u64;
    let span = (CHECKPOINT_EVERY * 3 / 2).max((plan.steps - from) / (left + 1));
    ((from + 1 + rng.below(span)).min(plan.steps - 1), false)
}

/// Starts (or resumes) the run, SIGKILLs it at a random moment and checks what it left: the
/// kill, whether the newest checkpoint was readable, and the number of unreadable logs.
fn kill_once(
    plan: &Plan,
    run: &Path,
    done: usize,
    rng: &mut Rng,
    damaged: &BTreeSet<String>,
) -> Result<(Kill, bool, usize)> {
    let root = run.join("checkpoint");
    let args = resume_or_start(plan, run)?;
    let (target, in_write) = kill_target(
        plan,
        newest(&root, damaged).map_or(0, |(s, _)| s),
        done,
        rng,
    );
    let before = leftovers(&root);
    let (mut child, step) = spawn(&args)?;
    let started = Instant::now();
    while step.load(Ordering::SeqCst) < target {
        if child.try_wait()?.is_some() {
            bail!(
                "the run ended before kill {} (step {target} never came); pass a larger --steps",
                done + 1
            );
        }
        if started.elapsed() > Duration::from_secs(600) {
            let _ = child.kill();
            bail!("a soak run made no progress for 10 minutes");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    if in_write {
        // Poll for the write's temporary files; give up (and kill anyway) after 20 s.
        let t = Instant::now();
        while leftovers(&root).is_subset(&before) && t.elapsed() < Duration::from_secs(20) {
            if child.try_wait()?.is_some() {
                break;
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    } else {
        std::thread::sleep(Duration::from_millis(rng.below(400)));
    }
    let reached = step.load(Ordering::SeqCst);
    child.kill()?;
    child.wait()?;
    let during = !leftovers(&root).is_subset(&before);
    // A kill between a new checkpoint's rename and its `latest` (none before it) leaves no
    // pointer: the resume takes that complete checkpoint, nothing is unreadable.
    let no_pointer = !root.join("latest").exists();
    let (ck, ck_ok) = match newest(&root, damaged) {
        Some((step, _)) => (step, true),
        None if checkpoint::has_checkpoint(&root) && !no_pointer => {
            eprintln!("unreadable checkpoint after a kill");
            (0, false)
        }
        None => (0, true),
    };
    let (opened, bad_logs) = logs_open(run);
    let k = Kill {
        reached,
        checkpoint: ck,
        lost_steps: reached.saturating_sub(ck),
        during_checkpoint_write: during,
        logs_opened: opened,
    };
    eprintln!(
        "kill {}: at step {reached}, newest checkpoint {ck} (lost {}){}",
        done + 1,
        k.lost_steps,
        if during {
            ", during a checkpoint write"
        } else {
            ""
        }
    );
    Ok((k, ck_ok, bad_logs))
}

/// The agent step and directory of the checkpoint a resume continues from: the one `latest`
/// names, read whole; where the soak itself damaged that checkpoint or the pointer (names in
/// `damaged`), the newest that verifies, as the resume falls back to. `None` when there is
/// none to read (a kill's damage is then a failure of the soak).
fn newest(root: &Path, damaged: &BTreeSet<String>) -> Option<(u64, PathBuf)> {
    let ours = |dir: &Path| {
        dir.file_name()
            .is_some_and(|n| damaged.contains(&n.to_string_lossy().to_string()))
    };
    let dir = match checkpoint::locate(root) {
        Ok(loc) if !ours(&loc.dir) => loc.dir,
        Ok(_) => checkpoint::open_newest_good(root, Device::Cpu).ok()?.0.dir,
        // The pointer, or the checkpoint it names, damaged by the soak (a deleted manifest
        // makes `locate` fail), or no pointer yet.
        Err(_) if !damaged.is_empty() || !root.join("latest").exists() => {
            checkpoint::open_newest_good(root, Device::Cpu).ok()?.0.dir
        }
        Err(_) => return None,
    };
    match checkpoint::read_checkpoint(&dir, Device::Cpu) {
        Ok((m, _)) => Some((m.counters.get("env_steps").copied().unwrap_or(0), dir)),
        Err(e) => {
            eprintln!("unreadable checkpoint {}: {e}", dir.display());
            None
        }
    }
}

/// Damages one random file of the newest checkpoint under `root` (see the module docs) and
/// checks that [`checkpoint::verify_root`] reports it; `None` when there is no
/// checkpoint yet.
fn damage_once(
    root: &Path,
    rng: &mut Rng,
    damaged_steps: &mut BTreeSet<String>,
) -> Result<Option<Damage>> {
    use checkpoint::FileStatus;
    let Ok((at, manifest, _, _)) = checkpoint::open_newest_good(root, Device::Cpu) else {
        return Ok(None);
    };
    let step = at
        .dir
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let mut files = vec![
        "latest".to_string(),
        format!("{step}/manifest.json"),
        format!("{step}/tensors.safetensors"),
    ];
    files.extend(
        manifest
            .replay
            .iter()
            .flat_map(|ix| ix.segments.iter().map(|s| s.file.clone())),
    );
    files.retain(|f| root.join(f).is_file());
    let file = files[rng.below(files.len() as u64) as usize].clone();
    let path = root.join(&file);
    let backup = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    let how = match rng.below(3) {
        0 if !backup.is_empty() => {
            let mut b = backup.clone();
            let n = 1 + rng.below(8) as usize;
            for _ in 0..n {
                let i = rng.below(b.len() as u64) as usize;
                b[i] ^= 1 + rng.below(255) as u8;
            }
            std::fs::write(&path, b)?;
            format!("flipped {n} bytes")
        }
        1 if !backup.is_empty() => {
            let len = rng.below(backup.len() as u64);
            std::fs::write(&path, &backup[..len as usize])?;
            format!("truncated to {len} of {} bytes", backup.len())
        }
        _ => {
            std::fs::remove_file(&path)?;
            "deleted".to_string()
        }
    };
    // Two flips of one byte can cancel: then nothing was damaged (the next kill tries again).
    if std::fs::read(&path).is_ok_and(|b| b == backup) {
        return Ok(None);
    }
    let checks = checkpoint::verify_root(root)?;
    let reported = checks
        .iter()
        .any(|c| c.file == file && matches!(c.status, FileStatus::Damaged(_)));
    // Put back what no good checkpoint would survive: a replay segment (every checkpoint
    // lists it) or the only checkpoint that verifies.
    let restore =
        file.starts_with("replay/") || checkpoint::open_newest_good(root, Device::Cpu).is_err();
    if restore {
        std::fs::write(&path, &backup)?;
    } else if file == "latest" {
        damaged_steps.insert(file.clone());
    } else {
        damaged_steps.insert(step);
    }
    Ok(Some(Damage {
        file,
        how,
        detected: reported,
        restored: restore,
    }))
}

pub fn print(r: &Report) {
    println!(
        "{} kills of a {}-step tiny run (checkpoint every {}): max work lost {} steps, {} kills during a checkpoint write",
        r.kills.len(),
        r.steps,
        r.checkpoint_every,
        r.max_lost_steps,
        r.kills_during_checkpoint_write
    );
    println!(
        "unreadable checkpoints {}, unreadable logs {}; final counters equal the uninterrupted run's: {}, final evaluation: {}",
        r.unreadable_checkpoints, r.unreadable_logs, r.counters_match, r.final_eval_matches
    );
    if !r.damages.is_empty() {
        let found = r.damages.iter().filter(|d| d.detected).count();
        println!("damaged files {}, detected {found}:", r.damages.len());
        for d in &r.damages {
            println!(
                "  {} {}{} — {}",
                d.file,
                d.how,
                if d.restored { " (put back)" } else { "" },
                if d.detected {
                    "detected"
                } else {
                    "NOT DETECTED"
                }
            );
        }
    }
    println!(
        "reference run {:.0} s, soak {:.0} s — {}",
        r.reference_secs,
        r.soak_secs,
        if r.passed { "PASSED" } else { "FAILED" }
    );
}
