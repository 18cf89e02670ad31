use super::*;
use crate::cmd::study::plan::{Plan, StudyFile};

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
                wm: None,
                shifts: Vec::new(),
                wm_shifts: Vec::new(),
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
    assert_eq!(a.seed_ids, [0, 1, 2]);
    let scroll_b = r
        .envs
        .iter()
        .find(|e| e.env == "dot-scroll" && e.variant == "b")
        .unwrap();
    assert_eq!(
        (scroll_b.seed_ids.as_slice(), scroll_b.scores.as_slice()),
        ([0, 1].as_slice(), [20.0, 21.0].as_slice())
    );
    let md = markdown(&r);
    assert!(md.contains("| dot | a | 3 | 41.00"), "{md}");
    // P(improvement) is a column of both tables, the baseline's own rows say so.
    assert!(md.contains("| P(> b) |"), "{md}");
    assert!(
        md.lines()
            .any(|l| l.starts_with("| dot | a |") && l.ends_with(" 1.00 [1.00, 1.00] |")),
        "{md}"
    );
    assert!(
        md.lines()
            .any(|l| l.starts_with("| dot | b |") && l.ends_with(" (baseline) |")),
        "{md}"
    );
    assert!(
        md.lines()
            .any(|l| l.starts_with("| a | 2 |") && l.ends_with(" 1.00 [1.00, 1.00] |")),
        "{md}"
    );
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

