//! `mawm_core::stats` against rliable (Agarwal et al., 2021), the independent implementation: the
//! fixture holds rliable 1.2.0's point estimates and 95 % stratified-bootstrap intervals
//! (50,000 replicates) for three score sets, written by `scripts/rliable_fixture.py`.
//!
//! Point estimates must agree to rounding. The intervals come from different random
//! resamples, so they agree up to Monte Carlo error: with 50,000 replicates an interval end
//! moves by well under 1 % of the scores' range between seeds (this test also checks that on
//! our side), and the tolerance is 1.5 % of the range.

use mawm_core::stats::Aggregate;
use mawm_core::stats::Bootstrap;
use mawm_core::stats::Interval;
use mawm_core::stats::Scores;
use serde_json::Value;

fn fixture() -> Value {
    let text = include_str!("fixtures/rliable_reference.json");
    serde_json::from_str(text).expect("fixture is JSON")
}

fn scores(v: &Value) -> Scores {
    let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone()).expect("rows of numbers");
    Scores::from_runs(&rows).expect("valid scores")
}

fn pair(v: &Value) -> (f64, f64) {
    (v[0].as_f64().unwrap(), v[1].as_f64().unwrap())
}

#[test]
fn matches_rliable_point_estimates_and_intervals() {
    let f = fixture();
    let reps = f["reps"].as_u64().unwrap() as usize;
    let cases = f["cases"].as_object().unwrap();
    assert_eq!(cases.len(), 3);
    let mut checked = 0;
    let mut worst: f64 = 0.0; // largest interval-end difference, as a fraction of the range
    for (name, case) in cases {
        let (a, b) = (scores(&case["scores"]["a"]), scores(&case["scores"]["b"]));
        let all: Vec<f64> = a
            .tasks()
            .iter()
            .chain(b.tasks())
            .flatten()
            .copied()
            .collect();
        let range = all.iter().cloned().fold(f64::MIN, f64::max)
            - all.iter().cloned().fold(f64::MAX, f64::min);
        let tol = 0.015 * range;
        let boot = |seed| Bootstrap {
            reps,
            confidence: 0.95,
            seed,
        };
        for (key, s) in [("a", &a), ("b", &b)] {
            let aggs = Aggregate::all(1.0);
            let ours = boot(0).intervals(s, &aggs).unwrap();
            let again = boot(7).intervals(s, &aggs).unwrap();
            for ((agg, i), j) in aggs.iter().zip(&ours).zip(&again) {
                let r = &case["aggregates"][key][agg.name()];
                let point = r["point"].as_f64().unwrap();
                let (lo, hi) = pair(&r["ci"]);
                let what = format!(
                    "{name}/{key}/{}: ours {i:?}, rliable {point} [{lo}, {hi}]",
                    agg.name()
                );
                assert!((i.point - point).abs() < 1e-9, "{what}");
                assert!(
                    (i.lo - lo).abs() <= tol && (i.hi - hi).abs() <= tol,
                    "{what}"
                );
                worst = worst.max((i.lo - lo).abs().max((i.hi - hi).abs()) / range);
                // Our own Monte Carlo error, seed to seed, is well inside the tolerance.
                assert!(
                    (i.lo - j.lo).abs() <= tol / 2.0 && (i.hi - j.hi).abs() <= tol / 2.0,
                    "{what}; seed 7: {j:?}"
                );
                checked += 1;
            }
        }
        let r = &case["probability_of_improvement"];
        let Interval { point, lo, hi } = boot(0).improvement(&a, &b).unwrap();
        let (rlo, rhi) = pair(&r["ci"]);
        let what = format!("{name}: P(a > b) ours {point} [{lo}, {hi}], rliable {r}");
        assert!(
            (point - r["point"].as_f64().unwrap()).abs() < 1e-9,
            "{what}"
        );
        // A probability: the tolerance is 1.5 percentage points.
        assert!(
            (lo - rlo).abs() <= 0.015 && (hi - rhi).abs() <= 0.015,
            "{what}"
        );
        checked += 1;
    }
    assert_eq!(checked, 3 * (2 * 4 + 1));
    eprintln!(
        "largest interval-end difference from rliable: {:.3} % of the range",
        100.0 * worst
    );
}
