//! `mawm study report`: a study's final evaluations per environment and variant — mean, median,
//! IQM and optimality gap with 95 % stratified-bootstrap intervals over seeds — the same over
//! all environments on normalised scores, the probability of improvement of every variant over
//! the baseline, and learning curves (mean evaluation return with its interval per step).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use mawm_core::env::synthetic::DotKind;
use mawm_core::stats::Aggregate;
use mawm_core::stats::Bootstrap;
use mawm_core::stats::Interval;
use mawm_core::stats::Scores;
use serde::Serialize;

use mawm_core::world_model::open_loop::HorizonMetrics;

use super::plan::{Plan, RunSpec};
use crate::cmd::train::shifts::ShiftEval;

/// Scores grouped by task (environment), as [`Scores::new`] takes them.
type TaskScores = Vec<Vec<f64>>;

/// What one run left behind.
#[derive(Debug, Clone, Serialize)]
pub struct RunResult {
    pub env: String,
    pub variant: String,
    pub seed: u64,
    /// Mean return of the final evaluation (`summary.json`), if the run finished.
    pub score: Option<f64>,
    /// (agent step, mean evaluation return) from the run's log.
    pub curve: Vec<(u64, f64)>,
    /// An offline study's open-loop evaluation of the run's world model on the held-out
    /// dataset (`RUN/eval-wm/DATASET/metrics.json`), if it has one.
    pub wm: Option<Vec<HorizonMetrics>>,
    /// Its agent's evaluations clean and under the study's shifts (`summary.json`), if any.
    pub shifts: Vec<ShiftEval>,
    /// An offline study with shifts: the open-loop evaluation on each shift's held-out set.
    pub wm_shifts: Vec<(String, Vec<HorizonMetrics>)>,
}

/// The horizons the world-model table reports.
pub const WM_HORIZONS: [usize; 3] = [1, 5, 15];

/// A variant's moving-pixel error against the baseline's at one horizon, on one environment or
/// over all (`env` = "all": the geometric mean of the environments' ratios).
#[derive(Debug, Clone, Serialize)]
pub struct WmRow {
    pub env: String,
    pub variant: String,
    pub baseline: String,
    pub horizon: usize,
    /// Runs of each.
    pub seeds: (usize, usize),
    /// Mean moving-pixel MSE over the variant's and the baseline's runs (per environment).
    pub variant_mse: Option<f64>,
    pub baseline_mse: Option<f64>,
    /// variant ÷ baseline (below 1: the variant predicts moving pixels better).
    pub ratio: Interval,
}

/// How an environment's returns are put on a common scale for the gap and the all-environment
/// aggregates: (s − low) / (high − low).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Normalization {
    pub name: &'static str,
    pub low: f64,
    pub high: f64,
}

impl Normalization {
    /// Human-normalised for Atari (the paper's Table 1 references), random-to-optimal for the
    /// synthetic tasks, return ÷ 1000 for DMC; `None` for anything else.
    pub fn of(env: &str) -> Option<Self> {
        if let Some(k) = DotKind::from_id(env) {
            let (low, high) = k.reference_returns();
            return Some(Self {
                name: "random-to-optimal",
                low,
                high,
            });
        }
        if let Some(g) = crate::registry::atari_game(env) {
            let (_, low, high) = mawm_core::stats::scores::atari_game(g)?;
            return Some(Self {
                name: "human-normalised",
                low,
                high,
            });
        }
        if env.starts_with("dmc:") {
            return Some(Self {
                name: "return / 1000",
                low: 0.0,
                high: 1000.0,
            });
        }
        None
    }

    pub fn apply(&self, s: f64) -> f64 {
        (s - self.low) / (self.high - self.low)
    }
}

/// One environment × variant.
#[derive(Debug, Clone, Serialize)]
pub struct EnvRow {
    pub env: String,
    pub variant: String,
    pub seeds: usize,
    pub scores: Vec<f64>,
    /// The seed of each score, in the same order (for the per-seed strip plot).
    pub seed_ids: Vec<u64>,
    pub mean: Interval,
    pub median: Interval,
    pub iqm: Interval,
    pub normalization: Option<Normalization>,
    /// On the normalised scale (1 = the normalisation's high end).
    pub optimality_gap: Option<Interval>,
}

