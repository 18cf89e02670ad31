//! Reward and continue predictors (Table 7; spec §3.5): MLPs on s_t = [z_t ; h_t].

use tch::{nn, Tensor};

use crate::nn::layers::Mlp;
use crate::nn::twohot::TwoHot;
use crate::nn::twohot::TwoHotConfig;
use serde::{Deserialize, Serialize};

/// Reward and continue heads (Table 7).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HeadConfig {
    /// MLP units N_unit (512).
    pub units: i64,
    /// Hidden layers (2).
    pub layers: i64,
    /// The reward head's two-hot bins.
    pub two_hot: TwoHotConfig,
}

impl Default for HeadConfig {
    fn default() -> Self {
        Self {
            units: 512,
            layers: 2,
            two_hot: TwoHotConfig::default(),
        }
    }
}

/// r̂_t: a 255-bin two-hot distribution over symlog rewards; the output layer starts at zero, so
/// the first prediction is exactly 0.
#[derive(Debug)]
pub struct RewardHead {
    mlp: Mlp,
    pub two_hot: TwoHot,
}

impl RewardHead {
    /// Variables `p/layer{i}/…`, `p/out/…`.
    pub fn new(p: &nn::Path, in_dim: i64, cfg: &HeadConfig) -> Self {
        let mlp = Mlp::new(p, in_dim, cfg.units, cfg.layers, cfg.two_hot.bins, 0.0);
        Self {
            mlp,
            two_hot: TwoHot::new(cfg.two_hot, p.device()),
        }
    }

    /// Logits over the bins: (…, in) → (…, bins).
    pub fn logits(&self, feat: &Tensor) -> Tensor {
        self.mlp.forward(feat)
    }

    /// Predicted reward symexp(E[bin]): (…, in) → (…).
    pub fn predict(&self, feat: &Tensor) -> Tensor {
        self.two_hot.decode(&self.logits(feat))
    }
}

/// ĉ_t: a Bernoulli over "the episode continues" (output layer uniform, scale 1).
#[derive(Debug)]
pub struct ContinueHead {
    mlp: Mlp,
}

impl ContinueHead {
    pub fn new(p: &nn::Path, in_dim: i64, cfg: &HeadConfig) -> Self {
        Self {
            mlp: Mlp::new(p, in_dim, cfg.units, cfg.layers, 1, 1.0),
        }
    }

    /// The logit ℓ: (…, in) → (…).
    pub fn logit(&self, feat: &Tensor) -> Tensor {
        self.mlp.forward(feat).squeeze_dim(-1)
    }

    /// The probability σ(ℓ): (…, in) → (…).
    pub fn prob(&self, feat: &Tensor) -> Tensor {
        self.logit(feat).sigmoid()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn counts_and_zero_initial_reward() {
        let vs = nn::VarStore::new(Device::Cpu);
        let r = RewardHead::new(&(vs.root() / "reward"), 2560, &HeadConfig::default());
        let _ = ContinueHead::new(&(vs.root() / "cont"), 2560, &HeadConfig::default());
        // Spec §11.1: 1,705,727 and 1,575,425.
        assert_eq!(crate::nn::layers::count_params(&vs, "reward"), 1_705_727);
        assert_eq!(crate::nn::layers::count_params(&vs, "cont"), 1_575_425);
        let x = Tensor::randn([4, 2560], (Kind::Float, Device::Cpu));
        let pred = r.predict(&x);
        assert!(pred.abs().max().double_value(&[]) < 1e-5);
    }
}
