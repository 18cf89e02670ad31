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
