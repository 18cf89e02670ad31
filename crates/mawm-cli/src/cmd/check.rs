//! `mawm check RUN`: every file of a run directory against what was written — each
//! checkpoint's manifest and tensors, every replay segment, the `latest` pointer (by their
//! checksums) and the MCAP logs (their summary sections) — as a table; exit status 1 on damage.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Result};
use clap::Args;
use mawm_core::checkpoint::verify_root;
use mawm_core::checkpoint::FileCheck;
use mawm_core::checkpoint::FileStatus;
use serde::Serialize;

#[derive(Args, Debug)]
pub(crate) struct CheckArgs {
    /// The run directory.
    run: PathBuf,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// What `mawm check` examines.
#[derive(Debug)]
pub(crate) struct CheckPlan {
    pub(crate) run: PathBuf,
    pub(crate) json: bool,
}

/// The outcome for the run directory.
#[derive(Debug, Serialize)]
pub(crate) struct CheckReport {
    pub(crate) run: String,
    pub(crate) files: Vec<FileCheck>,
    pub(crate) damaged: usize,
    pub(crate) unverified: usize,
}

/// A run directory (with `checkpoint/`) or a checkpoint root itself.
pub(crate) fn resolve(run: &Path, json: bool) -> Result<CheckPlan> {
    if !run.is_dir() {
        bail!("{} is not a directory; pass a run directory", run.display());
    }
    if !run.join("checkpoint").is_dir() && !run.join("latest").exists() {
        bail!(
            "{} has no checkpoint/ (is it a mawm run directory?)",
            run.display()
        );
    }
    Ok(CheckPlan {
        run: run.to_path_buf(),
        json,
    })
}

pub(crate) fn check(a: CheckArgs) -> Result<ExitCode> {
    let (run, json) = (a.run.as_path(), a.json);
    let plan = resolve(run, json)?;
    let report = execute(&plan)?;
    if plan.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print_table(&report);
    }
    Ok(if report.damaged > 0 {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// Checks the checkpoint root and the logs.
pub(crate) fn execute(plan: &CheckPlan) -> Result<CheckReport> {
    let (root, prefix) = if plan.run.join("checkpoint").is_dir() {
        (plan.run.join("checkpoint"), "checkpoint/")
    } else {
        (plan.run.clone(), "")
    };
    let mut files: Vec<FileCheck> = verify_root(&root)?
        .into_iter()
        .map(|mut f| {
            f.file = format!("{prefix}{}", f.file);
            f
        })
        .collect();
    let mut logs: Vec<PathBuf> = std::fs::read_dir(&plan.run)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    logs.sort();
    for log in logs {
        files.push(FileCheck {
            file: log
                .file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().to_string()),
            holds: "the training log (MCAP)".into(),
            status: log_status(&log),
        });
    }
    let count = |f: fn(&FileStatus) -> bool| files.iter().filter(|c| f(&c.status)).count();
    Ok(CheckReport {
        run: plan.run.display().to_string(),
        damaged: count(|s| matches!(s, FileStatus::Damaged(_))),
        unverified: count(|s| matches!(s, FileStatus::Unverified)),
        files,
    })
}

/// A finished log ends with a summary section whose records check out; a log without one was
/// cut short by a kill (its messages up to there are readable: not damage).
fn log_status(path: &Path) -> FileStatus {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) => return FileStatus::Damaged(format!("cannot read it: {e}")),
    };
    if !bytes.starts_with(mcap::MAGIC) {
        return FileStatus::Damaged("not an MCAP file (no magic bytes)".into());
    }
    match mcap::Summary::read(&bytes) {
        Ok(Some(_)) => FileStatus::Verified,
        Ok(None) => FileStatus::Unverified,
        Err(e) => FileStatus::Damaged(format!("its summary section does not read: {e}")),
    }
}

fn print_table(r: &CheckReport) {
    let width = r
        .files
        .iter()
        .map(|f| f.file.len())
        .max()
        .unwrap_or(4)
        .max(4);
    println!("{:<width$}  {:<9}  holds / why", "file", "status");
    for f in &r.files {
        let (status, why) = match &f.status {
            FileStatus::Verified => ("ok", f.holds.clone()),
            FileStatus::Unverified => (
                "unchecked",
                if f.holds.contains("MCAP") {
                    format!(
                        "{} — no summary section: the run was stopped before closing it",
                        f.holds
                    )
                } else {
                    format!(
                        "{} — written without a checksum: cannot be verified",
                        f.holds
                    )
                },
            ),
            FileStatus::Damaged(why) => ("DAMAGED", format!("{} — {why}", f.holds)),
        };
        println!("{:<width$}  {status:<9}  {why}", f.file);
    }
    println!(
        "{}: {} files, {} damaged, {} unchecked",
        r.run,
        r.files.len(),
        r.damaged,
        r.unverified
    );
    if r.damaged > 0 {
        println!(
            "`mawm train --resume {}` resumes from the newest checkpoint that verifies (add --allow-replay-loss to go on without a damaged replay segment's steps)",
            r.run
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mawm_core::checkpoint::commit;
    use mawm_core::checkpoint::Manifest;
    use mawm_core::tch::Tensor;

    #[test]
    fn a_damaged_file_is_reported_and_fails_the_check() {
        let tmp = tempfile::tempdir().unwrap();
        let run = tmp.path().join("run");
        let root = run.join("checkpoint");
        let t = vec![("x".to_string(), Tensor::from_slice(&[1.0f32; 256]))];
        for step in [10, 20] {
            commit(
                &root,
                step,
                &t,
                Manifest::new(serde_json::Value::Null),
                None,
                3,
            )
            .unwrap();
        }
        std::fs::write(run.join("log.mcap"), b"not a log").unwrap();
        let plan = resolve(&run, false).unwrap();
        let r = execute(&plan).unwrap();
        // latest, 2 × (manifest, tensors), the log.
        assert_eq!(r.files.len(), 6, "{:?}", r.files);
        assert_eq!(r.damaged, 1, "only the log: {:?}", r.files);
        std::fs::remove_file(run.join("log.mcap")).unwrap();
        let tensors = root.join("step-0000020/tensors.safetensors");
        let mut b = std::fs::read(&tensors).unwrap();
        let last = b.len() - 1;
        b[last] ^= 0x10;
        std::fs::write(&tensors, b).unwrap();
        let r = execute(&plan).unwrap();
        let bad: Vec<&str> = r
            .files
            .iter()
            .filter(|f| matches!(f.status, FileStatus::Damaged(_)))
            .map(|f| f.file.as_str())
            .collect();
        assert_eq!(bad, ["checkpoint/step-0000020/tensors.safetensors"]);
        assert!(resolve(&tmp.path().join("nowhere"), false).is_err());
        assert!(resolve(tmp.path(), false).is_err(), "not a run directory");
    }
}
