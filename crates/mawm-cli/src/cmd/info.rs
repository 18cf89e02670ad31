//! `mawm info` (the resolved configuration and parameter counts) and `mawm envs`.

use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use mawm_core::space::ActionSpace;
use mawm_core::{Agent, DeviceSpec, Preset};
use serde_json::json;

use super::{resolve_config, ConfigArgs};
use crate::{layers, registry};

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

pub(crate) fn info(a: InfoArgs) -> Result<ExitCode> {
    let layered = resolve_config(&a.config, Preset::Paper, a.env.as_deref())?;
    let (cfg, preset) = (layered.cfg.clone(), layered.preset);
    let protocol = a.env.as_deref().map(|e| layers::protocol_line(&layered, e));
    let space = match &a.env {
        Some(id) => registry::make(id, 0)?.action_space(),
        None => ActionSpace::Discrete { n: 6 },
    };
    let agent = Agent::new(&cfg, &space, tch::Device::Cpu, cfg.train.seed)?;
    let c = agent.param_counts();
    let w = c.world_model;
    let params = json!({
        "encoder": w.encoder, "rssm": w.rssm, "video_predictor": w.video_predictor, "motion_predictor": w.motion_predictor,
        "reward_head": w.reward_head, "continue_head": w.continue_head, "harmonizers": w.harmonizers,
        "world_model": w.total, "actor": c.actor, "critic": c.critic, "slow_critic": c.slow_critic, "total": c.total,
    });
    if a.json {
        println!(
            "{}",
            json!({"preset": preset.to_string(), "action_space": space, "params": params, "config": cfg,
                   "protocol": layered.protocol, "protocol_note": protocol,
                   "device": format!("{:?}", DeviceSpec::Auto.resolve()?)})
        );
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "mawm {} — preset {preset}, action space {space:?}",
        env!("CARGO_PKG_VERSION")
    );
    if let Some(p) = &protocol {
        println!("{p}");
    }
    println!(
        "{}",
        toml::to_string_pretty(&cfg)
            .unwrap_or_else(|_| serde_json::to_string_pretty(&cfg).unwrap_or_default())
    );
    println!("parameters:");
    for (k, v) in [
        ("encoder", w.encoder),
        ("rssm", w.rssm),
        ("video predictor", w.video_predictor),
        ("motion predictor", w.motion_predictor),
        ("reward head", w.reward_head),
        ("continue head", w.continue_head),
        ("harmonizers", w.harmonizers),
        ("world model", w.total),
        ("actor", c.actor),
        ("critic", c.critic),
        ("total (trained)", c.total),
        ("slow critic (EMA copy)", c.slow_critic),
    ] {
        println!("  {k:<24} {v:>12}");
    }
    println!(
        "device: {:?} (CUDA available: {})",
        DeviceSpec::Auto.resolve()?,
        tch::Cuda::is_available()
    );
    Ok(ExitCode::SUCCESS)
}

pub(crate) fn envs(json_out: bool) -> Result<ExitCode> {
    let list = registry::list();
    if json_out {
        println!("{}", json!({"envs": list}));
    } else {
        for e in list {
            println!(
                "{:<28} {:<10} {}{}",
                e.id,
                e.suite,
                e.description,
                if e.available {
                    ""
                } else {
                    "  [needs the Python bridge]"
                }
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
