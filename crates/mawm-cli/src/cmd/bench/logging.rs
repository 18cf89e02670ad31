//! `mawm bench logging`: what the MCAP log costs. The same seeded run (same config, so the same
//! computation) is trained twice: once with a recorder that discards everything and no images,
//! once with the MCAP recorder and the configured image interval; the difference in wall-clock
//! time is the logging overhead. Time spent inside the recorder calls is reported too.

use std::time::Instant;

use anyhow::{Context, Result};
use mawm_core::config::Config;
use mawm_core::trainer::recorder::Image;
use mawm_core::trainer::recorder::NullRecorder;
use mawm_core::trainer::recorder::Recorder;
use mawm_core::trainer::Trainer;
use serde_json::json;

use crate::logs::mcap::McapRecorder;
use crate::registry;

/// Forwards to a recorder and adds up the time spent in it.
struct Timed<'a> {
    inner: &'a mut dyn Recorder,
    secs: f64,
}

impl Timed<'_> {
    fn time<T>(&mut self, f: impl FnOnce(&mut dyn Recorder) -> T) -> T {
        let t = Instant::now();
        let out = f(self.inner);
        self.secs += t.elapsed().as_secs_f64();
        out
    }
}

impl Recorder for Timed<'_> {
    fn scalars(&mut self, channel: &str, step: u64, values: &[(&str, f64)]) {
        self.time(|r| r.scalars(channel, step, values))
    }
    fn image(&mut self, channel: &str, step: u64, image: &Image) {
        self.time(|r| r.image(channel, step, image))
    }
    fn event(&mut self, channel: &str, step: u64, value: &serde_json::Value) {
        self.time(|r| r.event(channel, step, value))
    }
    fn flush(&mut self) -> mawm_core::Result<()> {
        self.time(|r| r.flush())
    }
}

/// One timed run: (wall seconds, seconds inside the recorder, updates).
fn timed_run(
    cfg: &Config,
    env_id: &str,
    device: tch::Device,
    rec: &mut dyn Recorder,
) -> Result<(f64, f64, u64)> {
    let env = registry::make(env_id, cfg.train.seed)?;
    let mut t = Trainer::new(cfg.clone(), env, registry::masker(env_id)?, device)?;
    let mut timed = Timed {
        inner: rec,
        secs: 0.0,
    };
    let start = Instant::now();
    let s = t.run(&mut timed, None, &|| false, &mut |_| {})?;
    Ok((
        start.elapsed().as_secs_f64(),
        timed.secs,
        s.counters.updates,
    ))
}

/// Runs the comparison and prints one line per run plus the overhead (or one JSON object).
pub fn logging(cfg: Config, env_id: &str, device: tch::Device, json_out: bool) -> Result<()> {
    let mut quiet = cfg.clone();
    quiet.train.image_clip = 0;
    let (t0, _, updates) = timed_run(&quiet, env_id, device, &mut NullRecorder)?;
    let dir = tempfile_dir()?;
    let path = dir.join("bench.mcap");
    let mut rec = McapRecorder::create(&path, &[("config", serde_json::to_value(&cfg)?)])?;
    let (t1, inside, _) = timed_run(&cfg, env_id, device, &mut rec)?;
    let fin = Instant::now();
    rec.finish()?;
    let inside = inside + fin.elapsed().as_secs_f64();
    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    std::fs::remove_dir_all(&dir).ok();
    let overhead = (t1 - t0) / t0 * 100.0;
    if json_out {
        println!(
            "{}",
            json!({"env": env_id, "steps": cfg.train.steps, "updates": updates,
                   "image_clip": cfg.train.image_clip, "image_every_secs": cfg.train.image_every_secs,
                   "image_every": cfg.train.image_every, "log_every": cfg.train.log_every,
                   "secs_without_log": t0, "secs_with_log": t1, "secs_in_recorder": inside,
                   "overhead_percent": overhead, "log_bytes": bytes})
        );
    } else {
        println!(
            "{env_id}, {} agent steps, {updates} updates (metrics every {} steps; image clips of {} steps at the start, the first update, then at least every {} s and every {} updates)",
            cfg.train.steps,
            cfg.train.log_every,
            cfg.train.image_clip,
            cfg.train.image_every_secs,
            cfg.train.image_every
        );
        println!("  without logging (null recorder, no images): {t0:8.2} s");
        println!(
            "  with the MCAP log ({:.1} MiB):              {t1:8.2} s, {inside:.3} s inside the recorder",
            bytes as f64 / (1 << 20) as f64
        );
        println!(
            "  logging overhead: {overhead:+.2} % of wall-clock ({:.2} % spent in recorder calls)",
            inside / t1 * 100.0
        );
    }
    Ok(())
}

fn tempfile_dir() -> Result<std::path::PathBuf> {
    let d = std::env::temp_dir().join(format!("mawm-bench-{}", std::process::id()));
    std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
    Ok(d)
}
