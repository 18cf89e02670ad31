//! Naming what went non-finite in an update, for the error that skips it.

use serde::Serialize;

use crate::error::MawmError;

/// The readable name of a report field (`terms.video` is the video loss of eq. 8, …).
fn readable(path: &str) -> String {
    let name = match path {
        "terms.video" => "video loss L_o",
        "terms.motion" => "motion loss L_m",
        "terms.reward" => "reward loss L_r",
        "terms.cont" => "continue loss L_c",
        "terms.dyn" => "dynamics loss L_dyn",
        "terms.rep" => "representation loss L_rep",
        "total" => "total world-model loss",
        _ => return path.to_string(),
    };
    format!("{name} ({path})")
}

/// Dotted paths of the fields of `report` that are not finite. serde_json writes NaN and ±∞ as
/// `null`, so they are the report's `null` leaves.
pub fn nonfinite_fields(report: &impl Serialize) -> Vec<String> {
    fn walk(v: &serde_json::Value, path: &str, out: &mut Vec<String>) {
        match v {
            serde_json::Value::Null => out.push(path.to_string()),
            serde_json::Value::Object(o) => {
                for (k, x) in o {
                    let p = if path.is_empty() {
                        k.clone()
                    } else {
                        format!("{path}.{k}")
                    };
                    walk(x, &p, out);
                }
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    if let Ok(v) = serde_json::to_value(report) {
        walk(&v, "", &mut out);
    }
    out
}

/// The error for a step that was skipped because it was not finite: names the non-finite
/// terms of `report` (and the gradient norm), and says why resuming would not help.
pub fn non_finite(what: &str, report: &impl Serialize, grad_norm: Option<f64>) -> MawmError {
    let mut bad: Vec<String> = nonfinite_fields(report)
        .iter()
        .map(|p| readable(p))
        .collect();
    if grad_norm.is_some_and(|g| !g.is_finite()) {
        bad.push("gradient norm".into());
    }
    let which = if bad.is_empty() {
        "a gradient".to_string()
    } else {
        bad.join(", ")
    };
    MawmError::NonFinite(format!(
        "{what} update not finite in: {which}; the update was not applied. Resuming from a \
         checkpoint would repeat it — lower the learning rate (optim.lr), keep gradient clipping \
         on (optim.clip) or check the environment's rewards and frames"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world_model::losses::{LossReport, Terms};

    #[test]
    fn names_exactly_the_nonfinite_terms() {
        let mut r = LossReport::<f64> {
            total: f64::NAN,
            terms: Terms::default(),
            sigma: Terms::default(),
            kl: 0.5,
            prior_entropy: 1.0,
            post_entropy: 1.0,
            amas_on: 0.0,
        };
        r.terms.reward = f64::INFINITY;
        assert_eq!(nonfinite_fields(&r), vec!["terms.reward", "total"]);
        let msg = non_finite("world-model", &r, Some(f64::NAN)).to_string();
        assert!(msg.contains("reward loss L_r (terms.reward)"), "{msg}");
        assert!(msg.contains("total world-model loss"), "{msg}");
        assert!(msg.contains("gradient norm"), "{msg}");
        r.total = 1.0;
        r.terms.reward = 0.0;
        assert!(nonfinite_fields(&r).is_empty());
        assert!(non_finite("world-model", &r, Some(1.0))
            .to_string()
            .contains("a gradient"));
    }
}
