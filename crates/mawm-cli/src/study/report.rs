//! `mawm study report`: a study's final evaluations per environment and variant — mean, median,
//! IQM and optimality gap with 95 % stratified-bootstrap intervals over seeds — the same over
//! all environments on normalised scores, the probability of improvement of every variant over
//! the baseline, and learning curves (mean evaluation return with its interval per step).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use mawm_core::stats::{Aggregate, Bootstrap, Interval, Scores};
use mawm_core::synthetic::DotKind;
use serde::Serialize;

use super::plan::{Plan, RunSpec};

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
            let (_, low, high) = mawm_core::scores::atari_game(g)?;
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
    /// Runs without a final evaluation (unfinished or failed): left out of every statistic.
    pub missing: Vec<String>,
}

/// Reads what every run of `plan` left: `summary.json` and the evaluations in `log.mcap`.
pub fn collect(plan: &Plan) -> Result<Vec<RunResult>> {
    plan.runs
        .iter()
        .map(|r| read_run(&plan.dir_of(r), r))
        .collect()
}

fn read_run(dir: &Path, r: &RunSpec) -> Result<RunResult> {
    let summary = dir.join("summary.json");
    let score = if summary.exists() {
        let v: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(&summary)
                .with_context(|| format!("reading {}", summary.display()))?,
        )
        .with_context(|| format!("parsing {}", summary.display()))?;
        v["summary"]["final_eval"]["mean"]
            .as_f64()
            .filter(|x| x.is_finite())
    } else {
        None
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
        if let Ok(l) = crate::mcap_log::read_log(log, true) {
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
    })
}

