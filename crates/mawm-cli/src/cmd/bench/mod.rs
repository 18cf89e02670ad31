//! `mawm bench …`: what a feature or an update costs, printed as numbers — which benchmark,
//! its flags, and running it.
//!
//! - [`logging`]: the same seeded run with and without the MCAP log;
//! - [`update`]: one training update (world model, actor-critic, both) and one acting step,
//!   with FLOPs from the layer shapes, achieved GFLOP/s against this machine's matmul rate,
//!   and peak memory;
//! - [`paths`]: what each CPU speed path gains, its on and off runs paired in one process;
//! - [`checkpoint`]: checkpoints of a large replay (first, incremental, read back);
//! - [`soak`]: a training SIGKILLed at random moments and resumed each time;
//! - [`memory`]: resident memory over a long run, against what the replay allocates.

pub mod checkpoint;
pub mod logging;
pub mod memory;
pub mod paths;
pub mod soak;
pub mod update;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use mawm_core::config::Config;
use mawm_core::config::Preset;
use mawm_core::runtime::SpeedPath;

use super::{resolve_config, resolve_device, ConfigArgs};
use crate::registry;

#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum BenchKind {
    /// The same seeded run with a discarding recorder (no images) and with the MCAP log.
    Logging,
    /// One training update (world model, actor-critic, both) and one acting step: times,
    /// FLOPs, GFLOP/s against this machine's matmul rate, peak RSS.
    Update,
    /// What each CPU speed path gains: an update and `--act-steps` acting steps with every
    /// path on and with that path off, back to back, `--rounds` times; paired ratios.
    Paths,
    /// Checkpoints of a replay of `--stored` synthetic steps: the first, an incremental one
    /// after `--new` more, and the read-back of a resume (time, transient memory, bytes).
    Checkpoint,
    /// A tiny training SIGKILLed `--kills` times at random moments and resumed each time;
    /// checks checkpoints, logs, work lost and the final state against an uninterrupted run.
    Soak,
    /// Resident memory over `--updates` updates of a training with the MCAP log, against the
    /// replay's allocation (a leak shows as growth beyond it).
    Memory,
}

#[derive(Args, Debug)]
pub(crate) struct BenchArgs {
    #[arg(value_enum)]
    what: BenchKind,
    #[arg(long, default_value = "dot")]
    env: String,
    #[command(flatten)]
    config: ConfigArgs,
    /// Agent steps per run (`logging`, `soak`; default: 1,000).
    #[arg(long, default_value_t = 1000)]
    steps: u64,
    #[arg(long, default_value = "cpu")]
    device: String,
    /// libtorch intra-op threads (default: the trainer's choice for the preset and device).
    #[arg(long)]
    threads: Option<i32>,
    /// `update`: timed rounds (each: one world-model step, one actor-critic step, one whole
    /// update, `--act-steps` acting steps); the median is reported. `paths`: rounds of pairs.
    #[arg(long, default_value_t = 5)]
    rounds: usize,
    /// `update`, `paths`: acting steps per round.
    #[arg(long, default_value_t = 50)]
    act_steps: usize,
    /// `checkpoint`: steps in the replay (its capacity) and steps added before the second
    /// checkpoint.
    #[arg(long, default_value_t = 100_000)]
    stored: u64,
    #[arg(long, default_value_t = 10_000)]
    new: u64,
    /// `checkpoint`, `soak`: where to write (default: the system's temporary directory).
    #[arg(long)]
    dir: Option<PathBuf>,
    /// `memory`: updates to run.
    #[arg(long, default_value_t = 10_000)]
    updates: u64,
    /// `soak`: kills (each followed by a resume).
    #[arg(long, default_value_t = 20)]
    kills: usize,
    /// `soak`: files of the newest checkpoint to damage, one after each of the first N kills
    /// (random bytes flipped, truncated or deleted); each must be detected.
    #[arg(long, default_value_t = 0)]
    damage: usize,
    /// `soak`: seed of the run and of the kill moments.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// CPU speed paths to switch off, comma-separated (`--without help` lists them): the same
    /// function computed the plain way, to measure what each path gains.
    #[arg(long, value_delimiter = ',')]
    without: Vec<String>,
    /// `paths`: the speed paths to measure, comma-separated (default: all of them).
    #[arg(long, value_delimiter = ',')]
    paths: Vec<String>,
}

/// What `mawm bench` measures, resolved from its flags.
#[derive(Debug)]
pub(crate) enum Job {
    Logging {
        cfg: Config,
        env: String,
    },
    Memory {
        cfg: Config,
        env: String,
        updates: u64,
    },
    Soak(soak::Plan),
    Checkpoint {
        stored: u64,
        new: u64,
        dir: Option<PathBuf>,
    },
    Update(update::Plan),
    Paths(update::Plan, Vec<SpeedPath>),
}

/// A benchmark and the process settings it runs under.
#[derive(Debug)]
pub(crate) struct BenchPlan {
    pub(crate) job: Job,
    pub(crate) device: tch::Device,
    /// libtorch intra-op threads, when `--threads` sets them.
    pub(crate) threads: Option<i32>,
    /// The speed paths switched off.
    pub(crate) without: Vec<SpeedPath>,
    pub(crate) json: bool,
}

