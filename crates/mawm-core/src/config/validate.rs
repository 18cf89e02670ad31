//! Validation of every configuration key: each rule names the key it checks and says
//! what is allowed, so `--set behavior.critic.slow_fraction=2` fails at once with that key rather
//! than an update later. The world-model and schedule sections keep their own checks
//! ([`crate::world_model::WorldModelConfig::validate`], [`crate::trainer::TrainConfig::validate`]);
//! this file holds the rest and the rules they share.

use crate::behavior::BehaviorConfig;
use crate::config::Config;
use crate::error::{MawmError, Result};
use crate::nn::twohot::TwoHotConfig;
use crate::optim::OptimConfig;

fn bad(key: &str, why: impl std::fmt::Display) -> MawmError {
    MawmError::Config(format!("{key}: {why}"))
}

/// `v` must be finite and within `lo..=hi` (`open_lo`: strictly above `lo`).
pub fn range(key: &str, v: f64, lo: f64, hi: f64, open_lo: bool) -> Result<()> {
    let ok = v.is_finite() && v <= hi && if open_lo { v > lo } else { v >= lo };
    if ok {
        return Ok(());
    }
    let low = if open_lo { "(" } else { "[" };
    let high = if hi.is_finite() {
        format!("{hi}]")
    } else {
        "∞)".into()
    };
    Err(bad(key, format!("{v} is outside {low}{lo}, {high}")))
}

/// `v` must be at least `min`.
pub fn at_least(key: &str, v: i64, min: i64) -> Result<()> {
    if v < min {
        return Err(bad(key, format!("{v} is below the minimum {min}")));
    }
    Ok(())
}

/// An optimiser section: lr > 0, ε > 0, β in [0, 1), weight decay ≥ 0, clip > 0 or off.
pub fn optim(prefix: &str, o: &OptimConfig) -> Result<()> {
    let k = |f: &str| format!("{prefix}.{f}");
    range(&k("lr"), o.lr, 0.0, f64::INFINITY, true)?;
    range(&k("eps"), o.eps, 0.0, f64::INFINITY, true)?;
    range(&k("beta1"), o.beta1, 0.0, 1.0 - f64::EPSILON, false)?;
    range(&k("beta2"), o.beta2, 0.0, 1.0 - f64::EPSILON, false)?;
    range(
        &k("weight_decay"),
        o.weight_decay,
        0.0,
        f64::INFINITY,
        false,
    )?;
    if let Some(c) = o.clip {
        range(&k("clip"), c, 0.0, f64::INFINITY, true).map_err(|e| {
            bad(
                &k("clip"),
                format!("{e} (turn clipping off with clip = \"off\")"),
            )
        })?;
    }
    Ok(())
}

/// Two-hot bins: at least 2, over a finite range low < high.
pub fn two_hot(prefix: &str, t: &TwoHotConfig) -> Result<()> {
    at_least(&format!("{prefix}.bins"), t.bins, 2)?;
    range(
        &format!("{prefix}.low"),
        t.low,
        f64::NEG_INFINITY,
        f64::INFINITY,
        false,
    )?;
    range(
        &format!("{prefix}.high"),
        t.high,
        t.low,
        f64::INFINITY,
        true,
    )
    .map_err(|_| {
        bad(
            &format!("{prefix}.high"),
            format!("{} must be finite and above low ({})", t.high, t.low),
        )
    })
}

fn behavior(b: &BehaviorConfig) -> Result<()> {
    let a = &b.actor;
    at_least("behavior.actor.units", a.units, 1)?;
    at_least("behavior.actor.layers", a.layers, 1)?;
    range(
        "behavior.actor.unimix",
        a.unimix,
        0.0,
        1.0 - f64::EPSILON,
        false,
    )?;
    range(
        "behavior.actor.min_std",
        a.min_std,
        0.0,
        f64::INFINITY,
        true,
    )?;
    range(
        "behavior.actor.max_std",
        a.max_std,
        a.min_std,
        f64::INFINITY,
        false,
    )
    .map_err(|_| {
        bad(
            "behavior.actor.max_std",
            format!("{} must be ≥ min_std ({})", a.max_std, a.min_std),
        )
    })?;
    range(
        "behavior.actor.out_scale",
        a.out_scale,
        0.0,
        f64::INFINITY,
        false,
    )?;
    let c = &b.critic;
    at_least("behavior.critic.units", c.units, 1)?;
    at_least("behavior.critic.layers", c.layers, 1)?;
    range(
        "behavior.critic.slow_fraction",
        c.slow_fraction,
        0.0,
        1.0,
        true,
    )?;
    range(
        "behavior.critic.slow_reg",
        c.slow_reg,
        0.0,
        f64::INFINITY,
        false,
    )?;
    at_least("behavior.horizon", b.horizon, 2)?;
    range("behavior.gamma", b.gamma, 0.0, 1.0, false)?;
    range("behavior.lambda", b.lambda, 0.0, 1.0, false)?;
    range("behavior.entropy", b.entropy, 0.0, f64::INFINITY, false)?;
    let n = &b.return_norm;
    range("behavior.return_norm.low", n.low, 0.0, 1.0, false)?;
    range("behavior.return_norm.high", n.high, n.low, 1.0, true).map_err(|_| {
        bad(
            "behavior.return_norm.high",
            format!("{} must be in (low = {}, 1]", n.high, n.low),
        )
    })?;
    range("behavior.return_norm.rate", n.rate, 0.0, 1.0, true)?;
    range(
        "behavior.return_norm.limit",
        n.limit,
        0.0,
        f64::INFINITY,
        true,
    )?;
    optim("behavior.actor_optim", &b.actor_optim)?;
    optim("behavior.critic_optim", &b.critic_optim)
}

