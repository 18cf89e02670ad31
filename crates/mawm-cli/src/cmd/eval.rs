//! `mawm eval`: a trained agent, an exported policy or a random policy for some episodes.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use mawm_core::agent::Agent;
use mawm_core::env::shift::Shift;
use mawm_core::env::space::ActionSpace;
use mawm_core::internals::Rng;
use mawm_core::stats::{Aggregate, Bootstrap, Scores};
use mawm_core::trainer::evaluation::evaluate_agent;
use mawm_core::trainer::evaluation::evaluate_policy;
use mawm_core::trainer::evaluation::evaluate_random;
use mawm_core::trainer::evaluation::EvalStats;
use mawm_core::trainer::load_agent;
use serde_json::json;
use tch::Device;

use super::{print_eval, read_run_info, resolve_device};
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
    /// Also evaluate under this visual shift (repeatable; `mawm envs` lists them): a table of
    /// the clean and shifted returns with their intervals.
    #[arg(long = "shift", value_name = "NAME")]
    shifts: Vec<String>,
    /// `all`: every shift the environment takes.
    #[arg(long = "shifts", value_name = "all", conflicts_with = "shifts")]
    all_shifts: Option<String>,
}

/// What a `mawm eval` plays, decided before any environment starts.
#[derive(Debug, PartialEq)]
pub(crate) struct EvalPlan {
    pub(crate) env_id: String,
    pub(crate) player: Player,
    pub(crate) episodes: usize,
    pub(crate) seed: u64,
    pub(crate) device: Device,
    pub(crate) json: bool,
    /// Environment ids (`ID@SHIFT`) also evaluated, for the clean-against-shifted table.
    pub(crate) shifted: Vec<String>,
}

/// Who acts.
#[derive(Debug, PartialEq)]
pub(crate) enum Player {
    Random,
    /// A training checkpoint's agent (a run's checkpoint root or one checkpoint).
    Agent(PathBuf),
    /// A directory written by `mawm export-policy`.
    Policy(PathBuf),
}

/// `mawm eval`: [`resolve`], then [`execute`].
pub(crate) fn eval(a: EvalArgs) -> Result<ExitCode> {
    execute(resolve(&a)?)
}

/// Flags into an [`EvalPlan`]: the environment (`--env`, else the run's), the player and its
/// files; reads `run.json` and a manifest, writes nothing.
pub(crate) fn resolve(a: &EvalArgs) -> Result<EvalPlan> {
    let device = resolve_device(&a.device)?;
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let run = a.run.as_ref().map(|d| read_run_info(d)).transpose()?;
    let env_id = match (&a.env, &run) {
        (Some(e), _) => e.clone(),
        (None, Some(r)) => r.env.clone(),
        (None, None) => a
            .checkpoint
            .as_ref()
            .and_then(|c| c.parent())
            .and_then(|p| read_run_info(p).ok())
            .map(|r| r.env)
            .context("name the environment with --env (or pass --run DIR)")?,
    };
    registry::check_id(&env_id)?;
    let shifted = shifted_ids(a, &env_id)?;
    let player = match a.policy {
        PolicyKind::Random => Player::Random,
        PolicyKind::Agent => {
            let ck = match (&a.checkpoint, &a.run) {
                (Some(c), _) => c.clone(),
                (None, Some(r)) => r.join("checkpoint"),
                (None, None) => bail!("pass --run DIR or --checkpoint DIR (or --policy random)"),
            };
            let exported = mawm_core::checkpoint::read_manifest(&ck)
                .map(|m| m.extra["kind"] == "policy")
                .unwrap_or(false);
            if exported {
                Player::Policy(ck)
            } else {
                Player::Agent(ck)
            }
        }
    };
    Ok(EvalPlan {
        env_id,
        player,
        episodes: a.episodes,
        seed: a.seed,
        device,
        json: a.json,
        shifted,
    })
}

/// The shifted ids `--shift`/`--shifts all` ask for, each checked against the environment.
fn shifted_ids(a: &EvalArgs, env_id: &str) -> Result<Vec<String>> {
    if env_id.contains('@') && (a.all_shifts.is_some() || !a.shifts.is_empty()) {
        bail!("`{env_id}` is already shifted; pass the clean id with --shift");
    }
    let names: Vec<String> = match a.all_shifts.as_deref() {
        Some("all") => {
            let takes = Shift::of(env_id);
            if takes.is_empty() {
                bail!("`{env_id}` takes no visual shift (see `mawm envs`)");
            }
            takes.iter().map(|s| s.name().to_string()).collect()
        }
        Some(other) => {
            bail!("--shifts takes `all` (got `{other}`); name single shifts with --shift")
        }
        None => a.shifts.clone(),
    };
    names
        .iter()
        .map(|n| {
            let id = format!("{env_id}@{n}");
            registry::check_id(&id)?;
            Ok(id)
        })
        .collect()
}

