//! The subcommands, one file each, and what they share: the config flags and their layering,
//! the device, and a run directory's `run.json`.

pub(crate) mod bench;
pub(crate) mod check;
pub(crate) mod doctor;
pub(crate) mod eval;
pub(crate) mod export_policy;
pub(crate) mod info;
pub(crate) mod inspect;
pub(crate) mod train;

use std::path::{Path, PathBuf};

use crate::layers;
use anyhow::{Context, Result};
use clap::Args;
use mawm_core::evaluation::EvalStats;
use mawm_core::{DeviceSpec, Preset};
use serde::{Deserialize, Serialize};

#[derive(Args, Debug, Clone)]
pub(crate) struct ConfigArgs {
    /// Model/schedule preset: paper (Table 8, GPU-sized), small, tiny.
    #[arg(long)]
    preset: Option<String>,
    /// mawm, or dreamerv3: plain DreamerV3 at the preset's sizes (every MAWM addition off:
    /// no motion predictor, reconstruction, no CBAM, no harmonizers, no AMAS, ω = 0), applied
    /// under the file and the --set overrides.
    #[arg(long, default_value = "mawm")]
    pub(crate) mode: mawm_core::Mode,
    /// TOML file merged over the preset (only the keys it names change).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override one key after the file, e.g. --set wm.loss.amas=false (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
}

/// What a run directory records about itself (`run.json`).
#[derive(Debug, Serialize, Deserialize)]
pub(crate) struct RunInfo {
    env: String,
    preset: String,
    seed: u64,
    /// The suite protocol applied under the user's settings (`paper` on Atari or DMC).
    #[serde(default)]
    protocol: Option<mawm_core::Protocol>,
    /// MAWM or plain DreamerV3 (runs from before modes were recorded read as `mawm`).
    #[serde(default)]
    mode: mawm_core::Mode,
    mawm_version: String,
    created_unix: u64,
}

pub(crate) fn resolve_device(s: &str) -> Result<tch::Device> {
    let spec: DeviceSpec = s.parse().context("parsing --device")?;
    spec.resolve()
        .with_context(|| format!("selecting device `{spec}`"))
}

/// Preset, then the mode, then file, then `--set` overrides.
pub(crate) fn resolve_config(
    args: &ConfigArgs,
    default: Preset,
    env: Option<&str>,
) -> Result<layers::Layered> {
    let preset = match &args.preset {
        Some(p) => p.parse::<Preset>().context("--preset")?,
        None => default,
    };
    let text = match &args.config {
        Some(path) => Some(
            std::fs::read_to_string(path)
                .with_context(|| format!("reading config file {}", path.display()))?,
        ),
        None => None,
    };
    let file = args.config.as_deref().zip(text.as_deref());
    layers::layer(preset, args.mode, env, file, &args.sets)
}

pub(crate) fn now_unix() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

pub(crate) fn default_run_dir(env: &str) -> PathBuf {
    let t = now_unix();
    let safe: String = env
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    PathBuf::from("runs").join(format!("{safe}-{t}"))
}

pub(crate) fn write_json(path: &Path, v: &impl Serialize) -> Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(v)?)
        .with_context(|| format!("writing {}", path.display()))
}

pub(crate) fn read_run_info(dir: &Path) -> Result<RunInfo> {
    let p = dir.join("run.json");
    let text = std::fs::read_to_string(&p).with_context(|| {
        format!(
            "{} is not a mawm run directory (no run.json)",
            dir.display()
        )
    })?;
    serde_json::from_str(&text).with_context(|| format!("reading {}", p.display()))
}

pub(crate) fn print_eval(label: &str, e: &EvalStats) {
    println!(
        "{label}: mean {:.2}, median {:.2}, std {:.2} over {} episodes",
        e.mean, e.median, e.std, e.episodes
    );
}

/// A subcommand's flags parsed from `args` (without the program name), for the resolve tests.
#[cfg(test)]
pub(crate) fn parse_flags<A: clap::Args + clap::FromArgMatches>(args: &[&str]) -> Result<A> {
    let cmd = A::augment_args(clap::Command::new("mawm"));
    let matches = cmd.try_get_matches_from(std::iter::once("mawm").chain(args.iter().copied()))?;
    Ok(A::from_arg_matches(&matches)?)
}
