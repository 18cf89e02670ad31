//! `mawm train`: a new run or a resumed one — resolved into a plan, then executed.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::Args;
use mawm_core::config::non_schedule_change;
use mawm_core::config::Config;
use mawm_core::config::Preset;
use mawm_core::config::RESUMABLE_KEYS;
use mawm_core::env::space::ActionSpace;
use mawm_core::env::Env;
use mawm_core::internals::Rng;
use mawm_core::trainer::evaluation::eval_seed;
use mawm_core::trainer::evaluation::evaluate_random;
use mawm_core::trainer::recorder::Recorder;
use mawm_core::trainer::recorder::Tee;
use mawm_core::trainer::Summary;
use mawm_core::trainer::Trainer;
use serde_json::json;
use tch::Device;

use crate::logs::mcap::McapRecorder;
use crate::logs::tensorboard::TensorBoardRecorder;

use super::{
    default_run_dir, now_unix, print_eval, read_run_info, resolve_config, resolve_device,
    write_json, ConfigArgs, RunInfo,
};
use crate::{progress, registry};

#[derive(Args, Debug)]
pub(crate) struct TrainArgs {
    /// Environment id (see `mawm envs`; default dot). With --resume, the run's own.
    #[arg(long)]
    env: Option<String>,
    #[command(flatten)]
    config: ConfigArgs,
    /// Agent-step budget (overrides train.steps).
    #[arg(long)]
    steps: Option<u64>,
    /// Seed (overrides train.seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Device: auto (CUDA if available), cpu, cuda, cuda:N.
    #[arg(long, default_value = "auto")]
    device: String,
    /// Run directory (default runs/<env>-<time>); must not exist yet.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in this directory from its last checkpoint. Only the schedule can
    /// change (--steps, or --set of train.steps, eval_every, eval_episodes,
    /// final_eval_episodes, log_every, image_clip, image_every_secs, image_every, checkpoint_every, keep_checkpoints,
    /// max_nonfinite_updates).
    #[arg(long, conflicts_with_all = ["out", "preset", "mode", "config", "seed"])]
    resume: Option<PathBuf>,
    /// With --resume: go on without the steps of a damaged replay segment (they are listed)
    /// instead of stopping.
    #[arg(long, requires = "resume")]
    allow_replay_loss: bool,
    /// Also write TensorBoard event files, live, to RUN/tensorboard/ (`tensorboard --logdir RUN`).
    #[arg(long)]
    tensorboard: bool,
    /// Train from a recorded dataset (`mawm data record`) instead of an environment: the
    /// world model, and the actor-critic in imagination unless train.behavior=false; the
    /// budget is --updates.
    #[arg(long, value_name = "DATASET", conflicts_with_all = ["env", "steps", "resume", "allow_replay_loss"])]
    offline: Option<PathBuf>,
    /// The budget of an offline run in updates (with --resume: a new budget).
    #[arg(long, conflicts_with = "steps")]
    updates: Option<u64>,
    /// An offline run's policy is evaluated in this live environment (periodic and final
    /// evaluations; its actions must be the dataset's).
    #[arg(long, value_name = "ENV", conflicts_with = "resume")]
    eval_env: Option<String>,
    /// An offline run's world model is evaluated open loop on this held-out dataset at the
    /// end (as `mawm eval-wm RUN --data DIR` with its defaults; repeatable).
    #[arg(long, value_name = "DATASET", requires = "offline")]
    eval_data: Vec<PathBuf>,
}

/// Everything a `mawm train` will do, decided (and checked) before anything is written.
#[derive(Debug)]
pub(crate) struct TrainPlan {
    pub(crate) dir: PathBuf,
    pub(crate) env_id: String,
    pub(crate) device: Device,
    pub(crate) start: Start,
    /// The MCAP log's file name in `dir`: `log.mcap`, or `log-resume-K.mcap` for the K-th resume.
    pub(crate) log_name: String,
    pub(crate) tensorboard: bool,
}

