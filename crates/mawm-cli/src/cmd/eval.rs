//! `mawm eval`: a trained agent, an exported policy or a random policy for some episodes.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use mawm_core::evaluation::{evaluate_agent, evaluate_policy, evaluate_random};
use mawm_core::rng::Rng;
use mawm_core::space::ActionSpace;
use mawm_core::trainer::load_agent;
use mawm_core::Agent;
use serde_json::json;

use super::*;
use crate::registry;

#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum PolicyKind {
    Agent,
    Random,
}

#[derive(Args, Debug)]
pub(crate) struct EvalArgs {
    /// A run directory (uses its checkpoint and environment).
    #[arg(long)]
    run: Option<PathBuf>,
    /// A checkpoint directory.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Environment id (default: the run's).
    #[arg(long)]
    env: Option<String>,
    /// agent (the checkpoint's actor, mode actions) or random (uniform actions, same protocol).
    #[arg(long, value_enum, default_value = "agent")]
    policy: PolicyKind,
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    #[arg(long, default_value_t = 12345)]
    seed: u64,
    #[arg(long, default_value = "auto")]
    device: String,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

pub(crate) fn eval(a: EvalArgs) -> Result<ExitCode> {
    let device = resolve_device(&a.device)?;
    let run = a.run.as_ref().map(|d| read_run_info(d)).transpose()?;
    let env_id = match (&a.env, &run) {
        (Some(e), _) => e.clone(),
        (None, Some(r)) => r.env.clone(),
        (None, None) => {
            let from_ck = a
                .checkpoint
                .as_ref()
                .and_then(|c| c.parent())
                .and_then(|p| read_run_info(p).ok());
            from_ck
                .map(|r| r.env)
                .context("name the environment with --env (or pass --run DIR)")?
        }
    };
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let mut env = registry::make(&env_id, a.seed)?;
    let mut rng = Rng::new(a.seed);
    let stats = match a.policy {
        PolicyKind::Random => evaluate_random(env.as_mut(), a.episodes, &mut rng)?,
        PolicyKind::Agent => {
            let ck = match (&a.checkpoint, &a.run) {
                (Some(c), _) => c.clone(),
                (None, Some(_)) => a
                    .run
                    .as_ref()
                    .map(|d| d.join("checkpoint"))
                    .unwrap_or_default(),
                (None, None) => bail!("pass --run DIR or --checkpoint DIR (or --policy random)"),
            };
            let exported = mawm_core::checkpoint::read_manifest(&ck)
                .map(|m| m.extra["kind"] == "policy")
                .unwrap_or(false);
            if exported {
                // A directory from `mawm export-policy`: the acting networks only.
                let mut p = mawm_core::policy::Policy::load(&ck, device)
                    .with_context(|| format!("loading the policy {}", ck.display()))?
                    .with_seed(a.seed);
                evaluate_policy(&mut p, env.as_mut(), a.episodes, &mut rng)?
            } else {
                let space: ActionSpace = env.action_space();
                let (agent, _, _): (Agent, _, _) = load_agent(&ck, &space, device)
                    .with_context(|| format!("loading checkpoint {}", ck.display()))?;
                evaluate_agent(&agent, env.as_mut(), a.episodes, &mut rng)?
            }
        }
    };
    let hns = registry::atari_game(&env_id)
        .and_then(|g| mawm_core::scores::human_normalized(g, stats.mean));
    if a.json {
        let mut v = json!({"env": env_id, "policy": format!("{:?}", a.policy).to_lowercase(), "episodes": stats.episodes, "mean": stats.mean, "median": stats.median, "std": stats.std, "returns": stats.returns});
        if let Some(h) = hns {
            v["hns"] = json!(h);
        }
        println!("{v}");
    } else {
        print_eval(&format!("{env_id} ({:?} policy)", a.policy), &stats);
        if let Some(h) = hns {
            println!("human-normalised score: {h:.3}");
        }
    }
    Ok(ExitCode::SUCCESS)
}
