//! The MAWM world model (§3, Fig. 2): CBAM encoder, RSSM, video predictor (next frame from the
//! prior), motion predictor, reward and continue heads, and the harmonized loss of eq. 2.

pub(crate) mod batch;
pub(crate) mod cbam;
pub(crate) mod config;
pub(crate) mod decoder;
pub(crate) mod encoder;
pub(crate) mod harmonizer;
pub(crate) mod heads;
pub(crate) mod losses;
#[cfg(all(test, feature = "cpu-kernels"))]
mod losses_kernels;
pub(crate) mod rssm;

use config::{VideoTarget, WorldModelConfig};
pub use losses::{LossReport, Terms};

use serde::{Deserialize, Serialize};
use tch::{nn, Kind, Tensor};

use crate::env::space::ActionSpace;
use crate::error::{MawmError, Result};
use crate::nn::layers::count_params;
use crate::rng::Rng;
use crate::world_model::decoder::ConvDecoder;
use crate::world_model::encoder::Encoder;
use crate::world_model::harmonizer::Harmonizers;
use crate::world_model::heads::{ContinueHead, RewardHead};
use crate::world_model::rssm::Rssm;
/// The latent states the world model hands out (posterior pass, imagination, acting).
pub use crate::world_model::rssm::{Observed, RssmState};

mod loss;
pub mod open_loop;
mod split;

pub use crate::world_model::batch::Batch;
pub use loss::resolve_report;

/// Per-step predictions of one posterior pass.
#[derive(Debug)]
pub struct Predictions {
    /// ô_t, (B, T, C, H, W), in image units (≈ [0, 1]; no output activation).
    pub video: Tensor,
    /// Motion logits u_t, (B, T, H, W); `None` without the motion predictor.
    pub motion_logits: Option<Tensor>,
    /// Reward logits, (B, T, bins).
    pub reward_logits: Tensor,
    /// Continue logit, (B, T).
    pub cont_logit: Tensor,
}

/// What one world-model update returns. `T` is `f64`, or a scalar tensor still on the device
/// inside [`crate::agent::Agent::update`].
#[derive(Debug)]
pub struct WmStep<T = f64> {
    /// The loss of eq. 2 with every term by name.
    pub report: LossReport<T>,
    /// Global gradient norm before clipping.
    pub grad_norm: T,
    /// Whether the loss and its gradient were finite (1) — only then was the step applied.
    pub finite: T,
    /// The B·T posterior states, detached: the start states of imagination.
    pub starts: RssmState,
}

/// Parameter counts per module (trainable variables).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct WmParamCounts {
    /// The CBAM image encoder.
    pub encoder: i64,
    /// The RSSM (sequence model, prior, posterior, initial state).
    pub rssm: i64,
    /// The video predictor.
    pub video_predictor: i64,
    /// The motion predictor (0 without it).
    pub motion_predictor: i64,
    /// The reward head.
    pub reward_head: i64,
    /// The continue head.
    pub continue_head: i64,
    /// The learnable harmonizers (eq. 2).
    pub harmonizers: i64,
    /// All of them.
    pub total: i64,
}

/// The world model; its variables live under the `nn::Path` it was built with.
#[derive(Debug)]
pub struct WorldModel {
    cfg: WorldModelConfig,
    action_space: ActionSpace,
    prefix: String,
    pub(crate) encoder: Encoder,
    pub(crate) rssm: Rssm,
    pub(crate) video: ConvDecoder,
    pub(crate) motion: Option<ConvDecoder>,
    pub(crate) reward: RewardHead,
    pub(crate) cont: ContinueHead,
    pub(crate) harmonizers: Harmonizers,
}

impl WorldModel {
    /// Builds every module under `p` (`p/encoder`, `p/rssm`, `p/video`, `p/motion`, `p/reward`,
    /// `p/cont`, `p/harmonizers`).
    pub fn new(p: &nn::Path, cfg: &WorldModelConfig, action_space: &ActionSpace) -> Result<Self> {
        cfg.validate()?;
        let a = action_space.dim();
        if a <= 0 {
            return Err(MawmError::Config("action space has no dimensions".into()));
        }
        let encoder = Encoder::new(
            &(p / "encoder"),
            &cfg.encoder,
            cfg.image_size,
            cfg.image_channels,
        );
        let rssm = Rssm::new(&(p / "rssm"), &cfg.rssm, a, encoder.embed_dim());
        let feat = cfg.rssm.feat_dim();
        let video = ConvDecoder::new(
            &(p / "video"),
            feat,
            &cfg.decoder,
            cfg.image_channels,
            cfg.image_size,
        );
        let motion = cfg.motion_predictor.then(|| {
            // Input [z_t ; ẑ_t ; h_t] (spec §3.4).
            ConvDecoder::new(
                &(p / "motion"),
                feat + cfg.rssm.stoch_dim(),
                &cfg.decoder,
                1,
                cfg.image_size,
            )
        });
        let reward = RewardHead::new(&(p / "reward"), feat, &cfg.heads);
        let cont = ContinueHead::new(&(p / "cont"), feat, &cfg.heads);
        let harmonizers = Harmonizers::new(&(p / "harmonizers"), &cfg.loss, cfg.motion_predictor);
        let prefix = p.components().collect::<Vec<_>>().join(".");
        Ok(Self {
            cfg: *cfg,
            action_space: action_space.clone(),
            prefix,
            encoder,
            rssm,
            video,
            motion,
            reward,
            cont,
            harmonizers,
        })
    }