/// How the run begins.
#[derive(Debug)]
pub(crate) enum Start {
    /// A new run: its resolved configuration, what `run.json` will record, and the protocol
    /// line printed at the start.
    Fresh {
        cfg: Box<Config>,
        info: RunInfo,
        protocol_line: String,
    },
    /// The run's last checkpoint with its configuration edited by `sets`, then `steps`.
    Resume {
        seed: u64,
        sets: Vec<String>,
        steps: Option<u64>,
        allow_replay_loss: bool,
    },
}

/// `mawm train`: [`resolve`], then [`execute`] (for an offline run, their `offline` versions).
pub(crate) fn train(a: TrainArgs) -> Result<ExitCode> {
    if let Some(plan) = offline::resolve(&a)? {
        return offline::execute(plan);
    }
    execute(resolve(&a)?)
}

/// Flags and files into a [`TrainPlan`]; reads, never writes.
pub(crate) fn resolve(a: &TrainArgs) -> Result<TrainPlan> {
    if a.updates.is_some() || a.eval_env.is_some() || !a.eval_data.is_empty() {
        bail!("--updates and --eval-env are for offline runs (train from a dataset with --offline DIR); an online run's budget is --steps");
    }
    let device = resolve_device(&a.device)?;
    match &a.resume {
        Some(dir) => resolve_resume(a, dir, device),
        None => resolve_fresh(a, device),
    }
}

fn resolve_fresh(a: &TrainArgs, device: Device) -> Result<TrainPlan> {
    let env_id = a.env.clone().unwrap_or_else(|| "dot".to_string());
    let mut layered = resolve_config(&a.config, Preset::Tiny, Some(&env_id))?;
    if let Some(s) = a.steps {
        layered.cfg.train.steps = s;
    }
    if let Some(s) = a.seed {
        layered.cfg.train.seed = s;
    }
    if layered.cfg.train.steps == 0 {
        bail!("the agent-step budget must be at least 1 (--steps, or train.steps)");
    }
    layered.cfg.validate()?;
    registry::check_id(&env_id)?;
    registry::check_id(&layered.cfg.eval.env_id(&env_id)?)?;
    layered.cfg.eval.shifted_ids(&env_id)?;
    let dir = a.out.clone().unwrap_or_else(|| default_run_dir(&env_id));
    let non_empty = |d: &Path| {
        std::fs::read_dir(d)
            .map(|mut entries| entries.next().is_some())
            .unwrap_or(true)
    };
    if dir.exists() && non_empty(&dir) {
        bail!(
            "run directory {} already exists; continue it with `mawm train --resume {}` or choose another --out",
            dir.display(),
            dir.display()
        );
    }
    let info = RunInfo {
        env: env_id.clone(),
        preset: layered.preset.to_string(),
        seed: layered.cfg.train.seed,
        protocol: layered.protocol,
        mode: layered.mode,
        mawm_version: env!("CARGO_PKG_VERSION").into(),
        created_unix: now_unix(),
        offline: None,
    };
    Ok(TrainPlan {
        start: Start::Fresh {
            protocol_line: crate::cmd::protocol_line(&layered, &env_id),
            cfg: Box::new(layered.cfg),
            info,
        },
        dir,
        env_id,
        device,
        log_name: "log.mcap".into(),
        tensorboard: a.tensorboard,
    })
}

fn resolve_resume(a: &TrainArgs, dir: &Path, device: Device) -> Result<TrainPlan> {
    if a.steps == Some(0) {
        bail!("the agent-step budget must be at least 1 (--steps, or train.steps)");
    }
    let run = read_run_info(dir)?;
    if let Some(e) = a.env.as_deref().filter(|e| *e != run.env) {
        bail!(
            "the run in {} trains `{}`, not `{e}`: a checkpoint continues only its own environment (drop --env, or start a new run with --out)",
            dir.display(),
            run.env
        );
    }
    check_schedule_only(dir, &a.config.sets, a.steps)?;
    Ok(TrainPlan {
        dir: dir.to_path_buf(),
        env_id: run.env,
        device,
        start: Start::Resume {
            seed: run.seed,
            sets: a.config.sets.clone(),
            steps: a.steps,
            allow_replay_loss: a.allow_replay_loss,
        },
        log_name: resume_log_name(dir),
        tensorboard: a.tensorboard,
    })
}