/// One variant over all environments, on normalised scores.
#[derive(Debug, Clone, Serialize)]
pub struct OverallRow {
    pub variant: String,
    pub envs: usize,
    pub mean: Interval,
    pub median: Interval,
    pub iqm: Interval,
    pub optimality_gap: Interval,
}

/// P(a run of `variant` beats a run of `baseline`), on one environment or all (`env` = "all").
#[derive(Debug, Clone, Serialize)]
pub struct ImprovementRow {
    pub env: String,
    pub variant: String,
    pub baseline: String,
    pub probability: Interval,
}

/// A learning curve point: the mean over the runs that evaluated at `step`.
#[derive(Debug, Clone, Serialize)]
pub struct CurvePoint {
    pub env: String,
    pub variant: String,
    pub step: u64,
    pub runs: usize,
    pub mean: Interval,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub study: String,
    pub bootstrap: Bootstrap,
    pub envs: Vec<EnvRow>,
    pub overall: Vec<OverallRow>,
    pub improvement: Vec<ImprovementRow>,
    pub curves: Vec<CurvePoint>,
    /// The world models' moving-pixel error, variant ÷ baseline (offline studies).
    pub world_model: Vec<WmRow>,
    /// Each variant's moving-pixel error at every horizon of the open-loop evaluation, the mean
    /// over its runs with an interval (offline studies; `step` is the horizon k).
    pub world_model_curves: Vec<CurvePoint>,
    /// Returns under the study's visual shifts against clean.
    pub shifts: Vec<ShiftRow>,
    /// The world models' moving-pixel error under each shift against clean (offline studies).
    pub world_model_shifts: Vec<WmShiftRow>,
    /// Runs without a final evaluation (unfinished or failed): left out of every statistic.
    pub missing: Vec<String>,
}

/// Reads what every run of `plan` left: `summary.json` and the evaluations in `log.mcap`.
pub fn collect(plan: &Plan) -> Result<Vec<RunResult>> {
    plan.runs
        .iter()
        .map(|r| {
            let held = plan.offline.as_ref().and_then(|o| o.heldout_of(&r.env));
            let mut run = read_run(&plan.dir_of(r), r, held.as_deref())?;
            if let Some(o) = &plan.offline {
                for (shift, d) in o.shifted_heldouts_of(&r.env) {
                    if let Some(m) = read_wm(&plan.dir_of(r), Some(&d))? {
                        run.wm_shifts.push((shift, m));
                    }
                }
            }
            Ok(run)
        })
        .collect()
}

fn read_run(dir: &Path, r: &RunSpec, heldout: Option<&Path>) -> Result<RunResult> {
    let summary = dir.join("summary.json");
    let (score, shifts) = if summary.exists() {
        let v: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(&summary)
                .with_context(|| format!("reading {}", summary.display()))?,
        )
        .with_context(|| format!("parsing {}", summary.display()))?;
        let shifts = match v.get("shifts") {
            Some(s) if !s.is_null() => serde_json::from_value(s.clone())
                .with_context(|| format!("the `shifts` of {}", summary.display()))?,
            _ => Vec::new(),
        };
        let score = v["summary"]["final_eval"]["mean"]
            .as_f64()
            .filter(|x| x.is_finite());
        (score, shifts)
    } else {
        (None, Vec::new())
    };
    // A run's first log, then the log of each resume (`log-resume-K.mcap`, K = 1, 2, …), so
    // that an interrupted and resumed run keeps its whole curve.
    let mut logs = vec![dir.join("log.mcap")];
    for k in 1.. {
        let p = dir.join(format!("log-resume-{k}.mcap"));
        if !p.exists() {
            break;
        }
        logs.push(p);
    }
    let mut curve: BTreeMap<u64, f64> = BTreeMap::new();
    for log in logs.iter().filter(|p| p.exists()) {
        // A killed run's log is readable up to its last complete chunk; a log that cannot be
        // read at all only loses its part of the curve.
        if let Ok(l) = crate::logs::mcap::read_log(log, true) {
            if let Some(ch) = l.channels.get("/eval") {
                for row in &ch.rows {
                    if let (Some(s), Some(m)) = (row["step"].as_u64(), row["mean"].as_f64()) {
                        curve.insert(s, m);
                    }
                }
            }
        }
    }
    Ok(RunResult {
        env: r.env.clone(),
        variant: r.variant.clone(),
        seed: r.seed,
        score,
        curve: curve.into_iter().collect(),
        wm: read_wm(dir, heldout)?,
        shifts,
        wm_shifts: Vec::new(),
    })
}