    /// The configuration the world model was built with.
    pub fn config(&self) -> &WorldModelConfig {
        &self.cfg
    }

    /// The image encoder (CBAM-in, the conv stack, CBAM-out).
    pub fn encoder(&self) -> &Encoder {
        &self.encoder
    }

    /// The RSSM (sequence model, prior, posterior).
    pub fn rssm(&self) -> &Rssm {
        &self.rssm
    }

    /// The reward head.
    pub fn reward_head(&self) -> &RewardHead {
        &self.reward
    }

    /// The action space it predicts under.
    pub fn action_space(&self) -> &ActionSpace {
        &self.action_space
    }

    /// The world model's trainable variables in `vs`, sorted by name.
    pub fn variables(&self, vs: &nn::VarStore) -> Vec<(String, Tensor)> {
        let dot = format!("{}.", self.prefix);
        let mut v: Vec<(String, Tensor)> = vs
            .variables()
            .into_iter()
            .filter(|(n, t)| t.requires_grad() && (self.prefix.is_empty() || n.starts_with(&dot)))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    /// Parameter counts per module.
    pub fn param_counts(&self, vs: &nn::VarStore) -> WmParamCounts {
        let sub = |m: &str| {
            let name = if self.prefix.is_empty() {
                m.to_string()
            } else {
                format!("{}.{m}", self.prefix)
            };
            count_params(vs, &name)
        };
        let c = WmParamCounts {
            encoder: sub("encoder"),
            rssm: sub("rssm"),
            video_predictor: sub("video"),
            motion_predictor: sub("motion"),
            reward_head: sub("reward"),
            continue_head: sub("cont"),
            harmonizers: sub("harmonizers"),
            total: 0,
        };
        WmParamCounts {
            total: c.encoder
                + c.rssm
                + c.video_predictor
                + c.motion_predictor
                + c.reward_head
                + c.continue_head
                + c.harmonizers,
            ..c
        }
    }

    /// Multiply–accumulates of one forward pass per (b, t) step (encoder, one RSSM filtering
    /// step, both predictors, both heads), from the layer shapes. A training step costs about
    /// 3 × 2 × this × B × T floating-point operations (forward + backward ≈ 3 forwards).
    pub fn forward_macs_per_step(&self) -> i64 {
        let c = &self.cfg;
        let img = c.image_size;
        let a = self.action_space.dim();
        // Encoder: four 4×4 stride-2 convs (CBAM is negligible but counted).
        let mut macs = 0i64;
        let (mut ch, mut side) = (c.image_channels, img);
        if c.encoder.cbam {
            macs += 2 * ch * (ch / c.encoder.cbam_in_reduction) * 2
                + 2 * c.encoder.cbam_in_kernel.pow(2) * side * side;
        }
        for i in 0..4 {
            let out = c.encoder.depth << i;
            side /= 2;
            macs += out * side * side * ch * 16;
            ch = out;
        }
        if c.encoder.cbam {
            macs += 2 * ch * (ch / c.encoder.cbam_out_reduction) * 2
                + 2 * c.encoder.cbam_out_kernel.pow(2) * side * side;
        }
        let e = c.encoder.embed_dim(img);
        // RSSM filtering step.
        let (st, d, h) = (c.rssm.stoch_dim(), c.rssm.deter, c.rssm.hidden);
        macs += (st + a) * h + (h + d) * 3 * d + d * h + h * st + (d + e) * h + h * st;
        let feat = c.rssm.feat_dim();
        macs += self.decoder_macs(feat, c.image_channels);
        if c.motion_predictor {
            macs += self.decoder_macs(feat + st, 1);
        }
        let u = c.heads.units;
        let mlp = |out: i64| feat * u + (c.heads.layers - 1) * u * u + u * out;
        macs + mlp(c.heads.two_hot.bins) + mlp(1)
    }

    /// Multiply–accumulates of one predictor's forward pass per image: the fc layer, then the
    /// transposed convolutions (C_in·H_in·W_in·C_out·16 each).
    fn decoder_macs(&self, inp: i64, out_ch: i64) -> i64 {
        let (dd, img) = (self.cfg.decoder.depth, self.cfg.image_size);
        let s0 = img / 16;
        let mut m = inp * 8 * dd * s0 * s0;
        let (mut cin, mut s) = (8 * dd, s0);
        for _ in 0..3 {
            m += cin * s * s * (cin / 2) * 16;
            cin /= 2;
            s *= 2;
        }
        m + cin * s * s * out_ch * 16
    }

    /// u8 frames → floats in [0, 1]. (…, C, H, W) → same.
    pub fn preprocess(frames: &Tensor) -> Tensor {
        if frames.kind() == Kind::Uint8 {
            frames.to_kind(Kind::Float) / 255.0
        } else {
            frames.to_kind(Kind::Float)
        }
    }

    /// # Shapes
    /// frames (B, T, C, H, W) u8 or [0, 1] floats → embed (B, T, E).
    pub fn encode(&self, frames: &Tensor) -> Tensor {
        let s = frames.size();
        let x = Self::preprocess(&frames.flatten(0, 1));
        self.encoder.forward(&x).view([s[0], s[1], -1])
    }

    /// The posterior pass (Algorithm 1's representation step) over a batch.
    /// # Shapes
    /// frames (B, T, C, H, W), actions (B, T, A), is_first (B, T) → [`Observed`] with
    /// h (B, T, N_deter), logits (B, T, Z_num, Z_class), samples (B, T, N_stoch).
    pub fn observe(
        &self,
        frames: &Tensor,
        actions: &Tensor,
        is_first: &Tensor,
        rng: &mut Rng,
    ) -> Observed {
        let embed = self.encode(frames);
        self.rssm.observe(
            &embed,
            &actions.to_kind(Kind::Float),
            &is_first.to_kind(Kind::Float),
            rng,
        )
    }

    /// One prior step for behaviour learning: (state, action) → next state, sampled prior ẑ.
    /// # Shapes
    /// state (N, …), action (N, A) → state (N, …)
    pub fn imagine_step(&self, state: &RssmState, action: &Tensor, rng: &mut Rng) -> RssmState {
        self.rssm.imagine_step(state, action, rng)
    }

    /// The video predictor's input: the prior [ẑ_t ; h_t] for next-frame prediction (eq. 7), or
    /// the posterior [z_t ; h_t] for the reconstruction ablation. (B, T, feat).
    pub fn video_input(&self, obs: &Observed) -> Tensor {
        match self.cfg.video_target {
            VideoTarget::NextFrame => obs.prior_feat(),
            VideoTarget::Reconstruction => obs.post_feat(),
        }
    }

    /// The motion predictor's input [z_t ; ẑ_t ; h_t] (spec §3.4), flattened to (B·T, feat + stoch).
    fn motion_input(obs: &Observed) -> Tensor {
        Tensor::cat(&[&obs.post_stoch, &obs.prior_stoch, &obs.deter], -1).flatten(0, 1)
    }

    /// The video predictor on its flattened input (B·T, feat) → ô, (B, T, C, H, W).
    fn video_prediction(&self, x: &Tensor, b: i64, t: i64) -> Tensor {
        let img = self.cfg.image_size;
        let video = self.video.forward(x) + 0.5;
        video.view([b, t, self.cfg.image_channels, img, img])
    }

    /// The motion predictor on its flattened input → logits (B, T, H, W).
    fn motion_prediction(motion: &ConvDecoder, x: &Tensor, b: i64, t: i64, img: i64) -> Tensor {
        motion.forward(x).view([b, t, img, img])
    }

    /// All heads on one posterior pass.
    pub fn predict(&self, obs: &Observed) -> Predictions {
        let (b, t) = (obs.deter.size()[0], obs.deter.size()[1]);
        let img = self.cfg.image_size;
        let video = self.video_prediction(&self.video_input(obs).flatten(0, 1), b, t);
        let motion_logits = self
            .motion
            .as_ref()
            .map(|m| Self::motion_prediction(m, &Self::motion_input(obs), b, t, img));
        let feat = obs.post_feat();
        Predictions {
            video,
            motion_logits,
            reward_logits: self.reward.logits(&feat),
            cont_logit: self.cont.logit(&feat),
        }
    }
}

#[cfg(test)]
mod tests;