/// The run's own configuration says early whether a resume's edits are only to the schedule
/// (the checkpoint's is checked again when it is read).
pub(super) fn check_schedule_only(dir: &Path, sets: &[String], steps: Option<u64>) -> Result<()> {
    if let Ok(text) = std::fs::read_to_string(dir.join("config.json")) {
        let saved: Config = serde_json::from_str(&text)
            .with_context(|| format!("reading {}", dir.join("config.json").display()))?;
        let edited = edit_config(&saved, sets, steps)?;
        if let Some((key, was, now)) = non_schedule_change(&saved, &edited) {
            bail!(
                "a resumed run can change only its schedule ({}); `{key}` would change from {was} to {now}",
                RESUMABLE_KEYS.join(", ")
            );
        }
    }
    Ok(())
}

/// The MCAP log of a resume: `log-resume-K.mcap` for the K-th.
pub(super) fn resume_log_name(dir: &Path) -> String {
    let mut k = 1;
    while dir.join(format!("log-resume-{k}.mcap")).exists() {
        k += 1;
    }
    format!("log-resume-{k}.mcap")
}

/// The saved configuration with `--set` overrides, then `--steps`.
pub(super) fn edit_config(
    saved: &Config,
    sets: &[String],
    steps: Option<u64>,
) -> mawm_core::Result<Config> {
    let mut c = saved.clone();
    for s in sets {
        c = c.set(s)?;
    }
    if let Some(s) = steps {
        c.train.steps = s;
    }
    Ok(c)
}

/// Runs the plan: builds the trainer (writing `run.json` and `config.json` for a new run),
/// trains with Ctrl-C as a clean stop, closes the logs and reports.
pub(crate) fn execute(plan: TrainPlan) -> Result<ExitCode> {
    mawm_core::runtime::tune_process(plan.device);
    let mut trainer = build(&plan)?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("installing the signal handler")?;
    }
    let result = run_logged(&plan, &mut trainer, &|| stop.load(Ordering::SeqCst))?;
    let ck = plan.dir.join("checkpoint");
    let summary = result.map_err(|e| {
        let step = trainer.counters().env_steps;
        let context = if e.is_resumable() {
            format!(
                "training stopped at step {step}; a checkpoint was written to {} — once the cause is fixed, continue with `mawm train --resume {}`",
                ck.display(),
                plan.dir.display()
            )
        } else {
            let kept = mawm_core::checkpoint::latest_step(&ck)
                .map(|s| format!("its last checkpoint (step {s}) in {} is kept", ck.display()))
                .unwrap_or_else(|| "it has no checkpoint yet".into());
            format!(
                "training stopped at step {step}; {kept}. Resuming would repeat this error: fix its cause (config, learning rate, environment) first"
            )
        };
        anyhow::Error::new(e).context(context)
    })?;
    if summary.interrupted {
        eprintln!(
            "interrupted at step {} of {}: checkpoint written to {}, log closed ({}). Continue with: mawm train --resume {}",
            summary.counters.env_steps,
            trainer.config().train.steps,
            ck.display(),
            plan.dir.join(&plan.log_name).display(),
            plan.dir.display()
        );
        return Ok(ExitCode::from(130));
    }
    let shifted = shifts::evaluate(trainer.agent(), trainer.config(), &plan.env_id)?;
    report(&plan, trainer.config(), &summary, &shifted)?;
    Ok(ExitCode::SUCCESS)
}

/// The evaluation environment (`eval.env`, by default a copy of the training environment) with
/// the evaluation seed.
fn eval_env(cfg: &Config, env_id: &str, seed: u64, train: &dyn Env) -> Result<Box<dyn Env>> {
    eval_env_like(
        cfg,
        env_id,
        seed,
        &(train.action_space(), train.frame_shape()),
    )
}

