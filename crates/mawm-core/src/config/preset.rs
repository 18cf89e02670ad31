//! The presets: `paper` (Table 8) and the CPU-sized `small` and `tiny`, each a documented
//! override of `paper` — sizes, and for `tiny` a CPU training recipe.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::{Config, GateInit, WorldModelConfig};
use crate::error::{MawmError, Result};

/// Named configurations. `paper` is Table 8 exactly. [`Preset::world_model`] overrides only sizes,
/// so every loss weight, switch and optimiser setting there stays the paper's; [`Config::preset`]
/// for `tiny` adds a CPU training recipe on top (learning rates, Adam β2, video weight; see there).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// Table 8 (≈42M world-model parameters; GPU-sized).
    Paper,
    /// CPU demos: encoder/decoder depth 16, 16×16 latents, 256 deter/hidden/units (≈5M).
    Small,
    /// Tests and the default demo: depth 8, 8×8 latents, 64 deter/hidden/units (≈0.3M);
    /// [`Config::preset`] adds a CPU training recipe that learns `dot` in 4,000 steps.
    Tiny,
}

impl Preset {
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

impl Config {
    /// A preset: `paper` is Table 8 and \[T\]'s schedule (B 16 × T 64, 2500 prefill steps, one
    /// update per step); the CPU presets also shrink the actor and critic and the batch.
    pub fn preset(p: Preset) -> Self {
        let mut c = Config {
            wm: p.world_model(),
            behavior: Default::default(),
            train: Default::default(),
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
                // The CPU recipe: Table 8's optimiser and video weight make a model this small
                // take far longer than a CPU budget to encode a few-pixel object (measured on
                // `dot`: the encoder's gradient collapses once the mean image is learned and
                // Adam's β2 = 0.999 keeps its step tiny for thousands of updates). A 10× lr with
                // β2 0.9 and the video term at 0.05 (so the motion and reward terms steer the
                // shared latent) make the world model see the dot within ~1,250 updates; the
                // actor and critic then need 10× the paper's lr to use it in this budget.
                c.wm.optim.lr = 1e-3;
                c.wm.optim.beta2 = 0.9;
                c.wm.loss.scales.video = 0.05;
                c.behavior.actor_optim.lr = 3e-4;
                c.behavior.critic_optim.lr = 3e-4;
                // Both CBAM spatial gates start at zero weights (σ = ½ everywhere) instead of
                // spec §3.7's truncated normal: with two weights reading post-SiLU channel
                // maxima, a normal draw can shut the output gate for good (`dot` seed 4:
                // w = (−1.65, −0.93), embedding constant from step 1,250, return 8.4 vs random
                // 7.5). See `encoder.cbam_spatial_init`.
                c.wm.encoder.cbam_spatial_init = GateInit::Zeros;
                // 5,000 steps ≈ 4,550 updates. Measured on `dot` with this recipe (one libtorch
                // thread per run, 2–3 runs at a time on this project's 2-core AMD EPYC machine;
                // `mawm eval` of each final checkpoint, 50 episodes, random ≈ 6, optimal ≈ 56.9):
                // seeds 0–4 score 54.2, 53.7, 52.9, 51.1, 53.3 — +47.7, +46.4, +48.5, +44.9,
                // +45.8 over random (with the truncated-normal gates: seeds 0–3 +43 to +48, seed 4
                // +0.9). Evaluations at 1k–4k steps: 0–5, 2–20, 15–38, 45–54, so the policy
                // uses the dot between 2,000 and 4,000 steps; shorter budgets mostly do not learn.
                // 4,500 steps, tried on a 2-core Intel Xeon machine of this project: +39.2 (seed
                // 0, 2 threads, 765 s: no faster than 12 min there), +48.2, +44.8, +45.4, +44.8
                // (seeds 1–4, 1 thread each); seed 0 was at 3.7 at 3,000 steps, so the last
                // 500 steps are this budget's room for a CPU on which a seed learns late.
                // With the fused CBAM, deconvolution and video-loss kernels (same Intel
                // machine, 5,000 steps): seed 0 +46.7 (2 threads, 626 s), seeds 1–4 +46.5,
                // +48.1, +49.0, +45.9 (1 thread each, two at a time). Re-run after the fused
                // first-layer input gradient and acting's convolution kernel (float rounding
                // only; 1 thread each, several runs at a time): seeds 0–2 +41.1, +48.6, +29.7
                // (seed 2: 40.8 at 4,000 steps, 34.1 at 5,000), seeds 3–4 +50.3, +42.7; seed 0
                // with 2 threads alone (as `make train`) +47.0 in 1,041 s on a day the machine ran
                // ~1.6× slow (626 s above was a normal day).
                // 8-step windows (`train.batch_length = 8`) halve an update (84 vs 147 ms) but
                // learn later: seeds 0–4 +47.1, +45.3, +44.3, +49.8, +36.6 at 5,000 steps, all
                // below +6 at 3,000 (same machine, 1 thread each, with the fused first-layer
                // input gradient; before it +35.4 to +47.8); the dot learning test uses them,
                // the demo keeps 16 for its room. The 16-step results above predate that
                // change, which alters only float rounding.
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