/// The run's open-loop metrics on `heldout`, if it was evaluated on it.
fn read_wm(dir: &Path, heldout: Option<&Path>) -> Result<Option<Vec<HorizonMetrics>>> {
    let Some(h) = heldout else { return Ok(None) };
    let p = crate::cmd::eval_wm::out_dir_of(dir, h).join("metrics.json");
    if !p.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    let r: crate::cmd::eval_wm::Report =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?;
    Ok(Some(r.horizons))
}

/// Moving-pixel MSE at horizon `k` of every run of `variant` on `env` that has one.
fn wm_scores(results: &[RunResult], env: &str, variant: &str, k: usize) -> Vec<f64> {
    results
        .iter()
        .filter(|r| r.env == env && r.variant == variant)
        .filter_map(|r| r.wm.as_ref()?.get(k).map(|h| h.moving_mse))
        .filter(|x| x.is_finite())
        .collect()
}

/// Each variant's moving-pixel MSE over the baseline's, per environment and over all that both
/// have, at the horizons of [`WM_HORIZONS`].
fn wm_rows(plan: &Plan, results: &[RunResult], boot: Bootstrap) -> Result<Vec<WmRow>> {
    let Some(base) = &plan.baseline else {
        return Ok(Vec::new());
    };
    let mut rows = Vec::new();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    for v in plan.variants.iter().filter(|v| &v.name != base) {
        for k in WM_HORIZONS {
            let (mut xs, mut ys) = (Vec::new(), Vec::new());
            for env in &plan.envs {
                let (x, y) = (
                    wm_scores(results, env, &v.name, k),
                    wm_scores(results, env, base, k),
                );
                if x.is_empty() || y.is_empty() {
                    continue;
                }
                let ratio = boot.ratio(
                    &Scores::new(vec![x.clone()])?,
                    &Scores::new(vec![y.clone()])?,
                )?;
                rows.push(WmRow {
                    env: env.clone(),
                    variant: v.name.clone(),
                    baseline: base.clone(),
                    horizon: k,
                    seeds: (x.len(), y.len()),
                    variant_mse: Some(mean(&x)),
                    baseline_mse: Some(mean(&y)),
                    ratio,
                });
                xs.push(x);
                ys.push(y);
            }
            if xs.len() > 1 {
                let seeds = (xs.iter().map(Vec::len).sum(), ys.iter().map(Vec::len).sum());
                rows.push(WmRow {
                    env: "all".into(),
                    variant: v.name.clone(),
                    baseline: base.clone(),
                    horizon: k,
                    seeds,
                    variant_mse: None,
                    baseline_mse: None,
                    ratio: boot.ratio(&Scores::new(xs)?, &Scores::new(ys)?)?,
                });
            }
        }
    }
    Ok(rows)
}

