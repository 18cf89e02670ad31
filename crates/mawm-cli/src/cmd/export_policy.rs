//! `mawm export-policy`: the acting part of a run for `Policy::load`.

use std::path::Path;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};

pub(crate) fn export_policy(run: &Path, out: &Path) -> Result<ExitCode> {
    if out.exists() {
        bail!("{} already exists; choose another --out", out.display());
    }
    let from = if run.join("checkpoint").is_dir() {
        run.join("checkpoint")
    } else {
        run.to_path_buf()
    };
    let n = mawm_core::policy::export(&from, out)
        .with_context(|| format!("exporting the policy of {}", run.display()))?;
    let bytes: u64 = std::fs::read_dir(out)?
        .filter_map(|e| e.ok()?.metadata().ok())
        .map(|m| m.len())
        .sum();
    println!(
        "wrote {n} tensors ({:.1} MiB) to {}; load it with mawm_core::policy::Policy::load",
        bytes as f64 / 1048576.0,
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}
