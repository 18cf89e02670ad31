//! `mawm bench memory`: resident memory over a long run. A run of the preset
//! (default `tiny` on `dot`) with the MCAP log trains for `--updates` updates (one per agent step
//! after the prefill) in 20 segments; after each, the resident set and the replay's allocation
//! are recorded. Growth of the resident set beyond what the replay allocated is what a leak
//! would show.

use anyhow::Result;
use mawm_core::config::Config;
use mawm_core::trainer::Trainer;
use serde::Serialize;

use crate::logs::mcap::McapRecorder;
use crate::registry;

/// A `/proc/self/status` memory field (`VmRSS:`, `VmHWM:`) in MiB; `None` without /proc.
pub fn proc_status_mib(key: &str) -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with(key))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

#[derive(Debug, Serialize)]
pub struct Sample {
    pub updates: u64,
    pub env_steps: u64,
    pub rss_mib: f64,
    pub replay_mib: f64,
}

#[derive(Debug, Serialize)]
pub struct Report {
    pub samples: Vec<Sample>,
    /// Resident set growth from the first sample to the last, and that part of it the replay
    /// does not account for.
    pub rss_growth_mib: f64,
    pub growth_beyond_replay_mib: f64,
    pub secs: f64,
}

fn rss_mib() -> f64 {
    proc_status_mib("VmRSS:").unwrap_or(f64::NAN)
}

pub fn run(mut cfg: Config, env_id: &str, device: tch::Device, updates: u64) -> Result<Report> {
    anyhow::ensure!(updates >= 20, "--updates must be at least 20");
    cfg.train.updates_per_step = 1.0;
    cfg.train.eval_every = 0;
    let end = cfg.train.prefill + updates;
    cfg.train.steps = cfg.train.prefill + 1;
    let tmp = tempfile::tempdir()?;
    let mut rec = McapRecorder::create(
        &tmp.path().join("memory.mcap"),
        &[("config", serde_json::to_value(&cfg)?)],
    )?;
    let env = registry::make(env_id, cfg.train.seed)?;
    let mut t = Trainer::new(cfg.clone(), env, registry::masker(env_id)?, device)?;
    let started = std::time::Instant::now();
    let mut samples = Vec::new();
    let segment = updates / 20;
    let mut target = cfg.train.steps;
    while target <= end {
        t.set_total_steps(target);
        t.run(&mut rec, None, &|| false, &mut |_| {})?;
        samples.push(Sample {
            updates: t.counters().updates,
            env_steps: t.counters().env_steps,
            rss_mib: rss_mib(),
            replay_mib: t.replay().bytes() as f64 / 1048576.0,
        });
        eprintln!(
            "{:>6} updates: RSS {:.0} MiB, replay {:.0} MiB",
            t.counters().updates,
            samples.last().map_or(0.0, |s| s.rss_mib),
            samples.last().map_or(0.0, |s| s.replay_mib)
        );
        target += segment;
    }
    rec.finish()?;
    let (a, b) = (&samples[0], &samples[samples.len() - 1]);
    Ok(Report {
        rss_growth_mib: b.rss_mib - a.rss_mib,
        growth_beyond_replay_mib: (b.rss_mib - a.rss_mib) - (b.replay_mib - a.replay_mib),
        samples,
        secs: started.elapsed().as_secs_f64(),
    })
}

pub fn print(r: &Report) {
    let (a, b) = (&r.samples[0], &r.samples[r.samples.len() - 1]);
    println!(
        "{} → {} updates in {:.0} s: RSS {:.0} → {:.0} MiB (+{:.0}), replay {:.0} → {:.0} MiB; growth beyond the replay {:+.1} MiB",
        a.updates, b.updates, r.secs, a.rss_mib, b.rss_mib, r.rss_growth_mib, a.replay_mib, b.replay_mib, r.growth_beyond_replay_mib
    );
}