#[test]
fn a_study_with_shifts_reports_the_change_per_shift_paired_by_run() {
    let f: StudyFile = toml::from_str(
        r#"
        name = "t"
        envs = ["dot"]
        seeds = [0, 1, 2]
        steps = 100
        shifts = ["palette", "moving_bg"]
        [[variants]]
        name = "a"
        "#,
    )
    .unwrap();
    let p = Plan::resolve(f, Path::new("/nowhere")).unwrap();
    assert!(p.variants[0]
        .set
        .contains(&r#"eval.shifts=["palette", "moving_bg"]"#.to_string()));
    assert_eq!(
        p.variants[0].config("dot").unwrap().eval.shifts,
        ["palette", "moving_bg"]
    );
    let eval = |shift: Option<&str>, mean: f64| ShiftEval {
        env: shift.map_or("dot".into(), |s| format!("dot@{s}")),
        shift: shift.map(String::from),
        mean,
        returns: vec![mean],
    };
    let results: Vec<RunResult> = p
        .runs
        .iter()
        .map(|r| {
            let clean = 30.0 + r.seed as f64;
            RunResult {
                env: r.env.clone(),
                variant: r.variant.clone(),
                seed: r.seed,
                score: Some(clean),
                curve: Vec::new(),
                wm: None,
                // Seed 2 has no moving_bg evaluation: it drops out of that row only.
                shifts: [
                    Some(eval(None, clean)),
                    Some(eval(Some("palette"), clean - 10.0)),
                    (r.seed != 2).then(|| eval(Some("moving_bg"), clean - 2.0 * r.seed as f64)),
                ]
                .into_iter()
                .flatten()
                .collect(),
                wm_shifts: Vec::new(),
            }
        })
        .collect();
    let boot = Bootstrap {
        reps: 500,
        ..Bootstrap::default()
    };
    let r = build(&p, &results, boot).unwrap();
    assert_eq!(r.shifts.len(), 2);
    let palette = &r.shifts[0];
    assert_eq!((palette.shift.as_str(), palette.seeds), ("palette", 3));
    assert!((palette.clean.point - 31.0).abs() < 1e-12);
    assert!((palette.shifted.point - 21.0).abs() < 1e-12);
    // Every run lost exactly 10: the interval is a point.
    assert_eq!(
        (palette.change.lo, palette.change.point, palette.change.hi),
        (-10.0, -10.0, -10.0)
    );
    let moving = &r.shifts[1];
    assert_eq!((moving.shift.as_str(), moving.seeds), ("moving_bg", 2));
    assert!((moving.change.point - -1.0).abs() < 1e-12);
    let md = markdown(&r);
    assert!(md.contains("## Under visual shifts"), "{md}");
    assert!(md.contains("| dot | palette | a | 3 |"), "{md}");
    // A shift that an environment cannot take is refused when the plan is resolved.
    let bad: StudyFile = toml::from_str(
        r#"
        name = "t"
        envs = ["dot"]
        seeds = [0]
        shifts = ["color_hard"]
        [[variants]]
        name = "a"
        "#,
    )
    .unwrap();
    let e = format!(
        "{:#}",
        Plan::resolve(bad, Path::new("/nowhere")).unwrap_err()
    );
    assert!(
        e.contains("color_hard") && e.contains("does not apply"),
        "{e}"
    );
}

#[test]
fn an_offline_study_with_shifts_compares_each_world_models_error_growth() {
    let f: StudyFile = toml::from_str(
        r#"
        name = "t"
        envs = ["dot", "atari:pong"]
        seeds = [0, 1]
        baseline = "b"
        [offline]
        data = "data/{env}"
        heldout = "data/{env}-heldout"
        updates = 10
        shifts = ["palette", "moving_bg"]
        [[variants]]
        name = "a"
        [[variants]]
        name = "b"
        "#,
    )
    .unwrap();
    let p = Plan::resolve(f, Path::new("/nowhere")).unwrap();
    let o = p.offline.as_ref().unwrap();
    // Pong takes the palette only; its shifted set is at the held-out path of `atari:pong@palette`.
    assert_eq!(
        o.shifted_heldouts_of("atari:pong"),
        [(
            "palette".to_string(),
            "data/atari-pong-palette-heldout".into()
        )]
    );
    assert_eq!(o.shifted_heldouts_of("dot").len(), 2);
    let at = |mse: f64| {
        (0..=15)
            .map(|k| HorizonMetrics {
                horizon: k,
                rows: 1,
                moving_mse: mse * (1.0 + k as f64),
                moving_psnr: 0.0,
                static_mse: 0.0,
                static_psnr: 0.0,
                moving_share: 0.1,
                mask_precision: None,
                mask_recall: None,
                mask_f1: None,
                reward_mae: 0.0,
                cont_accuracy: 1.0,
            })
            .collect::<Vec<_>>()
    };
    let results: Vec<RunResult> = p
        .runs
        .iter()
        .map(|r| {
            // a's error doubles under a shift, b's triples.
            let grow = if r.variant == "a" { 2.0 } else { 3.0 };
            RunResult {
                env: r.env.clone(),
                variant: r.variant.clone(),
                seed: r.seed,
                score: None,
                curve: Vec::new(),
                wm: Some(at(0.01)),
                shifts: Vec::new(),
                wm_shifts: o
                    .shifted_heldouts_of(&r.env)
                    .into_iter()
                    .map(|(s, _)| (s, at(0.01 * grow)))
                    .collect(),
            }
        })
        .collect();
    let boot = Bootstrap {
        reps: 200,
        ..Bootstrap::default()
    };
    let r = build(&p, &results, boot).unwrap();
    // dot: 2 shifts, pong: 1; 3 horizons; 2 variants.
    assert_eq!(r.world_model_shifts.len(), 3 * 3 * 2);
    for w in &r.world_model_shifts {
        let grow = if w.variant == "a" { 2.0 } else { 3.0 };
        assert!((w.ratio.point - grow).abs() < 1e-9, "{w:?}");
        match w.variant.as_str() {
            "a" => assert!((w.vs_baseline.unwrap().point - 2.0 / 3.0).abs() < 1e-9),
            _ => assert!(w.vs_baseline.is_none()),
        }
    }
    let md = markdown(&r);
    assert!(md.contains("## World model under visual shifts"), "{md}");
    assert!(md.contains("| atari:pong | palette | a | 5 | 2 |"), "{md}");
}