fn eval_env_like(
    cfg: &Config,
    env_id: &str,
    seed: u64,
    (space, shape): &(ActionSpace, [usize; 3]),
) -> Result<Box<dyn Env>> {
    let id = cfg.eval.env_id(env_id)?;
    let eval = registry::make(&id, eval_seed(seed))?;
    if eval.action_space() != *space || eval.frame_shape() != *shape {
        bail!(
            "eval.env `{id}` has actions {:?} and frames {:?}; the training environment `{env_id}` has {space:?} and {shape:?}",
            eval.action_space(),
            eval.frame_shape()
        );
    }
    if id != env_id {
        eprintln!("evaluations run on `{id}` (eval.env)");
    }
    Ok(eval)
}

/// The trainer of the plan, with a second copy of the environment for evaluation.
fn build(plan: &TrainPlan) -> Result<Trainer> {
    let (env_id, dir) = (&plan.env_id, &plan.dir);
    match &plan.start {
        Start::Fresh {
            cfg,
            info,
            protocol_line,
        } => {
            eprintln!("{protocol_line}");
            let seed = cfg.train.seed;
            let env = registry::make(env_id, seed)?;
            let eval = eval_env(cfg, env_id, seed, env.as_ref())?;
            let t = Trainer::new((**cfg).clone(), env, registry::masker(env_id)?, plan.device)?
                .with_eval_env(eval);
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            write_json(&dir.join("run.json"), info)?;
            write_json(&dir.join("config.json"), cfg)?;
            Ok(t)
        }
        Start::Resume {
            seed,
            sets,
            steps,
            allow_replay_loss,
        } => {
            let env = registry::make(env_id, *seed)?;
            let like = (env.action_space(), env.frame_shape());
            let opts = mawm_core::trainer::ResumeOptions {
                allow_replay_loss: *allow_replay_loss,
            };
            let t = Trainer::resume_with_options(
                &dir.join("checkpoint"),
                env,
                registry::masker(env_id)?,
                plan.device,
                |saved| edit_config(saved, sets, *steps),
                opts,
            )
            .map_err(|e| {
                // A damaged replay segment: say how to go on without its steps.
                let replay = matches!(&e, mawm_core::MawmError::Damaged { holds, .. } if holds.starts_with("replay steps"));
                let e = anyhow::Error::new(e);
                if replay && !*allow_replay_loss {
                    e.context(format!(
                        "the replay cannot be restored whole; resume without those steps with `mawm train --resume {} --allow-replay-loss`",
                        dir.display()
                    ))
                } else {
                    e
                }
            })
            .with_context(|| format!("resuming {}", dir.display()))?;
            let eval = eval_env_like(t.config(), env_id, *seed, &like)?;
            let t = t.with_eval_env(eval);
            if let Some(r) = t.resume_report() {
                for line in resume_lines(r) {
                    eprintln!("{line}");
                }
            }
            eprintln!(
                "resuming {} at step {} of {}",
                dir.display(),
                t.counters().env_steps,
                t.config().train.steps
            );
            Ok(t)
        }
    }
}

/// What a resume says about damage it found and how it went on.
pub(crate) fn resume_lines(r: &mawm_core::trainer::ResumeReport) -> Vec<String> {
    let mut out = Vec::new();
    for s in &r.skipped {
        out.push(format!("checkpoint {} not used: {}", s.name, s.reason));
    }
    if !r.skipped.is_empty() {
        out.push(format!(
            "resuming from the newest checkpoint that verifies, {} (agent step {}): {} agent steps of training lost",
            r.dir.display(),
            r.step,
            r.steps_lost
        ));
    }
    for l in &r.replay_lost {
        out.push(format!(
            "replay steps {}..{} ({}) left out, --allow-replay-loss: {}",
            l.start, l.end, l.file, l.reason
        ));
    }
    if !r.verified {
        out.push(format!(
            "{} was written without checksums (before they were recorded): it loads, but cannot be verified",
            r.dir.display()
        ));
    }
    out
}