/// The plan's episodes in environment `env_id` (the same seed for every id).
fn play(plan: &EvalPlan, env_id: &str) -> Result<EvalStats> {
    let mut env = registry::make(env_id, plan.seed)?;
    let mut rng = Rng::new(plan.seed);
    Ok(match &plan.player {
        Player::Random => evaluate_random(env.as_mut(), plan.episodes, &mut rng)?,
        Player::Policy(dir) => {
            // The acting networks only.
            let mut p = mawm_core::agent::policy::Policy::load(dir, plan.device)
                .with_context(|| format!("loading the policy {}", dir.display()))?
                .with_seed(plan.seed);
            evaluate_policy(&mut p, env.as_mut(), plan.episodes, &mut rng)?
        }
        Player::Agent(ck) => {
            let space: ActionSpace = env.action_space();
            let (agent, _, manifest): (Agent, _, _) = load_agent(ck, &space, plan.device)
                .with_context(|| format!("loading checkpoint {}", ck.display()))?;
            if !manifest.verified() && env_id == plan.env_id {
                eprintln!(
                    "{} was written without checksums (before they were recorded): it loads, but cannot be verified",
                    ck.display()
                );
            }
            evaluate_agent(&agent, env.as_mut(), plan.episodes, &mut rng)?
        }
    })
}

/// Plays the plan's episodes and prints their statistics (and the human-normalised score on
/// Atari); with shifts, a table of the clean and shifted returns.
pub(crate) fn execute(plan: EvalPlan) -> Result<ExitCode> {
    let stats = play(&plan, &plan.env_id)?;
    let name = match plan.player {
        Player::Random => "random",
        Player::Agent(_) | Player::Policy(_) => "agent",
    };
    if !plan.shifted.is_empty() {
        return shift_table(&plan, name, stats);
    }
    let env_id = &plan.env_id;
    let hns = registry::atari_game(env_id)
        .and_then(|g| mawm_core::stats::scores::human_normalized(g, stats.mean));
    if plan.json {
        let mut v = json!({"env": env_id, "policy": name, "episodes": stats.episodes, "mean": stats.mean, "median": stats.median, "std": stats.std, "returns": stats.returns});
        if let Some(h) = hns {
            v["hns"] = json!(h);
        }
        println!("{v}");
    } else {
        let label = if name == "random" { "Random" } else { "Agent" };
        print_eval(&format!("{env_id} ({label} policy)"), &stats);
        if let Some(h) = hns {
            println!("human-normalised score: {h:.3}");
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The clean evaluation and one per shift: mean return with a 95 % bootstrap interval over
/// episodes, and the change from clean.
fn shift_table(plan: &EvalPlan, name: &str, clean: EvalStats) -> Result<ExitCode> {
    let boot = Bootstrap {
        reps: 10_000,
        ..Bootstrap::default()
    };
    let mut rows = vec![(plan.env_id.clone(), clean)];
    for id in &plan.shifted {
        rows.push((id.clone(), play(plan, id)?));
    }
    let clean_mean = rows[0].1.mean;
    let mut out = Vec::new();
    for (id, st) in &rows {
        let ci = boot.intervals(&Scores::new(vec![st.returns.clone()])?, &[Aggregate::Mean])?[0];
        out.push(json!({"env": id, "episodes": st.episodes, "mean": st.mean, "lo": ci.lo, "hi": ci.hi, "median": st.median, "change": st.mean - clean_mean, "returns": st.returns}));
    }
    if plan.json {
        println!(
            "{}",
            json!({"policy": name, "seed": plan.seed, "rows": out})
        );
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{name} policy, {} episodes each, seed {}:",
        plan.episodes, plan.seed
    );
    println!(
        "{:<32} {:>10} {:>22} {:>10}",
        "environment", "mean", "95 % interval", "vs clean"
    );
    for r in &out {
        let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "{:<32} {:>10.2} {:>22} {:>+10.2}",
            r["env"].as_str().unwrap_or("?"),
            f("mean"),
            format!("[{:.2}, {:.2}]", f("lo"), f("hi")),
            f("change")
        );
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests;
