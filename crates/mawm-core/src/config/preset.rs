//! The presets: `paper` (Table 8) and the CPU-sized `small` and `tiny`, each a documented
//! override of `paper` — sizes, and for `tiny` a CPU training recipe.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::Config;
use crate::error::{MawmError, Result};
use crate::world_model::cbam::GateInit;
use crate::world_model::config::WorldModelConfig;

/// Named configurations. `paper` is Table 8 exactly. [`Preset::world_model`] overrides only sizes,
/// so every loss weight, switch and optimiser setting there stays the paper's; [`Config::preset`]
/// for `tiny` adds a CPU training recipe on top (learning rates, Adam β2, video weight, the
/// actor's entropy bonus; see there).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// Table 8 (≈42M world-model parameters; GPU-sized).
    Paper,
    /// CPU demos: encoder/decoder depth 16, 16×16 latents, 256 deter/hidden/units (≈5M).
    Small,
    /// Tests and the default demo: depth 8, 8×8 latents, 64 deter/hidden/units (≈0.3M);
    /// [`Config::preset`] adds a CPU training recipe that learns `dot` within 5,000 steps.
    Tiny,
}

impl Preset {
    /// Every preset, for listings.
    pub const ALL: [Preset; 3] = [Preset::Paper, Preset::Small, Preset::Tiny];

    /// The world-model configuration of this preset.
    pub fn world_model(self) -> WorldModelConfig {
        let mut c = WorldModelConfig::default();
        let (depth, z, width) = match self {
            Preset::Paper => return c,
            Preset::Small => (16, 16, 256),
            Preset::Tiny => (8, 8, 64),
        };
        c.encoder.depth = depth;
        c.decoder.depth = depth;
        c.rssm.z_num = z;
        c.rssm.z_class = z;
        c.rssm.deter = width;
        c.rssm.hidden = width;
        c.heads.units = width;
        c
    }
}

impl FromStr for Preset {
    type Err = MawmError;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "paper" => Ok(Preset::Paper),
            "small" => Ok(Preset::Small),
            "tiny" => Ok(Preset::Tiny),
            _ => Err(MawmError::Config(format!(
                "unknown preset `{s}` (expected paper, small or tiny)"
            ))),
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Preset::Paper => "paper",
            Preset::Small => "small",
            Preset::Tiny => "tiny",
        })
    }
}

impl Default for Config {
    fn default() -> Self {
        Self::preset(Preset::Paper)
    }
}

impl Config {
    /// A preset: `paper` is Table 8 and \[T\]'s schedule (B 16 × T 64, 2500 prefill steps, one
    /// update per step); the CPU presets also shrink the actor and critic and the batch.
    pub fn preset(p: Preset) -> Self {
        let mut c = Config {
            wm: p.world_model(),
            behavior: Default::default(),
            train: Default::default(),
            eval: Default::default(),
        };
        match p {
            Preset::Paper => {}
            Preset::Small => {
                c.behavior.actor.units = 256;
                c.behavior.critic.units = 256;
                c.train.batch_size = 16;
                c.train.batch_length = 32;
                c.train.prefill = 1000;
                c.train.steps = 20_000;
            }
            Preset::Tiny => {
                c.behavior.actor.units = 64;
                c.behavior.critic.units = 64;
                c.train.batch_size = 8;
                c.train.batch_length = 16;
                c.train.prefill = 500;
                c.train.pretrain = 50;
                // The CPU recipe (a documented override; `docs/results/demo.md` has the runs):
                // with Table 8's optimiser and video weight a model this small takes far longer
                // than a CPU budget to encode a few-pixel object — the encoder's gradient
                // collapses once the mean image is learned and β2 = 0.999 keeps Adam's step tiny.
                // A 10× lr with β2 0.9 and the video term at 0.05 (so that the motion and reward
                // terms steer the shared latent) let the world model see the dot early; the actor
                // and critic then need 10× the paper's lr to use it in the budget.
                c.wm.optim.lr = 1e-3;
                c.wm.optim.beta2 = 0.9;
                c.wm.loss.scales.video = 0.05;
                c.behavior.actor_optim.lr = 3e-4;
                c.behavior.critic_optim.lr = 3e-4;
                // The actor's entropy bonus at 1e-2 (Table 8: 3e-4). With discrete actions the
                // REINFORCE advantage is in raw return units (`reinforce_normalize_advantage` is
                // off, as in [T]), so 3e-4 weighs nothing against it and the policy collapses to
                // near-deterministic, below-random behaviour before the world model is useful.
                c.behavior.entropy = 1e-2;
                // Both CBAM spatial gates start at zero weights (σ = ½ everywhere) instead of
                // spec §3.7's truncated normal: with two weights reading post-SiLU channel
                // maxima, a normal draw can shut the output gate for good.
                c.wm.encoder.cbam_spatial_init = GateInit::Zeros;
                // 5,000 steps ≈ 4,550 updates: the policy begins to use the dot anywhere from
                // about 2,000 to past 4,000 steps, so shorter budgets leave a late seed no room.
                c.train.steps = 5_000;
                c.train.eval_every = 1_000;
                // Dot episodes are 64 steps: 50 of them cost seconds and give a usable mean
                // (the returns are 0 or ~60, so 20 episodes leave the mean ±5 apart).
                c.train.eval_episodes = 50;
                c.train.log_every = 250;
            }
        }
        c
    }
}