/// Trains with the MCAP log (and TensorBoard's files if asked) and a progress line, then closes
/// the logs. The outer error is the logs'; the inner one the training's.
fn run_logged(
    plan: &TrainPlan,
    trainer: &mut Trainer,
    stop: &dyn Fn() -> bool,
) -> Result<mawm_core::Result<Summary>> {
    let cfg = trainer.config().clone();
    let device = plan.device;
    let rec = McapRecorder::create(
        &plan.dir.join(&plan.log_name),
        &[
            ("config", serde_json::to_value(&cfg)?),
            ("env_protocol", trainer.env_protocol()),
            ("motion_masker", trainer.masker_description()),
            (
                "run",
                json!({"env": plan.env_id, "device": format!("{device:?}"), "params": trainer.agent().param_counts()}),
            ),
        ],
    )?;
    eprintln!(
        "training on {} for {} agent steps, {} parameters, device {device:?}; run directory {}",
        plan.env_id,
        cfg.train.steps,
        trainer.agent().param_counts().total,
        plan.dir.display()
    );
    let mut reporter = progress::Reporter::new(
        cfg.train.steps,
        trainer.counters().env_steps,
        trainer.counters().updates,
    );
    let tb = plan.tensorboard.then(|| plan.dir.join("tensorboard"));
    let result = with_logs(rec, tb, |sinks| {
        trainer.run(sinks, Some(&plan.dir.join("checkpoint")), stop, &mut |p| {
            reporter.update(p)
        })
    });
    reporter.finish();
    result
}

/// Runs `f` with the run's recorder — the MCAP log `rec`, and TensorBoard's event files in
/// `tensorboard` if asked — then closes the logs. The outer error is the logs', the inner one
/// `f`'s: a training error is the one to report, the logs closed as far as they can be.
pub(super) fn with_logs<T>(
    mut rec: McapRecorder,
    tensorboard: Option<PathBuf>,
    f: impl FnOnce(&mut dyn Recorder) -> mawm_core::Result<T>,
) -> Result<mawm_core::Result<T>> {
    let mut tb = tensorboard
        .map(|d| TensorBoardRecorder::create(&d))
        .transpose()?;
    let result = {
        let mut sinks: Vec<&mut dyn Recorder> = vec![&mut rec];
        if let Some(t) = tb.as_mut() {
            sinks.push(t);
        }
        f(&mut Tee(sinks))
    };
    let closed = rec.finish().and(tb.as_mut().map_or(Ok(()), |t| t.finish()));
    match (result, closed) {
        (Err(e), _) => Ok(Err(e)),
        (Ok(s), closed) => closed.map(|()| Ok(s)),
    }
}

/// The comparison the default demo ends with — the trained agent against a random policy —
/// printed and written to `summary.json`.
fn report(
    plan: &TrainPlan,
    cfg: &Config,
    summary: &Summary,
    shifted: &[shifts::ShiftEval],
) -> Result<()> {
    let seed = eval_seed(cfg.train.seed);
    let eval_id = cfg.eval.env_id(&plan.env_id)?;
    let mut random_env = registry::make(&eval_id, seed)?;
    let random = evaluate_random(
        random_env.as_mut(),
        cfg.train.final_evaluation_episodes().max(1),
        &mut Rng::new(seed),
    )?;
    println!(
        "finished {} agent steps, {} updates in {:.0} s (run directory {})",
        summary.counters.env_steps,
        summary.counters.updates,
        summary.wall_secs,
        plan.dir.display()
    );
    if let Some(r) = summary.train_return {
        println!("recent training episodes: mean return {r:.2}");
    }
    if let Some(e) = &summary.final_eval {
        print_eval("agent (actor mode)", e);
    }
    print_eval("random policy     ", &random);
    if let Some(e) = &summary.final_eval {
        println!("agent − random: {:+.2}", e.mean - random.mean);
    }
    shifts::print(shifted);
    write_json(
        &plan.dir.join("summary.json"),
        &json!({"summary": summary, "random": random, "eval_env": eval_id, "shifts": shifted}),
    )
}

mod offline;
pub(crate) mod shifts;
#[cfg(test)]
mod tests;
