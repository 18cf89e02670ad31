//! The subcommands, one file each, and what they share: the config flags and their layering,
//! the device, and a run directory's `run.json`.

pub(crate) mod bench;
pub(crate) mod check;
pub(crate) mod data;
pub(crate) mod doctor;
pub(crate) mod envs;
pub(crate) mod eval;
pub(crate) mod eval_wm;
pub(crate) mod export_policy;
pub(crate) mod info;
pub(crate) mod inspect;
pub(crate) mod study;
pub(crate) mod train;

#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};

use crate::registry;
use anyhow::{Context, Result};
use clap::Args;
use mawm_core::config::Config;
use mawm_core::config::Layers;
use mawm_core::config::Mode;
use mawm_core::config::Preset;
use mawm_core::env::protocol::Protocol;
use mawm_core::runtime::DeviceSpec;
use mawm_core::trainer::evaluation::EvalStats;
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
    pub(crate) mode: mawm_core::config::Mode,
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
    protocol: Option<mawm_core::env::protocol::Protocol>,
    /// MAWM or plain DreamerV3 (runs from before modes were recorded read as `mawm`).
    #[serde(default)]
    mode: mawm_core::config::Mode,
    mawm_version: String,
    created_unix: u64,
    /// An offline run: its dataset, budget of updates and evaluation environment.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) offline: Option<OfflineInfo>,
}

/// What an offline run's `run.json` records of its source.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct OfflineInfo {
    /// The dataset directory it trains on.
    pub(crate) dataset: PathBuf,
    /// Its budget of updates.
    pub(crate) updates: u64,
    /// The live environment its policy is evaluated in, if any.
    pub(crate) eval_env: Option<String>,
    /// The held-out datasets its world model is evaluated on at the end (`mawm eval-wm`); a
    /// `run.json` that names one as a single path reads as a list of it.
    #[serde(
        default,
        skip_serializing_if = "Vec::is_empty",
        deserialize_with = "one_or_many"
    )]
    pub(crate) eval_data: Vec<PathBuf>,
}

fn one_or_many<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<PathBuf>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum OneOrMany {
        One(PathBuf),
        Many(Vec<PathBuf>),
    }
    Ok(match Option::<OneOrMany>::deserialize(d)? {
        None => Vec::new(),
        Some(OneOrMany::One(p)) => vec![p],
        Some(OneOrMany::Many(v)) => v,
    })
}

pub(crate) fn resolve_device(s: &str) -> Result<tch::Device> {
    let spec: DeviceSpec = s.parse().context("parsing --device")?;
    spec.resolve()
        .with_context(|| format!("selecting device `{spec}`"))
}

/// The layered configuration and the protocol that was applied under the user's layers.
#[derive(Debug, Clone)]
pub struct Layered {
    pub cfg: Config,
    pub preset: Preset,
    pub mode: Mode,
    pub protocol: Option<Protocol>,
}

/// The configuration of a run in `env` ([`Config::layered`]): the preset, the environment's
/// benchmark protocol (only under `paper`: the CPU presets keep their own schedules), the mode,
/// the `--config` file (its path and text), then each `--set`.
pub(crate) fn layer(
    preset: Preset,
    mode: Mode,
    env: Option<&str>,
    file: Option<(&Path, &str)>,
    sets: &[String],
) -> Result<Layered> {
    let protocol = match (preset, env) {
        (Preset::Paper, Some(id)) => registry::protocol_of(id),
        _ => None,
    };
    let layers = Layers {
        preset,
        protocol,
        mode,
        file,
        sets,
    };
    let cfg = Config::layered(&layers)?;
    Ok(Layered {
        cfg,
        preset,
        mode,
        protocol,
    })
}

/// What `mawm info` and `mawm train` say about the protocol of `env` under `l`.
pub fn protocol_line(l: &Layered, env: &str) -> String {
    match (&l.protocol, registry::protocol_of(env)) {
        (Some(p), _) => {
            let o = p.overridden(&l.cfg.train);
            if o.is_empty() {
                format!("protocol: {}, paper §4.1–4.2", p.describe())
            } else {
                format!(
                    "protocol: {}, paper §4.1–4.2; overridden: {}",
                    p.describe(),
                    o.join(", ")
                )
            }
        }
        (None, Some(p)) => format!(
            "protocol: none applied (the `{}` preset keeps its own schedule; the {} protocol applies to `paper`)",
            l.preset,
            p.name()
        ),
        (None, None) => format!("protocol: none ({env} belongs to no benchmark suite)"),
    }
}

/// The config flags' layers: preset, protocol, mode, file, then `--set` overrides.
pub(crate) fn resolve_config(
    args: &ConfigArgs,
    default: Preset,
    env: Option<&str>,
) -> Result<Layered> {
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
    layer(preset, args.mode, env, file, &args.sets)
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
