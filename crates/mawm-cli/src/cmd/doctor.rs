//! `mawm doctor`: what this installation can do, one line per check, each ✔ or ✘ with the
//! command that fixes it: libtorch (version, where it was loaded from, CUDA libraries, GPUs),
//! the Python side (venv, pins, the packages the bridge imports, Atari ROMs, headless DMC
//! rendering, OpenCV MOG2; `python/mawm_bridge/doctor.py`) and free disk where runs go.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use serde::{Deserialize, Serialize};
use serde_json::json;

#[derive(Args, Debug)]
pub(crate) struct DoctorArgs {
    /// Where runs go (its free disk is checked).
    #[arg(long, default_value = "runs")]
    dir: PathBuf,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// One finding.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Check {
    pub name: String,
    pub ok: bool,
    pub detail: String,
    /// The command that repairs it (failed checks).
    pub fix: Option<String>,
    /// A failed required check makes `doctor` exit with status 1.
    pub required: bool,
}

fn check(name: &str, r: Result<String, String>, fix: &str, required: bool) -> Check {
    let (ok, detail) = match r {
        Ok(d) => (true, d),
        Err(e) => (false, e),
    };
    Check {
        name: name.into(),
        ok,
        detail,
        fix: (!ok).then(|| fix.to_string()),
        required,
    }
}

/// The directory libtorch_cpu.so was loaded from (after a first tensor op).
fn libtorch_dir() -> Option<PathBuf> {
    let _ = tch::Tensor::zeros([1], (tch::Kind::Float, tch::Device::Cpu));
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    let path = maps.lines().find_map(|l| {
        l.split_whitespace()
            .last()
            .filter(|p| p.ends_with("libtorch_cpu.so"))
    })?;
    Path::new(path).parent().map(Path::to_path_buf)
}

fn libtorch() -> Result<String, String> {
    let dir = libtorch_dir().ok_or("libtorch_cpu.so is not loaded (is LD_LIBRARY_PATH set?)")?;
    // A torch wheel keeps its version next to lib/; a libtorch archive in build-version.
    let root = dir.parent().unwrap_or(&dir);
    let version = std::fs::read_to_string(root.join("version.py"))
        .ok()
        .and_then(|s| {
            s.lines().find_map(|l| {
                l.strip_prefix("__version__ = ")
                    .map(|v| v.trim_matches(['\'', '"']).to_string())
            })
        })
        .or_else(|| {
            std::fs::read_to_string(root.join("build-version"))
                .ok()
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown version".into());
    Ok(format!(
        "{version} from {}, {} threads",
        dir.display(),
        tch::get_num_threads()
    ))
}

fn cuda() -> Result<String, String> {
    let libs = libtorch_dir()
        .map(|d| d.join("libtorch_cuda.so").exists())
        .unwrap_or(false);
    let n = tch::Cuda::device_count();
    Ok(match (libs, n) {
        (_, n) if n > 0 => format!(
            "{n} GPU(s) visible, cuDNN {}",
            tch::Cuda::cudnn_is_available()
        ),
        (true, _) => "CUDA libraries present, no GPU visible (runs use the CPU)".into(),
        (false, _) => "CPU-only libtorch, no GPU (runs use the CPU)".into(),
    })
}

/// Free space on the file system that holds `dir` (or its nearest existing ancestor).
fn disk(dir: &Path) -> Result<String, String> {
    let mut at = dir.to_path_buf();
    while !at.exists() {
        at = match at.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
    }
    let c = std::ffi::CString::new(at.to_string_lossy().as_bytes()).map_err(|e| e.to_string())?;
    // SAFETY: statvfs fills the zeroed struct for a NUL-terminated path.
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statvfs(c.as_ptr(), &mut s) } != 0 {
        return Err(format!(
            "statvfs({}) failed: {}",
            at.display(),
            std::io::Error::last_os_error()
        ));
    }
    let free = s.f_bavail as f64 * s.f_frsize as f64 / (1u64 << 30) as f64;
    let text = format!(
        "{free:.1} GiB free for {} (a paper-size run's replay and checkpoints need ≈ 15–30 GiB)",
        dir.display()
    );
    if free < 2.0 {
        Err(text)
    } else {
        Ok(text)
    }
}

#[cfg(feature = "python")]
/// Runs `f` with the process's stdout sent to stderr: native libraries the checks load (the
/// ALE) print banners on stdout, which must stay one JSON object with `--json`.
fn stdout_to_stderr<T>(f: impl FnOnce() -> T) -> T {
    use std::io::Write;
    let _ = std::io::stdout().flush();
    // SAFETY: plain descriptor duplication on the process's own standard streams.
    let saved = unsafe { libc::dup(1) };
    if saved >= 0 {
        unsafe { libc::dup2(2, 1) };
    }
    let out = f();
    if saved >= 0 {
        // C stdio buffers what the libraries printed; flush it to stderr before restoring.
        unsafe {
            libc::fflush(std::ptr::null_mut());
            libc::dup2(saved, 1);
            libc::close(saved);
        }
    }
    out
}

#[cfg(not(feature = "python"))]
fn python() -> Vec<Check> {
    vec![check(
        "python bridge",
        Err("this mawm was built without the `python` feature: Rust environments only".into()),
        "cargo build --release -p mawm-cli (default features)",
        false,
    )]
}

#[cfg(feature = "python")]
fn python() -> Vec<Check> {
    let root = option_env!("MAWM_PROJECT_ROOT").unwrap_or(".");
    match stdout_to_stderr(|| mawm_py::bridge::call_doctor(root)) {
        Ok(v) => serde_json::from_value::<Vec<Check>>(v).unwrap_or_else(|e| {
            vec![check(
                "python checks",
                Err(format!("unreadable report: {e}")),
                "make setup",
                true,
            )]
        }),
        Err(e) => vec![check(
            "python bridge",
            Err(e.to_string()),
            "make setup",
            true,
        )],
    }
}

/// Every check, in display order.
pub fn run(runs_dir: &Path) -> Vec<Check> {
    let mut v = vec![
        check(
            "libtorch",
            libtorch(),
            "make setup (links the venv's torch wheel)",
            true,
        ),
        check(
            "CUDA",
            cuda(),
            "install a CUDA build of torch and a driver",
            false,
        ),
        check(
            "disk",
            disk(runs_dir),
            "free space, or write runs elsewhere with --out",
            true,
        ),
    ];
    v.extend(python());
    v
}

pub fn print(checks: &[Check]) {
    for c in checks {
        let mark = if c.ok { "✔" } else { "✘" };
        let opt = if c.required { "" } else { " (optional)" };
        println!("{mark} {}{opt}: {}", c.name, c.detail);
        if let Some(f) = &c.fix {
            println!("    fix: {f}");
        }
    }
}

/// `mawm doctor`: every check, as a list or one JSON object; exit status 1 if a required one
/// fails.
pub(crate) fn doctor(a: DoctorArgs) -> Result<ExitCode> {
    let checks = run(&a.dir);
    let ok = checks.iter().all(|c| c.ok || !c.required);
    if a.json {
        println!(
            "{}",
            serde_json::to_string(&json!({ "ok": ok, "checks": checks }))?
        );
    } else {
        print(&checks);
    }
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
