//! The speed work must not change what an update computes: the current code must reproduce,
//! up to float rounding, what the code before it computed on the same seed (fixtures written at
//! commit 44b8d5b by `examples/update_fixture.rs`; see that file for how).

use std::path::Path;

#[path = "reference/update.rs"]
mod update;

/// Every number of `want`, walked with its path, against the same path in `got`.
fn compare(want: &serde_json::Value, got: &serde_json::Value, path: &str, bad: &mut Vec<String>) {
    match want {
        serde_json::Value::Object(m) => {
            for (k, v) in m {
                // The fixtures predate the terms' names: the paper's subscripts o, m, r, c.
                let name = match k.as_str() {
                    "o" => "video",
                    "m" => "motion",
                    "r" => "reward",
                    "c" => "cont",
                    other => other,
                };
                compare(v, &got[name], &format!("{path}.{name}"), bad);
            }
        }
        serde_json::Value::Number(n) => {
            let (w, g) = (n.as_f64().unwrap_or(f64::NAN), got.as_f64());
            match g {
                // Float rounding differs between formulations (and CPUs): 1e-3 relative.
                Some(g) if (w - g).abs() <= 1e-3 * w.abs() + 1e-6 => {}
                _ => bad.push(format!("{path}: reference {w}, now {got}")),
            }
        }
        _ => {}
    }
}

fn check(preset: &str) {
    let file = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(format!("update_reference_{preset}.json"));
    let text = std::fs::read_to_string(&file).expect("fixture");
    let want: serde_json::Value = serde_json::from_str(&text).expect("fixture JSON");
    let got = update::compute(preset.parse().expect("preset"));
    let mut bad = Vec::new();
    compare(&want, &got, "", &mut bad);
    assert!(
        bad.is_empty(),
        "{} values differ:\n{}",
        bad.len(),
        bad.join("\n")
    );
}

#[test]
fn tiny_update_computes_what_it_computed_before_the_speed_work() {
    check("tiny");
}

#[test]
fn small_update_computes_what_it_computed_before_the_speed_work() {
    check("small");
}