/// Every statistic of the report. `results` in plan order (from [`collect`]).
pub fn build(plan: &Plan, results: &[RunResult], boot: Bootstrap) -> Result<Report> {
    // An offline study's runs are finished by their world-model evaluation (a final return
    // only where they played an evaluation environment).
    let done = |r: &RunResult| match &plan.offline {
        Some(o) if o.heldout.is_some() => r.wm.is_some(),
        _ => r.score.is_some(),
    };
    let missing = results
        .iter()
        .filter(|r| !done(r))
        .map(|r| format!("{} / {} / seed {}", r.env, r.variant, r.seed))
        .collect();
    Ok(Report {
        study: plan.name.clone(),
        bootstrap: boot,
        envs: env_rows(plan, results, boot)?,
        overall: overall_rows(plan, results, boot)?,
        improvement: improvement_rows(plan, results, boot)?,
        curves: curve_points(plan, results, boot)?,
        world_model: wm_rows(plan, results, boot)?,
        world_model_curves: wm_curve_points(plan, results, boot)?,
        shifts: shifts::shift_rows(plan, results, boot)?,
        world_model_shifts: shifts::wm_shift_rows(plan, results, boot)?,
        missing,
    })
}

impl Report {
    /// P(improvement) of `variant` over the baseline on `env` (`"all"`: pooled), if reported.
    pub fn improvement_of(&self, env: &str, variant: &str) -> Option<&Interval> {
        self.improvement
            .iter()
            .find(|p| p.env == env && p.variant == variant)
            .map(|p| &p.probability)
    }

    /// The baseline's name, if the study has one and some improvement was computed.
    pub fn baseline(&self) -> Option<&str> {
        self.improvement.first().map(|p| p.baseline.as_str())
    }
}

/// The final scores of `variant` on `env`, one per run that has one.
fn scores_of(results: &[RunResult], env: &str, variant: &str) -> Vec<f64> {
    results
        .iter()
        .filter(|r| r.env == env && r.variant == variant)
        .filter_map(|r| r.score)
        .collect()
}

/// Per environment and variant: mean, median and IQM over seeds, and the optimality gap where
/// the environment has a normalised scale.
fn env_rows(plan: &Plan, results: &[RunResult], boot: Bootstrap) -> Result<Vec<EnvRow>> {
    let mut envs = Vec::new();
    for env in &plan.envs {
        let norm = Normalization::of(env);
        for v in &plan.variants {
            let raw = scores_of(results, env, &v.name);
            if raw.is_empty() {
                continue;
            }
            let seed_ids = results
                .iter()
                .filter(|r| &r.env == env && r.variant == v.name && r.score.is_some())
                .map(|r| r.seed)
                .collect();
            let s = Scores::new(vec![raw.clone()])?;
            let i = boot.intervals(&s, &[Aggregate::Mean, Aggregate::RunMedian, Aggregate::Iqm])?;
            let gap = match &norm {
                Some(n) => {
                    let ns = Scores::new(vec![raw.iter().map(|&x| n.apply(x)).collect()])?;
                    Some(boot.intervals(&ns, &[Aggregate::OptimalityGap { gamma: 1.0 }])?[0])
                }
                None => None,
            };
            envs.push(EnvRow {
                env: env.clone(),
                variant: v.name.clone(),
                seeds: raw.len(),
                scores: raw,
                seed_ids,
                mean: i[0],
                median: i[1],
                iqm: i[2],
                normalization: norm.clone(),
                optimality_gap: gap,
            });
        }
    }
    Ok(envs)
}

/// All environments together: only on a common scale, and only for variants with a score on
/// every environment.
fn overall_rows(plan: &Plan, results: &[RunResult], boot: Bootstrap) -> Result<Vec<OverallRow>> {
    let normalized = |variant: &str| -> Option<Scores> {
        let tasks: Option<Vec<Vec<f64>>> = plan
            .envs
            .iter()
            .map(|e| {
                let n = Normalization::of(e)?;
                let raw = scores_of(results, e, variant);
                (!raw.is_empty()).then(|| raw.iter().map(|&x| n.apply(x)).collect())
            })
            .collect();
        tasks.and_then(|t| Scores::new(t).ok())
    };
    let mut overall = Vec::new();
    if plan.envs.len() > 1 {
        for v in &plan.variants {
            if let Some(s) = normalized(&v.name) {
                let i = boot.intervals(&s, &Aggregate::all(1.0))?;
                overall.push(OverallRow {
                    variant: v.name.clone(),
                    envs: plan.envs.len(),
                    mean: i[0],
                    median: i[1],
                    iqm: i[2],
                    optimality_gap: i[3],
                });
            }
        }
    }
    Ok(overall)
}

