//! The per-shift table of a study that names `shifts`: each run's agent played clean and under
//! each shift on the same episodes at its end (`summary.json`'s `shifts`), summarised per
//! environment, shift and variant over seeds.

use anyhow::Result;
use mawm_core::stats::{Aggregate, Bootstrap, Interval, Scores};
use serde::Serialize;

use super::{ci, RunResult};
use crate::cmd::study::plan::Plan;

/// One environment × shift × variant.
#[derive(Debug, Clone, Serialize)]
pub struct ShiftRow {
    pub env: String,
    pub shift: String,
    pub variant: String,
    /// Runs with both evaluations.
    pub seeds: usize,
    /// Mean return over those runs, clean (the paired evaluation) and shifted.
    pub clean: Interval,
    pub shifted: Interval,
    /// Shifted − clean, per run, then over runs.
    pub change: Interval,
}

/// Per run of `variant` on `env`: (clean mean, shifted mean) under `shift`.
fn pairs(results: &[RunResult], env: &str, variant: &str, shift: &str) -> Vec<(f64, f64)> {
    results
        .iter()
        .filter(|r| r.env == env && r.variant == variant)
        .filter_map(|r| {
            let clean = r.shifts.iter().find(|s| s.shift.is_none())?.mean;
            let shifted = r
                .shifts
                .iter()
                .find(|s| s.shift.as_deref() == Some(shift))?
                .mean;
            (clean.is_finite() && shifted.is_finite()).then_some((clean, shifted))
        })
        .collect()
}

pub(super) fn shift_rows(
    plan: &Plan,
    results: &[RunResult],
    boot: Bootstrap,
) -> Result<Vec<ShiftRow>> {
    let mut rows = Vec::new();
    let mean_ci = |x: Vec<f64>| -> Result<Interval> {
        Ok(boot.intervals(&Scores::new(vec![x])?, &[Aggregate::Mean])?[0])
    };
    for env in &plan.envs {
        for shift in &plan.shifts {
            for v in &plan.variants {
                let p = pairs(results, env, &v.name, shift);
                if p.is_empty() {
                    continue;
                }
                rows.push(ShiftRow {
                    env: env.clone(),
                    shift: shift.clone(),
                    variant: v.name.clone(),
                    seeds: p.len(),
                    clean: mean_ci(p.iter().map(|x| x.0).collect())?,
                    shifted: mean_ci(p.iter().map(|x| x.1).collect())?,
                    change: mean_ci(p.iter().map(|x| x.1 - x.0).collect())?,
                });
            }
        }
    }
    Ok(rows)
}

/// The table in `report.md`.
pub(super) fn markdown(rows: &[ShiftRow]) -> String {
    let mut s = String::from(
        "\n## Under visual shifts\n\nEach run's final agent played clean and under each shift on \
         the same episodes (`eval.shifts`); mean return over runs and the change (shifted − \
         clean, per run, then averaged), with 95 % intervals over runs.\n\n\
         | environment | shift | variant | runs | clean | shifted | change |\n\
         |---|---|---|---:|---|---|---|\n",
    );
    for r in rows {
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            r.env,
            r.shift,
            r.variant,
            r.seeds,
            ci(&r.clean),
            ci(&r.shifted),
            ci(&r.change)
        );
    }
    s
}
