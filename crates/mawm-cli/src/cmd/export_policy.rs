//! `mawm export-policy`: the acting part of a run for `Policy::load`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::Args;

#[derive(Args, Debug)]
pub(crate) struct ExportPolicyArgs {
    /// A run directory (its newest checkpoint) or a checkpoint directory.
    run: PathBuf,
    /// The directory to write; must not exist yet.
    #[arg(long)]
    out: PathBuf,
}

/// Where the policy comes from and goes.
#[derive(Debug, PartialEq)]
pub(crate) struct ExportPlan {
    /// A checkpoint root (`RUN/checkpoint`) or one checkpoint directory.
    pub(crate) from: PathBuf,
    pub(crate) out: PathBuf,
}

/// `mawm export-policy`: [`resolve`], then [`execute`].
pub(crate) fn export_policy(a: ExportPolicyArgs) -> Result<ExitCode> {
    let (run, out) = (a.run.as_path(), a.out.as_path());
    execute(resolve(run, out)?)
}

/// A run directory means its `checkpoint/`; `out` must not exist yet (nothing is overwritten).
pub(crate) fn resolve(run: &Path, out: &Path) -> Result<ExportPlan> {
    if out.exists() {
        bail!("{} already exists; choose another --out", out.display());
    }
    if !run.is_dir() {
        bail!(
            "{} is not a directory; pass a run directory or a checkpoint directory",
            run.display()
        );
    }
    let from = if run.join("checkpoint").is_dir() {
        run.join("checkpoint")
    } else {
        run.to_path_buf()
    };
    Ok(ExportPlan {
        from,
        out: out.to_path_buf(),
    })
}

/// Writes the policy and says how large it is.
pub(crate) fn execute(plan: ExportPlan) -> Result<ExitCode> {
    let ExportPlan { from, out } = &plan;
    let n = mawm_core::agent::policy::export(from, out)
        .with_context(|| format!("exporting the policy of {}", from.display()))?;
    let bytes: u64 = std::fs::read_dir(out)?
        .filter_map(|e| e.ok()?.metadata().ok())
        .map(|m| m.len())
        .sum();
    println!(
        "wrote {n} tensors ({:.1} MiB) to {}; load it with mawm_core::agent::policy::Policy::load",
        bytes as f64 / 1048576.0,
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests;
