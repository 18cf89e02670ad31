//! `mawm train --offline DATASET`: training from a recorded dataset — resolved into a plan
//! (the dataset opened and checked, the configuration layered, the evaluation environment
//! checked against the dataset's actions), then executed with the same run directory, logs,
//! checkpoints, Ctrl-C and `--resume` as online training, on a clock of updates.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use mawm_core::config::Config;
use mawm_core::config::Preset;
use mawm_core::data::Dataset;
use mawm_core::trainer::evaluation::eval_seed;
use mawm_core::trainer::{OfflineTrainer, Summary};
use serde_json::json;
use tch::Device;

use super::{edit_config, TrainArgs};
use crate::cmd::{
    default_run_dir, now_unix, print_eval, read_run_info, resolve_config, resolve_device,
    write_json, OfflineInfo, RunInfo,
};
use crate::logs::mcap::McapRecorder;
use crate::{progress, registry};

/// Everything an offline run will do, decided and checked before anything is written.
pub(crate) struct OfflinePlan {
    dir: PathBuf,
    dataset: Dataset,
    device: Device,
    updates: u64,
    eval_env: Option<String>,
    eval_data: Vec<PathBuf>,
    start: OfflineStart,
    log_name: String,
    tensorboard: bool,
}

enum OfflineStart {
    Fresh {
        cfg: Box<Config>,
        info: Box<RunInfo>,
    },
    Resume {
        sets: Vec<String>,
    },
}

/// The plan of an offline run (`--offline`, or `--resume` of a run that was one); `None` for
/// an online run.
pub(crate) fn resolve(a: &TrainArgs) -> Result<Option<OfflinePlan>> {
    if let Some(ds) = &a.offline {
        return resolve_fresh(a, ds).map(Some);
    }
    let Some(dir) = &a.resume else {
        return Ok(None);
    };
    let run = read_run_info(dir)?;
    match run.offline {
        Some(o) => resolve_resume(a, dir, o).map(Some),
        None => Ok(None),
    }
}

fn open_dataset(dir: &Path) -> Result<Dataset> {
    let ds = Dataset::open(dir)?;
    if !ds.manifest().complete {
        bail!(
            "the recording of {} stopped at {} of {} steps; finish it with the same `mawm data record` command first",
            dir.display(),
            ds.manifest().steps,
            ds.manifest().header.target_steps
        );
    }
    Ok(ds)
}

/// The evaluation environment, checked to act as the dataset's did.
fn check_eval_env(id: &str, ds: &Dataset) -> Result<()> {
    registry::check_id(id)?;
    let space = registry::make(id, 0)?.action_space();
    let own = &ds.manifest().header.action_space;
    if own != &space {
        bail!(
            "--eval-env {id} acts in {space:?}, the dataset {} was recorded with {own:?} (the agent learns the dataset's actions)",
            ds.dir().display()
        );
    }
    Ok(())
}

