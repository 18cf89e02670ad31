//! The critic v(s) (spec §5.6): a two-hot MLP like the reward head, plus a slow copy updated by
//! an EMA that regularises it.

use serde::{Deserialize, Serialize};
use tch::{nn, Tensor};

use crate::world_model::heads::HeadConfig;
use crate::world_model::heads::RewardHead;

/// Critic settings (\[T\] `configs.yaml: critic`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CriticConfig {
    /// MLP units per hidden layer.
    pub units: i64,
    /// Hidden layers.
    pub layers: i64,
    /// Slow critic ψ_slow ← f·ψ + (1 − f)·ψ_slow before every update (0.02).
    pub slow_fraction: f64,
    /// Weight of the slow-critic regulariser (1.0).
    pub slow_reg: f64,
}

impl Default for CriticConfig {
    fn default() -> Self {
        Self {
            units: 512,
            layers: 2,
            slow_fraction: 0.02,
            slow_reg: 1.0,
        }
    }
}

/// The value network: same architecture as the reward head (zero-initialised output).
pub type ValueNet = RewardHead;

/// Builds a value network under `p` (`p/layer{i}/…`, `p/out/…`).
pub fn value_net(
    p: &nn::Path,
    feat_dim: i64,
    cfg: &CriticConfig,
    two_hot: crate::nn::twohot::TwoHotConfig,
) -> ValueNet {
    RewardHead::new(
        p,
        feat_dim,
        &HeadConfig {
            units: cfg.units,
            layers: cfg.layers,
            two_hot,
        },
    )
}

/// ψ_slow ← f·ψ + (1 − f)·ψ_slow over matching (name-sorted) variable lists.
#[cfg(test)]
pub fn ema_update(slow: &[(String, Tensor)], fast: &[(String, Tensor)], fraction: f64) {
    tch::no_grad(|| {
        for ((_, s), (_, f)) in slow.iter().zip(fast) {
            let mut s = s.shallow_clone();
            let _ = s.g_mul_scalar_(1.0 - fraction);
            let _ = s.g_add_(&(f * fraction));
        }
    });
}

/// [`ema_update`] only where the bool scalar `apply` holds (decided on the device, no
/// synchronisation); the same arithmetic when it does.
pub fn ema_update_if(
    slow: &[(String, Tensor)],
    fast: &[(String, Tensor)],
    fraction: f64,
    apply: &Tensor,
) {
    tch::no_grad(|| {
        for ((_, s), (_, f)) in slow.iter().zip(fast) {
            let new = s * (1.0 - fraction) + f * fraction;
            s.shallow_clone().copy_(&new.where_self(apply, s));
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn count_and_ema() {
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = value_net(
            &(vs.root() / "critic"),
            2560,
            &CriticConfig::default(),
            Default::default(),
        );
        assert_eq!(crate::nn::layers::count_params(&vs, "critic"), 1_705_727);
        // EMA by hand: slow 1, fast 3, f = 0.02 → 0.98 + 0.06 = 1.04.
        let s = vec![(
            "w".to_string(),
            Tensor::ones([2], (Kind::Float, Device::Cpu)),
        )];
        let f = vec![(
            "w".to_string(),
            Tensor::full([2], 3.0, (Kind::Float, Device::Cpu)),
        )];
        ema_update(&s, &f, 0.02);
        assert!((s[0].1.double_value(&[0]) - 1.04).abs() < 1e-6);
    }
}