/// P(variant > baseline) per environment and, with several, pooled over all of them.
fn improvement_rows(
    plan: &Plan,
    results: &[RunResult],
    boot: Bootstrap,
) -> Result<Vec<ImprovementRow>> {
    let mut improvement = Vec::new();
    let Some(base) = &plan.baseline else {
        return Ok(improvement);
    };
    for v in plan.variants.iter().filter(|v| &v.name != base) {
        for env in &plan.envs {
            let (x, y) = (
                scores_of(results, env, &v.name),
                scores_of(results, env, base),
            );
            if x.is_empty() || y.is_empty() {
                continue;
            }
            improvement.push(ImprovementRow {
                env: env.clone(),
                variant: v.name.clone(),
                baseline: base.clone(),
                probability: boot.improvement(&Scores::new(vec![x])?, &Scores::new(vec![y])?)?,
            });
        }
        // P(improvement) is scale-free per task, so all environments pool without
        // normalisation; every environment needs runs of both.
        let pooled: Option<(TaskScores, TaskScores)> = plan
            .envs
            .iter()
            .map(|e| {
                let (x, y) = (scores_of(results, e, &v.name), scores_of(results, e, base));
                (!x.is_empty() && !y.is_empty()).then_some((x, y))
            })
            .collect::<Option<Vec<_>>>()
            .map(|p| p.into_iter().unzip());
        if let (true, Some((x, y))) = (plan.envs.len() > 1, pooled) {
            improvement.push(ImprovementRow {
                env: "all".into(),
                variant: v.name.clone(),
                baseline: base.clone(),
                probability: boot.improvement(&Scores::new(x)?, &Scores::new(y)?)?,
            });
        }
    }
    Ok(improvement)
}

/// The learning curves: at each evaluated step, the mean over the runs evaluated there with
/// its interval.
fn curve_points(plan: &Plan, results: &[RunResult], boot: Bootstrap) -> Result<Vec<CurvePoint>> {
    points_of(plan, results, boot, |r| r.curve.clone())
}

/// Moving-pixel MSE against the horizon: at each k ≥ 1 the mean over the runs of each variant
/// on each environment with its interval (`step` is k).
fn wm_curve_points(plan: &Plan, results: &[RunResult], boot: Bootstrap) -> Result<Vec<CurvePoint>> {
    points_of(plan, results, boot, |r| {
        r.wm.iter()
            .flatten()
            .filter(|h| h.horizon >= 1)
            .map(|h| (h.horizon as u64, h.moving_mse))
            .collect()
    })
}

/// Each environment × variant's mean over its runs of the (x, value) pairs `of` gives each
/// run, at each x, with its interval (fewer bootstrap replicates per point, as there are many
/// points).
fn points_of(
    plan: &Plan,
    results: &[RunResult],
    boot: Bootstrap,
    of: impl Fn(&RunResult) -> Vec<(u64, f64)>,
) -> Result<Vec<CurvePoint>> {
    let curve_boot = Bootstrap {
        reps: boot.reps.min(2_000),
        ..boot
    };
    let mut curves = Vec::new();
    for env in &plan.envs {
        for v in &plan.variants {
            let mut by_step: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
            for r in results
                .iter()
                .filter(|r| &r.env == env && r.variant == v.name)
            {
                for (s, m) in of(r) {
                    if m.is_finite() {
                        by_step.entry(s).or_default().push(m);
                    }
                }
            }
            for (step, vals) in by_step {
                let n = vals.len();
                let s = Scores::new(vec![vals])?;
                curves.push(CurvePoint {
                    env: env.clone(),
                    variant: v.name.clone(),
                    step,
                    runs: n,
                    mean: curve_boot.intervals(&s, &[Aggregate::Mean])?[0],
                });
            }
        }
    }
    Ok(curves)
}

mod render;
mod shifts;
use render::ci;
#[cfg(test)]
use render::group_missing;
pub use render::{markdown, write_csv};
pub use shifts::{ShiftRow, WmShiftRow};

#[cfg(test)]
mod tests;
