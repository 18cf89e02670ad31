//! The report as markdown tables (`report.md`) and as CSV (one row per environment and variant).

use std::path::Path;

use anyhow::{Context, Result};
use mawm_core::stats::Interval;

use super::Report;

pub(super) fn ci(i: &Interval) -> String {
    format!("{:.2} [{:.2}, {:.2}]", i.point, i.lo, i.hi)
}

/// The report as markdown tables.
pub fn markdown(r: &Report) -> String {
    let mut s = format!(
        "# Study `{}`\n\nFinal evaluation return per run; point estimate [95 % CI] from a \
         stratified bootstrap over seeds ({} replicates).\n\n",
        r.study, r.bootstrap.reps
    );
    // P(improvement) over the baseline as a column of both tables: the chance that a run of
    // the variant scores higher than a run of the baseline (0.5 = no difference).
    let p_col = r
        .baseline()
        .map(|b| format!(" P(> {b}) |"))
        .unwrap_or_default();
    let p_sep = if p_col.is_empty() { "" } else { "---|" };
    let p_of = |env: &str, variant: &str| -> String {
        match (r.baseline(), r.improvement_of(env, variant)) {
            (None, _) => String::new(),
            (Some(_), Some(p)) => format!(" {} |", ci(p)),
            (Some(b), None) if b == variant => " (baseline) |".into(),
            (Some(_), None) => " – |".into(),
        }
    };
    if r.envs.is_empty() {
        s += "No final evaluation returns (an offline study whose runs play no evaluation environment).\n";
    } else {
        s += &format!("| environment | variant | seeds | mean | median | IQM | optimality gap (normalised) |{p_col}\n");
        s += &format!("|---|---|---:|---|---|---|---|{p_sep}\n");
        for e in &r.envs {
            s += &format!(
                "| {} | {} | {} | {} | {} | {} | {} |{}\n",
                e.env,
                e.variant,
                e.seeds,
                ci(&e.mean),
                ci(&e.median),
                ci(&e.iqm),
                e.optimality_gap.as_ref().map_or("–".into(), ci),
                p_of(&e.env, &e.variant)
            );
        }
    }
    if !r.overall.is_empty() {
        s += "\nAll environments, normalised scores (mean, median of task means; IQM and gap over all runs):\n\n";
        s += &format!("| variant | environments | mean | median | IQM | optimality gap |{p_col}\n|---|---:|---|---|---|---|{p_sep}\n");
        for o in &r.overall {
            s += &format!(
                "| {} | {} | {} | {} | {} | {} |{}\n",
                o.variant,
                o.envs,
                ci(&o.mean),
                ci(&o.median),
                ci(&o.iqm),
                ci(&o.optimality_gap),
                p_of("all", &o.variant)
            );
        }
    }
    if let Some(b) = r.baseline() {
        s += &format!(
            "\nP(> {b}): the probability that a run of the variant scores higher than a run of \
             `{b}` on the same environment (ties count half; 0.5 = no difference); over all \
             environments, the per-environment comparisons pooled.\n"
        );
    }
    if !r.world_model.is_empty() {
        s += &wm_table(r);
    }
    if !r.shifts.is_empty() {
        s += &super::shifts::markdown(&r.shifts);
    }
    if !r.world_model_shifts.is_empty() {
        s += &super::shifts::wm_markdown(&r.world_model_shifts);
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

/// The world models' moving-pixel error on the held-out episodes, variant ÷ baseline.
fn wm_table(r: &Report) -> String {
    let mut s = String::from(
        "\n## World model, open loop on held-out episodes\n\nMean squared error on moving pixels \
         (the GMM mask) of the frame imagined k steps after a context of recorded frames \
         (`mawm eval-wm`), averaged over runs; the ratio is variant ÷ baseline per environment \
         (below 1: the variant predicts moving pixels better) and, over all environments, the \
         geometric mean of those ratios, with its 95 % interval from resampling each variant's \
         runs.\n\n| environment | variant | k | runs | MSE | baseline MSE | ratio |\n|---|---|---:|---|---:|---:|---|\n",
    );
    let f = |x: Option<f64>| x.map_or("–".to_string(), |v| format!("{v:.4}"));
    for w in &r.world_model {
        s += &format!(
            "| {} | {} ÷ {} | {} | {} / {} | {} | {} | {} |\n",
            w.env,
            w.variant,
            w.baseline,
            w.horizon,
            w.seeds.0,
            w.seeds.1,
            f(w.variant_mse),
            f(w.baseline_mse),
            ci(&w.ratio)
        );
    }
    s
}

/// `dot / a / seed 0`, `dot / a / seed 1` → `dot / a (seeds 0, 1)`, in first-seen order.
pub(super) fn group_missing(missing: &[String]) -> String {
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
        "p_improvement",
        "p_improvement_lo",
        "p_improvement_hi",
    ])?;
    for e in &r.envs {
        let mut row = vec![e.env.clone(), e.variant.clone(), e.seeds.to_string()];
        for i in [
            Some(&e.mean),
            Some(&e.median),
            Some(&e.iqm),
            e.optimality_gap.as_ref(),
            r.improvement_of(&e.env, &e.variant),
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