/// Every key of `c`.
impl Config {
    /// Checks every key; the error names the first bad one.
    pub fn validate(&self) -> Result<()> {
        config(self)
    }
}

fn config(c: &Config) -> Result<()> {
    c.wm.validate()?;
    optim("wm.optim", &c.wm.optim)?;
    two_hot("wm.heads.two_hot", &c.wm.heads.two_hot)?;
    let s = &c.wm.loss.scales;
    for (k, v) in [
        ("video", s.video),
        ("motion", s.motion),
        ("reward", s.reward),
        ("cont", s.cont),
        ("dyn", s.dyn_),
        ("rep", s.rep),
    ] {
        range(&format!("wm.loss.scales.{k}"), v, 0.0, f64::INFINITY, false)?;
    }
    range(
        "wm.loss.focal_gamma",
        c.wm.loss.focal_gamma,
        0.0,
        f64::INFINITY,
        false,
    )?;
    range(
        "wm.loss.free_bits",
        c.wm.loss.free_bits,
        0.0,
        f64::INFINITY,
        false,
    )?;
    c.train.validate()?;
    behavior(&c.behavior)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Preset;

    /// Every numeric key of the configuration, set to NaN, to ∞ and to −1, is either refused
    /// with a message naming it or is one where that value means something (listed).
    #[test]
    fn every_numeric_key_is_checked_and_named() {
        // Where −1 is fine (a lower bound that may be negative).
        let negative_ok = ["wm.heads.two_hot.low", "wm.heads.two_hot.high"];
        let base = Config::preset(Preset::Tiny);
        let mut flat = Vec::new();
        fn walk(v: &serde_json::Value, p: &str, out: &mut Vec<(String, serde_json::Value)>) {
            match v {
                serde_json::Value::Object(o) => {
                    for (k, x) in o {
                        walk(
                            x,
                            &if p.is_empty() {
                                k.clone()
                            } else {
                                format!("{p}.{k}")
                            },
                            out,
                        )
                    }
                }
                v => out.push((p.to_string(), v.clone())),
            }
        }
        walk(&serde_json::to_value(&base).unwrap(), "", &mut flat);
        let mut checked = 0;
        for (key, v) in flat.iter().filter(|(_, v)| v.is_number()) {
            let float = v.is_f64();
            let tries: Vec<&str> = if float {
                vec!["nan", "inf", "-1.0"]
            } else {
                vec!["-1"]
            };
            for t in tries {
                match base.set(&format!("{key}={t}")) {
                    Err(e) => {
                        let msg = e.to_string();
                        assert!(
                            msg.contains(key.as_str()),
                            "{key}={t}: the message does not name the key: {msg}"
                        );
                    }
                    Ok(_) => {
                        assert!(
                            negative_ok.contains(&key.as_str()) && t == "-1.0",
                            "{key}={t} was accepted"
                        );
                    }
                }
            }
            checked += 1;
        }
        assert!(checked > 60, "only {checked} numeric keys");
    }

    #[test]
    fn clipping_can_be_switched_off_and_bad_types_name_the_key() {
        let c = Config::preset(Preset::Tiny);
        assert_eq!(c.set("wm.optim.clip=\"off\"").unwrap().wm.optim.clip, None);
        assert_eq!(
            c.set("behavior.actor_optim.clip=off")
                .unwrap()
                .behavior
                .actor_optim
                .clip,
            None
        );
        assert_eq!(c.set("wm.optim.clip=false").unwrap().wm.optim.clip, None);
        assert_eq!(c.set("wm.optim.clip=50").unwrap().wm.optim.clip, Some(50.0));
        let off = c.merge_toml("[wm.optim]\nclip = \"off\"\n").unwrap();
        assert_eq!(off.wm.optim.clip, None);
        // Switched off, it round-trips through the resolved config.json.
        let back: Config = serde_json::from_value(serde_json::to_value(&off).unwrap()).unwrap();
        assert_eq!(back.wm.optim.clip, None);
        let e = c.set("wm.optim.clip=true").unwrap_err().to_string();
        assert!(e.contains("wm.optim.clip"), "{e}");
        let e = c.set("wm.loss.amas=3").unwrap_err().to_string();
        assert!(e.contains("wm.loss.amas"), "{e}");
    }
}