fn resolve_fresh(a: &TrainArgs, ds_dir: &Path) -> Result<OfflinePlan> {
    let device = resolve_device(&a.device)?;
    let dataset = open_dataset(ds_dir)?;
    let Some(updates) = a.updates.filter(|&u| u > 0) else {
        bail!("an offline run needs its budget: --updates N (at least 1)");
    };
    let env_id = dataset.manifest().header.env.clone();
    let mut layered = resolve_config(&a.config, Preset::Tiny, Some(&env_id))?;
    if let Some(s) = a.seed {
        layered.cfg.train.seed = s;
    }
    layered.cfg.validate()?;
    if !layered.cfg.eval.env.trim().is_empty() || !layered.cfg.eval.shifts.is_empty() {
        bail!("eval.env and eval.shifts are for online runs: an offline run evaluates in the environment --eval-env names (and `mawm eval --run RUN --shift NAME` evaluates it under shifts)");
    }
    if let Some(e) = &a.eval_env {
        check_eval_env(e, &dataset)?;
    }
    let mut names = std::collections::BTreeSet::new();
    for d in &a.eval_data {
        if !names.insert(d.file_name()) {
            bail!(
                "--eval-data {}: another held-out dataset has the same directory name (each one's metrics go to RUN/eval-wm/NAME)",
                d.display()
            );
        }
        let held = Dataset::open(d).with_context(|| format!("--eval-data {}", d.display()))?;
        if held.manifest().header.action_space != dataset.manifest().header.action_space {
            bail!(
                "--eval-data {}: recorded with other actions than the training dataset",
                d.display()
            );
        }
    }
    let dir = a
        .out
        .clone()
        .unwrap_or_else(|| default_run_dir(&format!("{env_id}-offline")));
    if dir.exists() && std::fs::read_dir(&dir).map_or(true, |mut d| d.next().is_some()) {
        bail!(
            "run directory {} already exists; continue it with `mawm train --resume {}` or choose another --out",
            dir.display(),
            dir.display()
        );
    }
    let info = RunInfo {
        env: env_id,
        preset: layered.preset.to_string(),
        seed: layered.cfg.train.seed,
        protocol: layered.protocol,
        mode: layered.mode,
        mawm_version: env!("CARGO_PKG_VERSION").into(),
        created_unix: now_unix(),
        offline: Some(OfflineInfo {
            dataset: ds_dir.to_path_buf(),
            updates,
            eval_env: a.eval_env.clone(),
            eval_data: a.eval_data.clone(),
        }),
    };
    Ok(OfflinePlan {
        dir,
        dataset,
        device,
        updates,
        eval_env: a.eval_env.clone(),
        eval_data: a.eval_data.clone(),
        start: OfflineStart::Fresh {
            cfg: Box::new(layered.cfg),
            info: Box::new(info),
        },
        log_name: "log.mcap".into(),
        tensorboard: a.tensorboard,
    })
}

fn resolve_resume(a: &TrainArgs, dir: &Path, o: OfflineInfo) -> Result<OfflinePlan> {
    let device = resolve_device(&a.device)?;
    let dataset = open_dataset(&o.dataset).with_context(|| {
        format!(
            "the dataset of the offline run {} ({})",
            dir.display(),
            o.dataset.display()
        )
    })?;
    super::check_schedule_only(dir, &a.config.sets, None)?;
    Ok(OfflinePlan {
        dir: dir.to_path_buf(),
        dataset,
        device,
        updates: a.updates.unwrap_or(o.updates),
        eval_env: o.eval_env,
        eval_data: o.eval_data,
        start: OfflineStart::Resume {
            sets: a.config.sets.clone(),
        },
        log_name: super::resume_log_name(dir),
        tensorboard: a.tensorboard,
    })
}

fn build(plan: &OfflinePlan) -> Result<OfflineTrainer> {
    let dir = &plan.dir;
    let mut t = match &plan.start {
        OfflineStart::Fresh { cfg, info } => {
            let t = OfflineTrainer::new((**cfg).clone(), &plan.dataset, plan.device)?;
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            write_json(&dir.join("run.json"), info)?;
            write_json(&dir.join("config.json"), cfg)?;
            t
        }
        OfflineStart::Resume { sets } => {
            let ck = dir.join("checkpoint");
            let mut edited = Ok(());
            let t =
                OfflineTrainer::resume(&ck, &plan.dataset, plan.device, |c| {
                    match edit_config(c, sets, None) {
                        Ok(e) => *c = e,
                        Err(e) => edited = Err(e),
                    }
                })
                .with_context(|| format!("resuming {}", dir.display()))?;
            edited?;
            eprintln!(
                "resuming {} at update {} of {}",
                dir.display(),
                t.counters().updates,
                plan.updates
            );
            t
        }
    };
    if let Some(e) = &plan.eval_env {
        let env = registry::make(e, eval_seed(t.config().train.seed))?;
        t = t.with_eval_env(env);
    }
    Ok(t)
}

