//! `mawm data record`: episodes of an environment into a dataset — resolved into a plan (the
//! environment, the masker, the policy, the header a continued recording must match), then
//! executed with a progress bar; Ctrl-C keeps the whole episodes.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{Context, Result};
use clap::Args;
use mawm_core::agent::Agent;
use mawm_core::data::{record, Actor, DatasetWriter, Header, Recorded};
use mawm_core::env::motion::MotionMasker;
use mawm_core::env::Env;
use mawm_core::trainer::load_agent;

use crate::cmd::resolve_device;
use crate::{progress, registry};

#[derive(Args, Debug)]
pub(crate) struct RecordArgs {
    /// Environment id (see `mawm envs`).
    #[arg(long)]
    env: String,
    /// `random`, or a run directory whose trained agent acts (sampling its actions, as it
    /// does while collecting).
    #[arg(long, default_value = "random")]
    policy: String,
    /// Agent steps to record; the episode that reaches them is finished (whole episodes
    /// only).
    #[arg(long)]
    steps: u64,
    /// The dataset directory: a new one, or an interrupted recording to continue (with the
    /// same arguments).
    #[arg(long)]
    out: PathBuf,
    /// Seed of the episodes' environment seeds and the policy's draws (use another seed for
    /// a held-out set).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Stop after this many episodes even if --steps is not reached.
    #[arg(long)]
    episodes_max: Option<u64>,
    /// Device of a trained policy: auto, cpu, cuda, cuda:N.
    #[arg(long, default_value = "cpu")]
    device: String,
}

/// Everything a recording does, decided and checked before anything is written.
pub(crate) struct RecordPlan {
    env: Box<dyn Env>,
    masker: Box<dyn MotionMasker>,
    agent: Option<Agent>,
    header: Header,
    out: PathBuf,
}

pub(crate) fn resolve(a: RecordArgs) -> Result<RecordPlan> {
    anyhow::ensure!(a.steps > 0, "--steps must be at least 1");
    anyhow::ensure!(
        a.episodes_max != Some(0),
        "--episodes-max must be at least 1"
    );
    registry::check_id(&a.env)?;
    let env = registry::make(&a.env, a.seed)?;
    let space = env.action_space();
    let masker = registry::masker(&a.env)?;
    let agent = if a.policy == "random" {
        None
    } else {
        let run = PathBuf::from(&a.policy);
        anyhow::ensure!(
            run.join("checkpoint").is_dir(),
            "--policy {}: neither `random` nor a run directory with a checkpoint/",
            a.policy
        );
        let device = resolve_device(&a.device)?;
        let (agent, _, _) = load_agent(&run.join("checkpoint"), &space, device)
            .with_context(|| format!("loading the agent of {} for {}", run.display(), a.env))?;
        Some(agent)
    };
    let header = Header {
        env: a.env.clone(),
        protocol: env.protocol(),
        action_space: space,
        masker: masker.describe(),
        seed: a.seed,
        policy: a.policy.clone(),
        target_steps: a.steps,
        episodes_max: a.episodes_max,
        mawm_version: env!("CARGO_PKG_VERSION").into(),
    };
    Ok(RecordPlan {
        env,
        masker,
        agent,
        header,
        out: a.out,
    })
}

pub(crate) fn execute(mut plan: RecordPlan) -> Result<ExitCode> {
    let mut writer = DatasetWriter::create_or_continue(&plan.out, plan.header.clone())?;
    let out = plan.out.display().to_string();
    if writer.manifest().complete {
        eprintln!(
            "{out} is already complete ({} steps); nothing to record",
            writer.steps()
        );
        return Ok(ExitCode::SUCCESS);
    }
    if writer.steps() > 0 {
        eprintln!(
            "continuing the recording in {out} at step {} (episode {})",
            writer.steps(),
            writer.episodes()
        );
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("installing the signal handler")?;
    }
    let mut bar = progress::Counter::new(plan.header.target_steps, writer.steps(), "steps");
    let actor = match &plan.agent {
        Some(a) => Actor::Agent(a),
        None => Actor::Random,
    };
    let ended = record(
        plan.env.as_mut(),
        plan.masker.as_mut(),
        &actor,
        &mut writer,
        &|| stop.load(Ordering::SeqCst),
        &mut |s| bar.update(s),
    );
    let ended = match ended {
        Ok(e) => e,
        Err(e) => {
            // The whole episodes before the failure are kept.
            let kept = writer.flush().map(|()| writer.episodes());
            let kept = kept.map_or_else(
                |e| format!("writing the episodes before it failed too: {e}"),
                |n| format!("{n} whole episodes kept; once the cause is fixed, the same command continues"),
            );
            return Err(anyhow::Error::new(e)
                .context(format!("recording {} into {out} ({kept})", plan.header.env)));
        }
    };
    bar.finish();
    let steps = writer.steps();
    let rate = bar.rate(steps);
    match ended {
        Recorded::Stopped => {
            eprintln!(
                "stopped: {} whole episodes ({steps} steps) kept in {out}; run the same command to continue",
                writer.episodes()
            );
            Ok(ExitCode::from(130))
        }
        Recorded::Complete => {
            let m = writer.finish()?;
            eprintln!(
                "recorded {} episodes, {} steps into {out} ({rate:.0} steps/s); `mawm data info {out}` summarises it",
                m.episodes, m.steps
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}
