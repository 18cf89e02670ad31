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

/// One environment × shift × variant × horizon of an offline study with shifts.
#[derive(Debug, Clone, Serialize)]
pub struct WmShiftRow {
    pub env: String,
    pub shift: String,
    pub variant: String,
    pub horizon: usize,
    /// Runs evaluated on both held-out sets.
    pub runs: usize,
    /// Mean moving-pixel MSE over those runs on the clean and the shifted held-out set.
    pub clean_mse: f64,
    pub shifted_mse: f64,
    /// Shifted ÷ clean, per run, then the mean over runs (above 1: the shift hurts).
    pub ratio: Interval,
    /// That per-run ratio, the variant's mean over the baseline's (below 1: the variant's
    /// error grows less under the shift); absent for the baseline.
    pub vs_baseline: Option<Interval>,
}

/// Per run of `variant` on `env`: (clean, shifted) moving-pixel MSE at horizon `k`.
fn wm_pairs(
    results: &[RunResult],
    env: &str,
    variant: &str,
    shift: &str,
    k: usize,
) -> Vec<(f64, f64)> {
    results
        .iter()
        .filter(|r| r.env == env && r.variant == variant)
        .filter_map(|r| {
            let clean = r.wm.as_ref()?.get(k)?.moving_mse;
            let (_, m) = r.wm_shifts.iter().find(|(s, _)| s == shift)?;
            let shifted = m.get(k)?.moving_mse;
            (clean > 0.0 && clean.is_finite() && shifted.is_finite()).then_some((clean, shifted))
        })
        .collect()
}

pub(super) fn wm_shift_rows(
    plan: &Plan,
    results: &[RunResult],
    boot: Bootstrap,
) -> Result<Vec<WmShiftRow>> {
    let Some(o) = &plan.offline else {
        return Ok(Vec::new());
    };
    let ratios = |p: &[(f64, f64)]| -> Vec<f64> { p.iter().map(|(c, s)| s / c).collect() };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let mut rows = Vec::new();
    for env in &plan.envs {
        for (shift, _) in o.shifted_heldouts_of(env) {
            for k in super::WM_HORIZONS {
                let base = plan
                    .baseline
                    .as_deref()
                    .map(|b| ratios(&wm_pairs(results, env, b, &shift, k)))
                    .filter(|r| !r.is_empty());
                for v in &plan.variants {
                    let p = wm_pairs(results, env, &v.name, &shift, k);
                    if p.is_empty() {
                        continue;
                    }
                    let r = ratios(&p);
                    let vs_baseline = match &base {
                        Some(b) if plan.baseline.as_deref() != Some(v.name.as_str()) => {
                            Some(boot.ratio(
                                &Scores::new(vec![r.clone()])?,
                                &Scores::new(vec![b.clone()])?,
                            )?)
                        }
                        _ => None,
                    };
                    rows.push(WmShiftRow {
                        env: env.clone(),
                        shift: shift.clone(),
                        variant: v.name.clone(),
                        horizon: k,
                        runs: p.len(),
                        clean_mse: mean(&p.iter().map(|x| x.0).collect::<Vec<_>>()),
                        shifted_mse: mean(&p.iter().map(|x| x.1).collect::<Vec<_>>()),
                        ratio: boot.intervals(&Scores::new(vec![r])?, &[Aggregate::Mean])?[0],
                        vs_baseline,
                    });
                }
            }
        }
    }
    Ok(rows)
}

/// The world-model table under shifts in `report.md`.
pub(super) fn wm_markdown(rows: &[WmShiftRow]) -> String {
    let mut s = String::from(
        "\n## World model under visual shifts\n\nMoving-pixel MSE k steps into open-loop \
         imagination on the held-out trajectories recorded clean and under each shift (the same \
         actions and states, other pixels; each set's own GMM mask), averaged over runs; \
         shifted ÷ clean per run, then the mean over runs with its 95 % interval; and that \
         growth for the variant over the baseline's (below 1: the variant's error grows less).\n\n\
         | environment | shift | variant | k | runs | clean MSE | shifted MSE | shifted ÷ clean | vs baseline |\n\
         |---|---|---|---:|---:|---:|---:|---|---|\n",
    );
    for r in rows {
        s += &format!(
            "| {} | {} | {} | {} | {} | {:.4} | {:.4} | {} | {} |\n",
            r.env,
            r.shift,
            r.variant,
            r.horizon,
            r.runs,
            r.clean_mse,
            r.shifted_mse,
            ci(&r.ratio),
            r.vs_baseline.as_ref().map_or("–".into(), ci)
        );
    }
    s
}
