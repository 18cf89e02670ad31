//! The policy π(a | s) (spec §5.5): an MLP on sg(s_t) with a unimix one-hot categorical for
//! discrete actions or a tanh-mean bounded Normal for continuous ones.

use serde::{Deserialize, Serialize};
use tch::{nn, Tensor};

use crate::env::space::ActionSpace;
use crate::nn::dist::{BoundedNormal, BoundedNormalConfig, OneHotCategorical};
use crate::nn::layers::Mlp;
use crate::rng::Noise;
#[cfg(test)]
use crate::rng::Rng;

/// Actor network settings (\[T\] `configs.yaml: actor`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorConfig {
    /// MLP units per hidden layer.
    pub units: i64,
    /// Hidden layers.
    pub layers: i64,
    /// Unimix of the discrete policy (0.01).
    pub unimix: f64,
    /// Lower bound of a continuous action's standard deviation.
    pub min_std: f64,
    /// Upper bound of a continuous action's standard deviation.
    pub max_std: f64,
    /// Output-layer init scale (1.0).
    pub out_scale: f64,
}

impl Default for ActorConfig {
    fn default() -> Self {
        Self {
            units: 512,
            layers: 2,
            unimix: 0.01,
            min_std: 0.1,
            max_std: 1.0,
            out_scale: 1.0,
        }
    }
}

/// The action distribution for a batch of features.
#[derive(Debug)]
pub enum Policy {
    Discrete(OneHotCategorical),
    Continuous(BoundedNormal),
}

impl Policy {
    #[cfg(test)]
    /// A sampled action (one-hot with straight-through for discrete; soft-clipped and
    /// reparameterised for continuous), (…, A).
    pub fn sample(&self, rng: &mut Rng) -> Tensor {
        match self {
            Policy::Discrete(d) => d.sample(rng),
            Policy::Continuous(d) => d.sample(rng),
        }
    }

    /// A sample drawn from the next uniforms of a tape (the same
    /// numbers as sampling from the tape's `Rng` directly, on the CPU).
    pub fn sample_from(&self, noise: &mut Noise) -> Tensor {
        match self {
            Policy::Discrete(d) => {
                let size = d.probs().size();
                d.sample_with(&noise.uniform(&size[..size.len() - 1]))
            }
            Policy::Continuous(d) => d.sample_with(&noise.normal(&d.mean().size())),
        }
    }

    /// The mode (argmax one-hot / tanh mean), (…, A).
    pub fn mode(&self) -> Tensor {
        match self {
            Policy::Discrete(d) => d.mode(),
            Policy::Continuous(d) => d.mode(),
        }
    }

    /// ln π(a), (…).
    pub fn log_prob(&self, a: &Tensor) -> Tensor {
        match self {
            Policy::Discrete(d) => d.log_prob(a),
            Policy::Continuous(d) => d.log_prob(a),
        }
    }

    /// H[π], (…).
    pub fn entropy(&self) -> Tensor {
        match self {
            Policy::Discrete(d) => d.entropy(),
            Policy::Continuous(d) => d.entropy(),
        }
    }
}

/// π(a | s).
#[derive(Debug)]
pub struct Actor {
    mlp: Mlp,
    space: ActionSpace,
    cfg: ActorConfig,
    feat_dim: i64,
    out_dim: i64,
}

impl Actor {
    /// Variables `p/layer{i}/…`, `p/out/…` (A logits, or A means then A std pre-activations).
    pub fn new(p: &nn::Path, feat_dim: i64, space: &ActionSpace, cfg: &ActorConfig) -> Self {
        let a = space.dim();
        let out = if space.is_discrete() { a } else { 2 * a };
        Self {
            mlp: Mlp::new(p, feat_dim, cfg.units, cfg.layers, out, cfg.out_scale),
            space: space.clone(),
            cfg: *cfg,
            feat_dim,
            out_dim: out,
        }
    }

    /// Width of the features it reads.
    pub fn feat_dim(&self) -> i64 {
        self.feat_dim
    }

    /// Width of [`Actor::outputs`]: A logits, or A means and A std pre-activations.
    pub fn output_dim(&self) -> i64 {
        self.out_dim
    }

    /// Uniforms one sample for `rows` feature rows consumes (see [`Policy::noise_len`]).
    pub fn noise_len(&self, rows: i64) -> i64 {
        if self.space.is_discrete() {
            rows
        } else {
            2 * rows * self.space.dim()
        }
    }

    /// # Shapes
    /// feat (…, feat_dim) → a distribution over (…, A).
    pub fn policy(&self, feat: &Tensor) -> Policy {
        self.policy_of(&self.outputs(feat))
    }

    /// The MLP's raw outputs, (…, A) logits or (…, 2A) for a continuous space.
    pub fn outputs(&self, feat: &Tensor) -> Tensor {
        self.mlp.forward(feat)
    }

    /// The distribution of [`Actor::outputs`]: `policy(f)` is `policy_of(&outputs(f))`.
    pub fn policy_of(&self, out: &Tensor) -> Policy {
        if self.space.is_discrete() {
            Policy::Discrete(OneHotCategorical::new(out, self.cfg.unimix))
        } else {
            let parts = out.chunk(2, -1);
            let cfg = BoundedNormalConfig {
                min_std: self.cfg.min_std,
                max_std: self.cfg.max_std,
            };
            Policy::Continuous(BoundedNormal::new(&parts[0], &parts[1], cfg))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn counts_match_the_paper_shapes() {
        // Spec §11.1: 1,574,912 + 513·A (discrete), + 1,026·A (continuous).
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = Actor::new(
            &(vs.root() / "d"),
            2560,
            &ActionSpace::Discrete { n: 6 },
            &ActorConfig::default(),
        );
        let _ = Actor::new(
            &(vs.root() / "c"),
            2560,
            &ActionSpace::Continuous {
                low: vec![-1.0; 6],
                high: vec![1.0; 6],
            },
            &ActorConfig::default(),
        );
        assert_eq!(
            crate::nn::layers::count_params(&vs, "d"),
            1_574_912 + 513 * 6
        );
        assert_eq!(
            crate::nn::layers::count_params(&vs, "c"),
            1_574_912 + 1_026 * 6
        );
    }

    #[test]
    fn samples_have_the_action_shape_and_bounds() {
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = ActorConfig {
            units: 16,
            ..ActorConfig::default()
        };
        let cont = Actor::new(
            &(vs.root() / "c"),
            8,
            &ActionSpace::Continuous {
                low: vec![-1.0; 3],
                high: vec![1.0; 3],
            },
            &cfg,
        );
        let x = Tensor::randn([5, 8], (Kind::Float, Device::Cpu));
        let a = cont.policy(&x).sample(&mut Rng::new(0));
        assert_eq!(a.size(), vec![5, 3]);
        assert!(a.abs().max().double_value(&[]) <= 1.0);
        let disc = Actor::new(&(vs.root() / "d"), 8, &ActionSpace::Discrete { n: 4 }, &cfg);
        let p = disc.policy(&x);
        let a = p.sample(&mut Rng::new(0));
        assert_eq!(a.size(), vec![5, 4]);
        assert_eq!(a.sum(Kind::Float).double_value(&[]), 5.0);
        assert_eq!(p.entropy().size(), vec![5]);
    }
}