/// Trains with the logs and a progress bar, then closes the logs; the outer error is the
/// logs', the inner one the training's.
fn run_logged(
    plan: &OfflinePlan,
    t: &mut OfflineTrainer,
    stop: &dyn Fn() -> bool,
) -> Result<mawm_core::Result<Summary>> {
    let cfg = t.config().clone();
    let m = plan.dataset.manifest();
    let rec = McapRecorder::create(
        &plan.dir.join(&plan.log_name),
        &[
            ("config", serde_json::to_value(&cfg)?),
            ("env_protocol", m.header.protocol.clone()),
            ("motion_masker", m.header.masker.clone()),
            (
                "run",
                json!({"env": m.header.env, "offline": plan.dataset.dir(), "device": format!("{:?}", plan.device), "params": t.agent().param_counts()}),
            ),
        ],
    )?;
    eprintln!(
        "training offline on {} ({}: {} episodes, {} steps) for {} updates, {} parameters, device {:?}; run directory {}",
        plan.dataset.dir().display(),
        m.header.env,
        m.episodes,
        m.steps,
        plan.updates,
        t.agent().param_counts().total,
        plan.device,
        plan.dir.display()
    );
    let mut bar = progress::Counter::new(plan.updates, t.counters().updates, "updates");
    let tb = plan.tensorboard.then(|| plan.dir.join("tensorboard"));
    let result = super::with_logs(rec, tb, |sinks| {
        t.run(
            plan.updates,
            sinks,
            Some(&plan.dir.join("checkpoint")),
            stop,
            &mut |p| bar.update(p.updates),
        )
    });
    bar.finish();
    result
}

pub(crate) fn execute(plan: OfflinePlan) -> Result<ExitCode> {
    mawm_core::runtime::tune_process(plan.device);
    let mut t = build(&plan)?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("installing the signal handler")?;
    }
    let ck = plan.dir.join("checkpoint");
    let summary = run_logged(&plan, &mut t, &|| stop.load(Ordering::SeqCst))?.map_err(|e| {
        let kept = mawm_core::checkpoint::latest_step(&ck)
            .map(|s| {
                format!(
                    "its last checkpoint (update {s}) in {} is kept",
                    ck.display()
                )
            })
            .unwrap_or_else(|| "it has no checkpoint yet".into());
        anyhow::Error::new(e).context(format!(
            "offline training stopped at update {}; {kept}",
            t.counters().updates
        ))
    })?;
    if summary.interrupted {
        eprintln!(
            "interrupted at update {} of {}: checkpoint written to {}. Continue with: mawm train --resume {}",
            summary.counters.updates,
            plan.updates,
            ck.display(),
            plan.dir.display()
        );
        return Ok(ExitCode::from(130));
    }
    println!(
        "finished {} updates in {:.0} s on {} (run directory {})",
        summary.counters.updates,
        summary.wall_secs,
        plan.dataset.dir().display(),
        plan.dir.display()
    );
    if let Some(e) = &summary.final_eval {
        print_eval(
            &format!(
                "agent in {} (actor mode)",
                plan.eval_env.as_deref().unwrap_or("?")
            ),
            e,
        );
    }
    // The world-model evaluation before `summary.json`, which marks the run finished.
    for d in &plan.eval_data {
        let o = crate::cmd::eval_wm::Options::default();
        let (r, out) = crate::cmd::eval_wm::evaluate(&plan.dir, d, &o, plan.device)?;
        let at = |k: usize| r.horizons.get(k).map_or(f64::NAN, |h| h.moving_mse);
        println!(
            "world model open loop on {} ({} windows): moving-pixel MSE {:.4} / {:.4} / {:.4} at k = 1 / 5 / 15 ({})",
            d.display(),
            r.windows,
            at(1),
            at(5),
            at(15),
            out.display()
        );
    }
    write_json(
        &plan.dir.join("summary.json"),
        &json!({ "summary": summary }),
    )?;
    Ok(ExitCode::SUCCESS)
}
