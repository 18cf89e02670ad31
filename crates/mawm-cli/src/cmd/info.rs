//! `mawm info`: the resolved configuration and parameter counts.

use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use mawm_core::agent::Agent;
use mawm_core::config::Config;
use mawm_core::config::Preset;
use mawm_core::env::protocol::Protocol;
use mawm_core::env::space::ActionSpace;
use mawm_core::runtime::DeviceSpec;
use serde_json::json;

use super::{resolve_config, ConfigArgs};
use crate::registry;

#[derive(Args, Debug)]
pub(crate) struct InfoArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Take the action space from this environment (default: 6 discrete actions, as Pong).
    #[arg(long)]
    env: Option<String>,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// What `mawm info` describes: the layered configuration for an action space.
#[derive(Debug)]
pub(crate) struct InfoPlan {
    pub(crate) cfg: Config,
    pub(crate) preset: Preset,
    pub(crate) mode: mawm_core::config::Mode,
    pub(crate) protocol: Option<Protocol>,
    /// What the protocol line says, when an environment was named.
    pub(crate) protocol_note: Option<String>,
    pub(crate) space: ActionSpace,
    pub(crate) json: bool,
}

/// `mawm info`: [`resolve`], then [`execute`].
pub(crate) fn info(a: InfoArgs) -> Result<ExitCode> {
    execute(resolve(&a)?)
}

/// Flags into an [`InfoPlan`] (`paper` unless `--preset`); a named environment is started
/// once, for its action space. Writes nothing.
pub(crate) fn resolve(a: &InfoArgs) -> Result<InfoPlan> {
    let layered = resolve_config(&a.config, Preset::Paper, a.env.as_deref())?;
    layered.cfg.validate()?;
    let protocol_note = a
        .env
        .as_deref()
        .map(|e| crate::cmd::protocol_line(&layered, e));
    let space = match &a.env {
        Some(id) => registry::make(id, 0)?.action_space(),
        None => ActionSpace::Discrete { n: 6 },
    };
    Ok(InfoPlan {
        cfg: layered.cfg,
        preset: layered.preset,
        mode: layered.mode,
        protocol: layered.protocol,
        protocol_note,
        space,
        json: a.json,
    })
}

/// Builds the agent on the CPU (to count its parameters) and prints the plan.
pub(crate) fn execute(plan: InfoPlan) -> Result<ExitCode> {
    let InfoPlan {
        cfg,
        preset,
        mode,
        space,
        ..
    } = &plan;
    let agent = Agent::new(cfg, space, tch::Device::Cpu, cfg.train.seed)?;
    let c = agent.param_counts();
    let w = c.world_model;
    // (JSON key, printed label, count)
    let counts = [
        ("encoder", "encoder", w.encoder),
        ("rssm", "rssm", w.rssm),
        ("video_predictor", "video predictor", w.video_predictor),
        ("motion_predictor", "motion predictor", w.motion_predictor),
        ("reward_head", "reward head", w.reward_head),
        ("continue_head", "continue head", w.continue_head),
        ("harmonizers", "harmonizers", w.harmonizers),
        ("world_model", "world model", w.total),
        ("actor", "actor", c.actor),
        ("critic", "critic", c.critic),
        ("total", "total (trained)", c.total),
        ("slow_critic", "slow critic (EMA copy)", c.slow_critic),
    ];
    let device = DeviceSpec::Auto.resolve()?;
    if plan.json {
        let params: serde_json::Map<String, serde_json::Value> = counts
            .iter()
            .map(|(k, _, v)| (k.to_string(), json!(v)))
            .collect();
        println!(
            "{}",
            json!({"preset": preset.to_string(), "mode": mode, "action_space": space, "params": params,
                   "config": cfg, "protocol": plan.protocol, "protocol_note": plan.protocol_note,
                   "device": format!("{device:?}")})
        );
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "mawm {} — preset {preset}, mode {mode}, action space {space:?}",
        env!("CARGO_PKG_VERSION")
    );
    if let Some(p) = &plan.protocol_note {
        println!("{p}");
    }
    println!("{}", toml::to_string_pretty(cfg)?);
    println!("parameters:");
    for (_, label, v) in counts {
        println!("  {label:<24} {v:>12}");
    }
    println!(
        "device: {device:?} (CUDA available: {})",
        tch::Cuda::is_available()
    );
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests;
