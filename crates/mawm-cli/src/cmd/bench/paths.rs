//! `mawm bench paths`: what each CPU speed path gains, measured in one process.
//!
//! For every round and every path, one whole update and `--act-steps` acting steps are timed
//! with every path on and again with that one path off, back to back (which goes first
//! alternates from round to round), on one agent at the preset's sizes. A path's gain is the
//! median over rounds of these paired ratios (off ÷ on: above 1 means the path is faster), with
//! a 95 % bootstrap interval over the rounds. Pairs seconds apart cancel the slow drift of a
//! shared machine that separate benchmark processes minutes apart cannot. The pairs share one
//! process's allocator, so a path whose gain is in memory (a smaller peak, fewer fresh pages)
//! shows less here than in a process that never runs it: confirm such a path with `bench
//! update --without` in separate processes.

use anyhow::{Context, Result};
use mawm_core::config::Mode;
use mawm_core::runtime::speed_paths::switch_off;
use mawm_core::runtime::SpeedPath;
use mawm_core::stats::{Aggregate, Bootstrap, Interval, Scores};
use serde::Serialize;

use super::update::{Plan, Rig, Timing};

/// The gain a path must show at some preset to earn its place (docs/speed.md).
pub const KEEP_RATIO: f64 = 1.03;

/// One step kind's times with the path on and off, and their paired ratio.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Paired {
    /// Median time with every path on, in seconds.
    pub on_median_s: f64,
    /// Median time with this path off, in seconds.
    pub off_median_s: f64,
    /// Median over rounds of off ÷ on, with its 95 % interval.
    pub ratio: Interval,
}

/// One path's row.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub path: String,
    pub update: Paired,
    pub act: Paired,
}

/// Everything `mawm bench paths` prints.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub preset: String,
    pub mode: Mode,
    pub device: String,
    pub threads: i64,
    pub rounds: usize,
    pub act_steps: usize,
    pub rows: Vec<Row>,
}

/// Times of one path's rounds: `[update, act]` with it on and with it off.
#[derive(Default)]
struct Samples {
    on: [Vec<f64>; 2],
    off: [Vec<f64>; 2],
}

impl Samples {
    fn paired(&self, k: usize) -> Result<Paired> {
        let ratios: Vec<f64> = self.off[k]
            .iter()
            .zip(&self.on[k])
            .map(|(off, on)| off / on)
            .collect();
        let scores = Scores::new(vec![ratios])?;
        let boot = Bootstrap {
            reps: 10_000,
            ..Bootstrap::default()
        };
        let ratio = boot.intervals(&scores, &[Aggregate::RunMedian])?[0];
        Ok(Paired {
            on_median_s: Timing::of(self.on[k].clone()).median_s,
            off_median_s: Timing::of(self.off[k].clone()).median_s,
            ratio,
        })
    }
}

/// Runs the measurement of `paths` (each against every path on); leaves every path on.
pub fn run(plan: &Plan, paths: &[SpeedPath]) -> Result<Report> {
    let device = plan.device;
    let steps = plan.act_steps.max(1);
    switch_off(&[]);
    let mut rig = Rig::new(plan)?;
    // A path's plain way has one-off costs of its own (oneDNN primitives for shapes it has
    // not run yet): one untimed update and acting with each path off first.
    for p in paths {
        switch_off(&[*p]);
        rig.time_update(device)?;
        rig.time_act(device, steps)?;
    }
    switch_off(&[]);
    let mut samples: Vec<Samples> = paths.iter().map(|_| Samples::default()).collect();
    for round in 0..plan.rounds.max(1) {
        for (p, s) in paths.iter().zip(&mut samples) {
            let order = if round % 2 == 0 {
                [false, true]
            } else {
                [true, false]
            };
            let alone = [*p];
            for off in order {
                switch_off(if off { &alone[..] } else { &[] });
                let t = [rig.time_update(device)?, rig.time_act(device, steps)?];
                let into = if off { &mut s.off } else { &mut s.on };
                for (v, x) in into.iter_mut().zip(t) {
                    v.push(x);
                }
            }
            switch_off(&[]);
        }
        eprintln!("bench paths: round {}/{}", round + 1, plan.rounds.max(1));
    }
    let rows = paths
        .iter()
        .zip(&samples)
        .map(|(p, s)| {
            Ok(Row {
                path: p.name().to_string(),
                update: s
                    .paired(0)
                    .with_context(|| format!("{p}: the update's ratio"))?,
                act: s
                    .paired(1)
                    .with_context(|| format!("{p}: the acting ratio"))?,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(Report {
        preset: plan.preset.clone(),
        mode: plan.mode,
        device: format!("{device:?}"),
        threads: tch::get_num_threads() as i64,
        rounds: plan.rounds.max(1),
        act_steps: steps,
        rows,
    })
}

/// The report as a markdown table.
pub fn print(r: &Report) {
    println!(
        "mawm bench paths: preset {}, mode {:?}, device {}, {} threads; {} rounds, {} acting steps each",
        r.preset, r.mode, r.device, r.threads, r.rounds, r.act_steps
    );
    println!("ratio = median over rounds of (path off ÷ path on), 95 % interval; above 1: the path is faster");
    println!();
    println!("| path | update on | update off/on | act on | act off/on | ≥ {KEEP_RATIO} |");
    println!("|---|---:|---|---:|---|---|");
    for row in &r.rows {
        let cell = |x: &Interval| format!("{:.3} [{:.3}, {:.3}]", x.point, x.lo, x.hi);
        let pays = row.update.ratio.point >= KEEP_RATIO || row.act.ratio.point >= KEEP_RATIO;
        println!(
            "| `{}` | {:.1} ms | {} | {:.2} ms | {} | {} |",
            row.path,
            row.update.on_median_s * 1e3,
            cell(&row.update.ratio),
            row.act.on_median_s * 1e3,
            cell(&row.act.ratio),
            if pays { "yes" } else { "no" }
        );
    }
}
