//! `mawm bench`: which benchmark, its flags, and running it.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Result};
use clap::{Args, ValueEnum};
use mawm_core::Preset;

use super::{resolve_config, resolve_device, ConfigArgs};

#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum BenchKind {
    /// The same seeded run with a discarding recorder (no images) and with the MCAP log.
    Logging,
    /// One training update (world model, actor-critic, both) and one acting step: times,
    /// FLOPs, GFLOP/s against this machine's matmul rate, peak RSS.
    Update,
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
    /// `update`: mawm (the preset as it is) or dreamerv3 (every MAWM addition off).
    #[arg(long, value_enum, default_value = "mawm")]
    mode: crate::bench::update::Mode,
    /// libtorch intra-op threads (default: the trainer's choice for the preset and device).
    #[arg(long)]
    threads: Option<i32>,
    /// `update`: timed rounds (each: one world-model step, one actor-critic step, one whole
    /// update, `--act-steps` acting steps); the median is reported.
    #[arg(long, default_value_t = 5)]
    rounds: usize,
    /// `update`: acting steps per round.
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
    /// `soak`: seed of the run and of the kill moments.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

pub(crate) fn bench_cmd(a: BenchArgs) -> Result<ExitCode> {
    let device = resolve_device(&a.device)?;
    mawm_core::runtime::tune_process(device);
    let layered = resolve_config(&a.config, Preset::Tiny, None)?;
    let (mut cfg, preset) = (layered.cfg, layered.preset);
    cfg.train.steps = a.steps;
    cfg.train.eval_every = 0;
    cfg.validate()?;
    if let Some(n) = a.threads {
        if n < 1 {
            bail!("--threads must be at least 1");
        }
        tch::set_num_threads(n);
    }
    match a.what {
        BenchKind::Logging => crate::bench::logging(cfg, &a.env, device, a.json)?,
        BenchKind::Memory => {
            let report = crate::bench::memory::run(cfg, &a.env, device, a.updates)?;
            if a.json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                crate::bench::memory::print(&report);
            }
        }
        BenchKind::Soak => {
            let report = crate::bench::soak::run(&crate::bench::soak::Plan {
                kills: a.kills,
                steps: a.steps,
                seed: a.seed,
                dir: a.dir.clone(),
            })?;
            if a.json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                crate::bench::soak::print(&report);
            }
            if !report.passed {
                return Ok(ExitCode::from(1));
            }
        }
        BenchKind::Checkpoint => {
            let report = crate::bench::checkpoint::run(a.stored, a.new, a.dir.clone())?;
            if a.json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                crate::bench::checkpoint::print(&report);
            }
        }
        BenchKind::Update => {
            let report = crate::bench::update::run(&crate::bench::update::Plan {
                preset: preset.to_string(),
                cfg,
                mode: a.mode,
                device,
                rounds: a.rounds,
                act_steps: a.act_steps,
            })?;
            if a.json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                crate::bench::update::print(&report);
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
