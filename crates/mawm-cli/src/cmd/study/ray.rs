//! The Ray executor: each unfinished run of a study as one Ray task with `num_cpus` (its
//! libtorch threads) and `num_gpus` resources, on an existing cluster (`--ray-address`) or on
//! a private local one started for the study.
//!
//! What a run is — its `mawm train` arguments, resume or fresh start, its log — is decided here
//! exactly as for the local executor ([`super::local::prepare`]); the Python driver
//! (`python/mawm_bridge/ray_study.py`, embedded in the binary) only places the runs and reports
//! one JSON line per ended run. Every node must see the study directory and the binary at the
//! same paths (a shared filesystem).

use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use super::local::{self, Outcome};
use super::plan::Plan;

/// The driver, kept in the binary so that it always matches the task format below.
const DRIVER: &str = include_str!("../../../../../python/mawm_bridge/ray_study.py");

/// Where and with what resources the runs go.
#[derive(Debug, Clone)]
pub struct RayOptions {
    /// An existing cluster (`auto`, `host:port`, `ray://…`); none starts a local one.
    pub address: Option<String>,
    pub cpus_per_run: usize,
    pub gpus_per_run: f64,
    /// CPUs and GPUs of a local cluster.
    pub local_cpus: usize,
    pub local_gpus: usize,
}

/// One run as the driver receives it.
#[derive(Debug, Serialize)]
struct Task {
    index: usize,
    argv: Vec<String>,
    env: HashMap<String, String>,
    cwd: PathBuf,
    log: PathBuf,
    num_cpus: usize,
    num_gpus: f64,
}

/// One line of the driver's output.
#[derive(Debug, Deserialize)]
struct Ended {
    index: usize,
    #[serde(default)]
    code: Option<i32>,
    #[serde(default)]
    secs: f64,
    #[serde(default)]
    state: Option<String>,
    #[serde(default)]
    error: Option<String>,
}

/// The venv's Python, with Ray importable: its version, or what to run to get it.
pub fn check(python: &Path) -> Result<String> {
    let out = Command::new(python)
        .args(["-c", "import ray; print(ray.__version__)"])
        .output()
        .with_context(|| format!("starting {}", python.display()))?;
    if !out.status.success() {
        bail!(
            "the ray executor needs Ray in the project venv ({}): run `make setup-ray` \
             (installs the pinned python/requirements-ray.txt), or use --executor local",
            python.display()
        );
    }
    Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// Runs the queued runs of `start` (from [`local::initial`]) as Ray tasks; one outcome per run, in plan
/// order, as [`local::run_all`].
#[allow(clippy::too_many_arguments)]
pub fn run_all(
    plan: &Plan,
    exe: &Path,
    python: &Path,
    device: &str,
    start: local::Initial,
    opts: &RayOptions,
    logs: &Path,
    stop: &Arc<AtomicBool>,
    on_line: &mut dyn FnMut(&str, usize),
) -> Result<Vec<Outcome>> {
    std::fs::create_dir_all(logs).with_context(|| format!("creating {}", logs.display()))?;
    let local::Initial {
        mut outcomes,
        queue,
    } = start;
    if queue.is_empty() {
        return Ok(outcomes);
    }
    let cwd = std::env::current_dir().context("reading the current directory")?;
    let mut tasks = Vec::new();
    // Each task's launch (resumed or fresh, log), for the lines its end gives.
    let mut launched = HashMap::new();
    for &i in &queue {
        let run = &plan.runs[i];
        match local::prepare(plan, run, device, logs) {
            Ok(l) => {
                launched.insert(i, (l.resumed, l.log.clone()));
                tasks.push(task(i, exe, l, &cwd, opts)?);
            }
            Err(e) => {
                outcomes[i] = Outcome::Failed {
                    error: format!("{e:#}"),
                };
                on_line(&local::line(run, &outcomes[i]), i);
            }
        }
    }
    let driver_log = logs.join("ray-driver.log");
    let stop_file = plan.root.join("ray-stop");
    let mut driver = spawn_driver(plan, python, &tasks, opts, &cwd, &driver_log, &stop_file)?;
    let stdout = driver.stdout.take().context("the Ray driver's stdout")?;
    let (tx, rx) = mpsc::channel::<String>();
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(|l| l.ok()) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let started = Instant::now();
    let ends = Ends {
        plan,
        launched: &launched,
        stop,
        stop_file: &stop_file,
    };
    ends.collect(&rx, &mut outcomes, on_line)?;
    let status = driver.wait().context("waiting for the Ray driver")?;
    reader.join().ok();
    if !status.success() {
        // Runs the driver never answered for: it failed (or was killed) around them.
        let why = format!(
            "the Ray driver exited with {status} after {:.0} s; end of {}:\n{}",
            started.elapsed().as_secs_f64(),
            driver_log.display(),
            local::tail(&driver_log, 8)
        );
        for t in &tasks {
            if outcomes[t.index] == Outcome::Pending && !stop.load(Ordering::SeqCst) {
                outcomes[t.index] = Outcome::Failed { error: why.clone() };
                on_line(
                    &local::line(&plan.runs[t.index], &outcomes[t.index]),
                    t.index,
                );
            }
        }
    }
    Ok(outcomes)
}

/// What reading the driver's lines needs: the runs, their launches, the stop flag and the
/// stop file that passes it on to the tasks.
struct Ends<'a> {
    plan: &'a Plan,
    launched: &'a HashMap<usize, (bool, PathBuf)>,
    stop: &'a AtomicBool,
    stop_file: &'a Path,
}