/// `mawm bench`: [`resolve`], then [`execute`].
pub(crate) fn bench_cmd(a: BenchArgs) -> Result<ExitCode> {
    execute(resolve(&a)?)
}

/// Flags into a [`BenchPlan`]: the layered config (`tiny` unless `--preset`) with `--steps`
/// and no evaluation, the device and thread count, checked; changes no process setting.
pub(crate) fn resolve(a: &BenchArgs) -> Result<BenchPlan> {
    let device = resolve_device(&a.device)?;
    let layered = resolve_config(&a.config, Preset::Tiny, None)?;
    let (mut cfg, preset, layered_mode) = (layered.cfg, layered.preset, layered.mode);
    cfg.train.steps = a.steps;
    cfg.train.eval_every = 0;
    cfg.validate()?;
    if a.threads.is_some_and(|n| n < 1) {
        bail!("--threads must be at least 1");
    }
    let env = a.env.clone();
    if matches!(a.what, BenchKind::Logging | BenchKind::Memory) {
        registry::check_id(&env)?;
    }
    let job = match a.what {
        BenchKind::Logging => Job::Logging { cfg, env },
        BenchKind::Memory => Job::Memory {
            cfg,
            env,
            updates: a.updates,
        },
        BenchKind::Soak => Job::Soak(soak::Plan {
            kills: a.kills,
            steps: a.steps,
            seed: a.seed,
            dir: a.dir.clone(),
            damage: a.damage,
        }),
        BenchKind::Checkpoint => {
            if a.stored < 1 || a.new < 1 {
                bail!("--stored and --new must be at least 1");
            }
            Job::Checkpoint {
                stored: a.stored,
                new: a.new,
                dir: a.dir.clone(),
            }
        }
        BenchKind::Update | BenchKind::Paths => {
            if a.rounds < 1 {
                bail!("--rounds must be at least 1");
            }
            let u = update::Plan {
                preset: preset.to_string(),
                cfg,
                mode: layered_mode,
                device,
                rounds: a.rounds,
                act_steps: a.act_steps,
            };
            if a.what == BenchKind::Paths {
                let paths = if a.paths.is_empty() {
                    SpeedPath::ALL.to_vec()
                } else {
                    parse_paths(&a.paths).context("--paths")?
                };
                Job::Paths(u, paths)
            } else {
                Job::Update(u)
            }
        }
    };
    let without = parse_paths(&a.without).context("--without")?;
    if a.what == BenchKind::Paths && !without.is_empty() {
        bail!("--without is for `bench update`; `bench paths` switches each path off in turn (choose them with --paths)");
    }
    if a.what != BenchKind::Paths && !a.paths.is_empty() {
        bail!("--paths is for `bench paths`; to run `bench update` with paths off, use --without");
    }
    Ok(BenchPlan {
        job,
        device,
        threads: a.threads,
        without,
        json: a.json,
    })
}

/// Speed-path names into paths.
fn parse_paths(names: &[String]) -> Result<Vec<SpeedPath>> {
    Ok(names
        .iter()
        .map(|s| s.trim().parse::<SpeedPath>())
        .collect::<std::result::Result<Vec<_>, _>>()?)
}

/// Prints a report as one JSON object or as text.
fn emit<R: serde::Serialize>(json: bool, report: &R, print: impl Fn(&R)) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(report)?);
    } else {
        print(report);
    }
    Ok(())
}

/// Applies the process settings (allocator/OpenMP tuning for the device, threads), then runs
/// the benchmark. Exit status 1 when a soak finds a fault.
pub(crate) fn execute(plan: BenchPlan) -> Result<ExitCode> {
    mawm_core::runtime::tune_process(plan.device);
    if let Some(n) = plan.threads {
        mawm_core::runtime::set_threads(n);
    }
    mawm_core::runtime::speed_paths::switch_off(&plan.without);
    let (device, json) = (plan.device, plan.json);
    match plan.job {
        Job::Logging { cfg, env } => logging::logging(cfg, &env, device, json)?,
        Job::Memory { cfg, env, updates } => {
            let report = crate::cmd::bench::memory::run(cfg, &env, device, updates)?;
            emit(json, &report, crate::cmd::bench::memory::print)?;
        }
        Job::Soak(p) => {
            let report = soak::run(&p)?;
            emit(json, &report, soak::print)?;
            if !report.passed {
                return Ok(ExitCode::from(1));
            }
        }
        Job::Checkpoint { stored, new, dir } => {
            let report = crate::cmd::bench::checkpoint::run(stored, new, dir)?;
            emit(json, &report, crate::cmd::bench::checkpoint::print)?;
        }
        Job::Update(p) => {
            let report = update::run(&p, &plan.without)?;
            emit(json, &report, update::print)?;
        }
        Job::Paths(p, paths) => {
            let report = paths::run(&p, &paths)?;
            emit(json, &report, paths::print)?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests;
