//! What the CLI tests share: the `mawm` binary and a few-second `tiny` training recipe.
#![allow(dead_code)] // each test file uses its own part

use std::path::{Path, PathBuf};
use std::process::Command;

/// Train flags for a run of a few seconds: `tiny`, batch 2 × 8, 20 prefill steps, images every
/// 5 updates, checkpoints every 20 steps.
pub const QUICK: &[&str] = &[
    "--preset",
    "tiny",
    "--set",
    "train.batch_size=2",
    "--set",
    "train.batch_length=8",
    "--set",
    "train.prefill=20",
    "--set",
    "train.pretrain=2",
    "--set",
    "train.eval_every=0",
    "--set",
    "train.eval_episodes=1",
    "--set",
    "train.log_every=10",
    "--set",
    "train.image_every=5",
    "--set",
    "train.checkpoint_every=20",
    "--device",
    "cpu",
];

/// The `mawm` binary with one libtorch thread: `cargo test` runs these tests side by side, and
/// several processes with one spinning OpenMP thread per core each starve one another (on two
/// cores the SIGKILL test once waited past three minutes for a first checkpoint).
pub fn mawm() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_mawm"));
    c.env("MAWM_THREADS", "1");
    c
}

/// Runs `mawm ARGS`, requires success, returns stdout.
pub fn run_ok(args: &[&str]) -> String {
    let out = mawm().args(args).output().expect("run mawm");
    assert!(
        out.status.success(),
        "mawm {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The project venv (`MAWM_VENV` or the repository's `.venv`).
pub fn venv() -> PathBuf {
    std::env::var_os("MAWM_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv"))
}

/// Whether the venv's Python can import `module`; when `require_var` is set in the
/// environment (as `make test` does) a missing module fails the test instead of skipping.
pub fn python_has(module: &str, require_var: &str, setup: &str) -> bool {
    let ok = Command::new(venv().join("bin/python"))
        .args(["-c", &format!("import {module}")])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var_os(require_var).is_none(),
            "{require_var} is set but the venv has no {module}: run `{setup}`"
        );
        eprintln!("skipping the {module} check: no {module} in the venv (`{setup}`)");
    }
    ok
}