/// Every statistic of the report. `results` in plan order (from [`collect`]).
pub fn build(plan: &Plan, results: &[RunResult], boot: Bootstrap) -> Result<Report> {
    let missing = results
        .iter()
        .filter(|r| r.score.is_none())
        .map(|r| format!("{} / {} / seed {}", r.env, r.variant, r.seed))
        .collect();
    Ok(Report {
        study: plan.name.clone(),
        bootstrap: boot,
        envs: env_rows(plan, results, boot)?,
        overall: overall_rows(plan, results, boot)?,
        improvement: improvement_rows(plan, results, boot)?,
        curves: curve_points(plan, results, boot)?,
        missing,
    })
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
/// its interval (fewer bootstrap replicates per point, as there are many points).
fn curve_points(plan: &Plan, results: &[RunResult], boot: Bootstrap) -> Result<Vec<CurvePoint>> {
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
                for &(s, m) in &r.curve {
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

fn ci(i: &Interval) -> String {
    format!("{:.2} [{:.2}, {:.2}]", i.point, i.lo, i.hi)
}

/// The report as markdown tables.
pub fn markdown(r: &Report) -> String {
    let mut s = format!(
        "# Study `{}`\n\nFinal evaluation return per run; point estimate [95 % CI] from a \
         stratified bootstrap over seeds ({} replicates).\n\n",
        r.study, r.bootstrap.reps
    );
    s += "| environment | variant | seeds | mean | median | IQM | optimality gap (normalised) |\n";
    s += "|---|---|---:|---|---|---|---|\n";
    for e in &r.envs {
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            e.env,
            e.variant,
            e.seeds,
            ci(&e.mean),
            ci(&e.median),
            ci(&e.iqm),
            e.optimality_gap.as_ref().map_or("–".into(), ci)
        );
    }
    if !r.overall.is_empty() {
        s += "\nAll environments, normalised scores (mean, median of task means; IQM and gap over all runs):\n\n";
        s += "| variant | environments | mean | median | IQM | optimality gap |\n|---|---:|---|---|---|---|\n";
        for o in &r.overall {
            s += &format!(
                "| {} | {} | {} | {} | {} | {} |\n",
                o.variant,
                o.envs,
                ci(&o.mean),
                ci(&o.median),
                ci(&o.iqm),
                ci(&o.optimality_gap)
            );
        }
    }
    if !r.improvement.is_empty() {
        s += "\nProbability of improvement over the baseline (a run of the variant scores higher \
              than a run of the baseline; 0.5 = no difference):\n\n";
        s += "| environment | variant | baseline | P(improvement) |\n|---|---|---|---|\n";
        for p in &r.improvement {
            s += &format!(
                "| {} | {} | {} | {} |\n",
                p.env,
                p.variant,
                p.baseline,
                ci(&p.probability)
            );
        }
    }
    if !r.missing.is_empty() {
        s += &format!(
            "\nLeft out (runs without a final evaluation yet: {}): {}.\n",
            r.missing.len(),
            group_missing(&r.missing)
        );
    }
    s
}

/// `dot / a / seed 0`, `dot / a / seed 1` → `dot / a (seeds 0, 1)`, in first-seen order.
fn group_missing(missing: &[String]) -> String {
    let mut groups: Vec<(&str, Vec<&str>)> = Vec::new();
    for m in missing {
        let (key, seed) = m.rsplit_once(" / seed ").unwrap_or((m.as_str(), ""));
        match groups.iter_mut().find(|(k, _)| *k == key) {
            Some((_, seeds)) => seeds.push(seed),
            None => groups.push((key, vec![seed])),
        }
    }
    groups
        .iter()
        .map(|(k, seeds)| {
            let label = if seeds.len() == 1 { "seed" } else { "seeds" };
            format!("{k} ({label} {})", seeds.join(", "))
        })
        .collect::<Vec<_>>()
        .join("; ")
}

/// One row per environment × variant, one column per statistic and bound.
pub fn write_csv(r: &Report, path: &Path) -> Result<()> {
    let mut w =
        csv::Writer::from_path(path).with_context(|| format!("creating {}", path.display()))?;
    w.write_record([
        "environment",
        "variant",
        "seeds",
        "mean",
        "mean_lo",
        "mean_hi",
        "median",
        "median_lo",
        "median_hi",
        "iqm",
        "iqm_lo",
        "iqm_hi",
        "optimality_gap",
        "optimality_gap_lo",
        "optimality_gap_hi",
    ])?;
    for e in &r.envs {
        let mut row = vec![e.env.clone(), e.variant.clone(), e.seeds.to_string()];
        for i in [
            Some(&e.mean),
            Some(&e.median),
            Some(&e.iqm),
            e.optimality_gap.as_ref(),
        ] {
            match i {
                Some(i) => row.extend([i.point, i.lo, i.hi].map(|x| x.to_string())),
                None => row.extend(["".to_string(), "".to_string(), "".to_string()]),
            }
        }
        w.write_record(&row)?;
    }
    w.flush()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study::plan::{Plan, StudyFile};

    fn plan() -> Plan {
        let f: StudyFile = toml::from_str(
            r#"
            name = "t"
            envs = ["dot", "dot-scroll"]
            seeds = [0, 1, 2]
            baseline = "b"
            steps = 100
            [[variants]]
            name = "a"
            [[variants]]
            name = "b"
            "#,
        )
        .unwrap();
        Plan::resolve(f, Path::new("/nowhere")).unwrap()
    }

    fn results(p: &Plan) -> Vec<RunResult> {
        p.runs
            .iter()
            .map(|r| {
                let base = if r.variant == "a" { 40.0 } else { 20.0 };
                RunResult {
                    env: r.env.clone(),
                    variant: r.variant.clone(),
                    seed: r.seed,
                    // seed 2 of b on dot-scroll never finished
                    score: (!(r.variant == "b" && r.env == "dot-scroll" && r.seed == 2))
                        .then_some(base + r.seed as f64),
                    curve: vec![(100, base / 2.0), (200, base + r.seed as f64)],
                }
            })
            .collect()
    }

    #[test]
    fn every_statistic_is_there_and_finite() {
        let p = plan();
        let boot = Bootstrap {
            reps: 500,
            ..Bootstrap::default()
        };
        let r = build(&p, &results(&p), boot).unwrap();
        assert_eq!(r.envs.len(), 4);
        assert_eq!(r.missing, ["dot-scroll / b / seed 2"]);
        let a = &r.envs[0];
        assert_eq!(
            (a.env.as_str(), a.variant.as_str(), a.seeds),
            ("dot", "a", 3)
        );
        assert!((a.mean.point - 41.0).abs() < 1e-12);
        // a beats b on every run: probability 1 per environment and overall.
        assert_eq!(r.improvement.len(), 3);
        assert!(r.improvement.iter().all(|i| i.probability.point == 1.0));
        assert_eq!(r.overall.len(), 2);
        // dot: (41 − 6.7) / (56.9 − 6.7) normalised; gap = 1 − that.
        let g = a.optimality_gap.unwrap().point;
        assert!((g - (1.0 - (41.0 - 6.7) / 50.2)).abs() < 1e-9, "{g}");
        assert_eq!(
            r.curves
                .iter()
                .filter(|c| c.env == "dot" && c.variant == "a")
                .count(),
            2
        );
        for e in &r.envs {
            for i in [e.mean, e.median, e.iqm] {
                assert!(i.lo.is_finite() && i.hi.is_finite() && i.lo <= i.point && i.point <= i.hi);
            }
        }
        let md = markdown(&r);
        assert!(md.contains("| dot | a | 3 | 41.00"), "{md}");
        assert!(md.contains("final evaluation yet: 1)"), "{md}");
        assert!(md.contains("dot-scroll / b (seed 2)"), "{md}");
        assert_eq!(
            group_missing(&[
                "e / a / seed 0".into(),
                "e / b / seed 0".into(),
                "e / a / seed 3".into()
            ]),
            "e / a (seeds 0, 3); e / b (seed 0)"
        );
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("r.csv");
        write_csv(&r, &f).unwrap();
        let mut rd = csv::Reader::from_path(&f).unwrap();
        assert_eq!(rd.records().count(), 4);
    }
}