impl Ends<'_> {
    /// Reads the driver's lines until it closes its stdout, settling each run's outcome; a
    /// stop (Ctrl-C) is forwarded to every task once, through the stop file.
    fn collect(
        &self,
        rx: &mpsc::Receiver<String>,
        outcomes: &mut [Outcome],
        on_line: &mut dyn FnMut(&str, usize),
    ) -> Result<()> {
        let mut forwarded = false;
        loop {
            if self.stop.load(Ordering::SeqCst) && !forwarded {
                // Every task watches the stop file and passes SIGINT to its `mawm train`.
                std::fs::write(self.stop_file, b"")
                    .with_context(|| format!("creating {}", self.stop_file.display()))?;
                forwarded = true;
            }
            let line = match rx.recv_timeout(Duration::from_millis(200)) {
                Ok(l) => l,
                Err(mpsc::RecvTimeoutError::Timeout) => continue,
                Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(()),
            };
            let Ok(e) = serde_json::from_str::<Ended>(&line) else {
                continue; // not ours (a library printing to stdout)
            };
            let index = e.index;
            let (Some(run), Some((resumed, log))) =
                (self.plan.runs.get(index), self.launched.get(&index))
            else {
                continue;
            };
            if let Some(o) = outcome_of(e, *resumed, log, self.stop.load(Ordering::SeqCst)) {
                outcomes[index] = o;
                on_line(&local::line(run, &outcomes[index]), index);
            }
        }
    }
}

/// The Ray task of run `index`: its `mawm train` command line, threads, log and resources.
fn task(
    index: usize,
    exe: &Path,
    launch: local::Launch,
    cwd: &Path,
    opts: &RayOptions,
) -> Result<Task> {
    let exe = exe
        .to_str()
        .with_context(|| format!("{} is not UTF-8", exe.display()))?
        .to_string();
    Ok(Task {
        index,
        argv: std::iter::once(exe).chain(launch.args).collect(),
        env: HashMap::from([("MAWM_THREADS".to_string(), opts.cpus_per_run.to_string())]),
        cwd: cwd.to_path_buf(),
        log: cwd.join(&launch.log),
        num_cpus: opts.cpus_per_run,
        num_gpus: opts.gpus_per_run,
    })
}

/// Writes the task file and starts the Ray driver on it (stdout piped: one JSON line per ended
/// task; stderr to `driver_log`), with no stop file left from an earlier session.
fn spawn_driver(
    plan: &Plan,
    python: &Path,
    tasks: &[Task],
    opts: &RayOptions,
    cwd: &Path,
    driver_log: &Path,
    stop_file: &Path,
) -> Result<std::process::Child> {
    let task_file = plan.root.join("ray-tasks.json");
    std::fs::write(&task_file, serde_json::to_string_pretty(tasks)?)
        .with_context(|| format!("writing {}", task_file.display()))?;
    let err = std::fs::File::create(driver_log)
        .with_context(|| format!("creating {}", driver_log.display()))?;
    if stop_file.exists() {
        std::fs::remove_file(stop_file)
            .with_context(|| format!("removing the old {}", stop_file.display()))?;
    }
    let mut cmd = Command::new(python);
    cmd.arg("-c").arg(DRIVER).arg(&task_file);
    cmd.arg("--stop-file").arg(cwd.join(stop_file));
    match &opts.address {
        Some(a) => {
            cmd.args(["--address", a]);
        }
        None => {
            cmd.args(["--num-cpus", &opts.local_cpus.to_string()]);
            cmd.args(["--num-gpus", &opts.local_gpus.to_string()]);
        }
    }
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(err)
        .spawn()
        .with_context(|| format!("starting the Ray driver with {}", python.display()))
}

/// A run's outcome from the driver's line for its task; `None` for a line that settles
/// nothing. While stopping, a task that ended any other way than finishing was interrupted.
fn outcome_of(e: Ended, resumed: bool, log: &Path, stopping: bool) -> Option<Outcome> {
    Some(match (e.code, e.state.as_deref(), e.error) {
        (Some(0), _, _) => Outcome::Finished {
            secs: e.secs,
            resumed,
        },
        (Some(130), _, _) => Outcome::Interrupted,
        (_, Some("pending"), _) => Outcome::Pending,
        (_, _, Some(_)) | (Some(_), _, _) if stopping => Outcome::Interrupted,
        (Some(code), _, _) => local::failed(&format!("exit status {code}"), log),
        (None, _, Some(err)) => Outcome::Failed {
            error: format!("Ray task failed: {err}"),
        },
        (None, _, None) => return None,
    })
}

/// The project venv's interpreter, which runs the Ray driver.
#[cfg(feature = "python")]
pub fn venv_python() -> Result<std::path::PathBuf> {
    Ok(mawm_py::ProjectPython::locate()?
        .venv
        .join("bin")
        .join("python"))
}

/// The project venv's interpreter (`$MAWM_VENV`, the build's `.venv`, or `./.venv`), which runs
/// the Ray driver; a build without the bridge still finds it.
#[cfg(not(feature = "python"))]
pub fn venv_python() -> Result<std::path::PathBuf> {
    let mut c: Vec<std::path::PathBuf> = Vec::new();
    if let Some(v) = std::env::var_os("MAWM_VENV") {
        c.push(v.into());
    }
    if let Some(root) = option_env!("MAWM_PROJECT_ROOT") {
        c.push(std::path::Path::new(root).join(".venv"));
    }
    c.push(".venv".into());
    c.into_iter()
        .map(|v| v.join("bin").join("python"))
        .find(|p| p.exists())
        .ok_or_else(|| {
            anyhow::anyhow!("no project venv found for the Ray executor; run `make setup-ray`")
        })
}
