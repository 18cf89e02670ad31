//! The MAWM world model (§3, Fig. 2): CBAM encoder, RSSM, video predictor (next frame from the
//! prior), motion predictor, reward and continue heads, and the harmonized loss of eq. 2.

use serde::{Deserialize, Serialize};
use tch::{nn, Kind, Tensor};

use crate::config::{VideoTarget, WorldModelConfig};
use crate::decoder::ConvDecoder;
use crate::encoder::Encoder;
use crate::error::{MawmError, Result};
use crate::harmonizer::Harmonizers;
use crate::heads::{ContinueHead, RewardHead};
use crate::layers::count_params;
use crate::losses::LossReport;
use crate::rng::Rng;
use crate::rssm::Rssm;
/// The latent states the world model hands out (posterior pass, imagination, acting).
pub use crate::rssm::{Observed, RssmState};
use crate::space::ActionSpace;

mod loss;

pub use crate::batch::Batch;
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
/// inside [`crate::Agent::update`].
#[derive(Debug)]
pub struct WmStep<T = f64> {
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
    pub encoder: i64,
    pub rssm: i64,
    pub video_predictor: i64,
    pub motion_predictor: i64,
    pub reward_head: i64,
    pub continue_head: i64,
    pub harmonizers: i64,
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
        // Decoders: fc, then deconvs (C_in·H_in·W_in·C_out·16 each).
        let decoder = |inp: i64, out_ch: i64| {
            let dd = c.decoder.depth;
            let s0 = img / 16;
            let mut m = inp * 8 * dd * s0 * s0;
            let (mut cin, mut s) = (8 * dd, s0);
            for _ in 0..3 {
                m += cin * s * s * (cin / 2) * 16;
                cin /= 2;
                s *= 2;
            }
            m + cin * s * s * out_ch * 16
        };
        let feat = c.rssm.feat_dim();
        macs += decoder(feat, c.image_channels);
        if c.motion_predictor {
            macs += decoder(feat + st, 1);
        }
        let u = c.heads.units;
        let mlp = |out: i64| feat * u + (c.heads.layers - 1) * u * u + u * out;
        macs + mlp(c.heads.two_hot.bins) + mlp(1)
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

    /// All heads on one posterior pass.
    pub fn predict(&self, obs: &Observed) -> Predictions {
        let (b, t) = (obs.deter.size()[0], obs.deter.size()[1]);
        let img = self.cfg.image_size;
        let video = self.video.forward(&self.video_input(obs).flatten(0, 1)) + 0.5;
        let video = video.view([b, t, self.cfg.image_channels, img, img]);
        let motion_logits = self.motion.as_ref().map(|m| {
            let x = Tensor::cat(&[&obs.post_stoch, &obs.prior_stoch, &obs.deter], -1).flatten(0, 1);
            m.forward(&x).view([b, t, img, img])
        });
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
mod tests {
    use super::*;
    use crate::config::Preset;
    use crate::optim::AdamW;
    use tch::Device;

    fn random_batch(cfg: &WorldModelConfig, b: i64, t: i64, a: i64) -> Batch {
        let img = cfg.image_size;
        let is_first = Tensor::zeros([b, t], (Kind::Float, Device::Cpu));
        let _ = is_first.narrow(1, 0, 1).fill_(1.0);
        Batch {
            frames: Tensor::randint(256, [b, t, 3, img, img], (Kind::Uint8, Device::Cpu)),
            masks: Tensor::rand([b, t, img, img], (Kind::Float, Device::Cpu))
                .gt(0.97)
                .to_kind(Kind::Uint8),
            actions: Tensor::randint(a, [b, t], (Kind::Int64, Device::Cpu))
                .one_hot(a)
                .to_kind(Kind::Float),
            rewards: Tensor::randn([b, t], (Kind::Float, Device::Cpu)),
            is_first,
            is_terminal: Tensor::zeros([b, t], (Kind::Float, Device::Cpu)),
        }
    }

    #[test]
    fn paper_preset_counts_and_shapes() {
        // Spec §11.1: 42,135,664 + 512·A; A = 6 → 42,138,736.
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = Preset::Paper.world_model();
        let wm =
            WorldModel::new(&(vs.root() / "wm"), &cfg, &ActionSpace::Discrete { n: 6 }).unwrap();
        let c = wm.param_counts(&vs);
        assert_eq!(c.encoder, 756_198);
        assert_eq!(c.rssm, 7_350_784 + 512 * 6);
        assert_eq!(c.video_predictor, 11_179_971);
        assert_eq!(c.motion_predictor, 19_567_553);
        assert_eq!(c.reward_head, 1_705_727);
        assert_eq!(c.continue_head, 1_575_425);
        assert_eq!(c.harmonizers, 6);
        assert_eq!(c.total, 42_138_736);
        assert_eq!(
            wm.variables(&vs)
                .iter()
                .map(|(_, t)| t.numel() as i64)
                .sum::<i64>(),
            c.total
        );

        // Every stage's output at the paper preset (Tables 3–7; spec §11.3), on a 2 × 3 batch.
        let batch = random_batch(&cfg, 2, 3, 6);
        let obs = tch::no_grad(|| {
            wm.observe(
                &batch.frames,
                &batch.actions,
                &batch.is_first,
                &mut Rng::new(0),
            )
        });
        assert_eq!(obs.deter.size(), vec![2, 3, 512]);
        assert_eq!(obs.prior_logits.size(), vec![2, 3, 64, 32]);
        assert_eq!(obs.post_logits.size(), vec![2, 3, 64, 32]);
        assert_eq!(obs.post_stoch.size(), vec![2, 3, 2048]);
        assert_eq!(obs.post_feat().size(), vec![2, 3, 2560]);
        let pred = tch::no_grad(|| wm.predict(&obs));
        assert_eq!(pred.video.size(), vec![2, 3, 3, 64, 64]);
        assert_eq!(
            pred.motion_logits.as_ref().unwrap().size(),
            vec![2, 3, 64, 64]
        );
        assert_eq!(pred.reward_logits.size(), vec![2, 3, 255]);
        assert_eq!(pred.cont_logit.size(), vec![2, 3]);
        let next = tch::no_grad(|| {
            wm.imagine_step(
                &obs.posterior_states(),
                &Tensor::zeros([6, 6], (Kind::Float, Device::Cpu)),
                &mut Rng::new(1),
            )
        });
        assert_eq!(next.feat().size(), vec![6, 2560]);
    }

    #[test]
    fn video_prediction_does_not_see_the_frame_it_predicts() {
        // RSSM-VP (eq. 7): ô_t comes from the prior of step t, so perturbing o_t leaves ô_t
        // unchanged (same sampling seed), while ô_{t+1} does change.
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = Preset::Tiny.world_model();
        let wm = WorldModel::new(&vs.root(), &cfg, &ActionSpace::Discrete { n: 3 }).unwrap();
        let batch = random_batch(&cfg, 2, 5, 3);
        let run = |frames: &Tensor| {
            tch::no_grad(|| {
                wm.predict(&wm.observe(frames, &batch.actions, &batch.is_first, &mut Rng::new(7)))
                    .video
            })
        };
        let base = run(&batch.frames);
        let again = run(&batch.frames);
        assert_eq!(
            (&base - &again).abs().max().double_value(&[]),
            0.0,
            "sampling must be reproducible under a seed"
        );
        let perturbed = batch.frames.copy();
        let _ = perturbed.narrow(1, 2, 1).fill_(0);
        let other = run(&perturbed);
        let diff = |t: i64| {
            (base.select(1, t) - other.select(1, t))
                .abs()
                .max()
                .double_value(&[])
        };
        assert_eq!(diff(0), 0.0);
        assert_eq!(diff(1), 0.0);
        assert_eq!(diff(2), 0.0, "ô_2 must not depend on o_2");
        assert!(diff(3) > 1e-4, "ô_3 should depend on o_2 through z_2");

        // The reconstruction ablation does see o_t.
        let vs = nn::VarStore::new(Device::Cpu);
        let rc = WorldModelConfig {
            video_target: VideoTarget::Reconstruction,
            ..cfg
        };
        let wm = WorldModel::new(&vs.root(), &rc, &ActionSpace::Discrete { n: 3 }).unwrap();
        let run = |frames: &Tensor| {
            tch::no_grad(|| {
                wm.predict(&wm.observe(frames, &batch.actions, &batch.is_first, &mut Rng::new(7)))
                    .video
            })
        };
        let d = (run(&batch.frames).select(1, 2) - run(&perturbed).select(1, 2))
            .abs()
            .max()
            .double_value(&[]);
        assert!(d > 1e-4);
    }

    #[test]
    fn ablation_switches_change_the_model() {
        let a = ActionSpace::Discrete { n: 4 };
        let count = |cfg: WorldModelConfig| {
            let vs = nn::VarStore::new(Device::Cpu);
            let wm = WorldModel::new(&vs.root(), &cfg, &a).unwrap();
            wm.param_counts(&vs)
        };
        let base = Preset::Tiny.world_model();
        let full = count(base);
        let no_motion = count(WorldModelConfig {
            motion_predictor: false,
            ..base
        });
        assert_eq!(no_motion.motion_predictor, 0);
        assert_eq!(no_motion.harmonizers, 5);
        let mut no_cbam = base;
        no_cbam.encoder.cbam = false;
        assert!(count(no_cbam).encoder < full.encoder);
        let mut no_h = base;
        no_h.loss.harmonizers = false;
        assert_eq!(count(no_h).harmonizers, 0);

        // Losses: every switch yields a finite loss; without harmonizers the total is Σβ·L.
        // unimix = 0 (allowed) too: ln p of the latents is their log-softmax, never ln 0.
        let mut no_unimix = base;
        no_unimix.rssm.unimix = 0.0;
        let batch = random_batch(&base, 2, 4, 4);
        for cfg in [
            base,
            no_cbam,
            no_h,
            no_unimix,
            WorldModelConfig {
                motion_predictor: false,
                ..base
            },
        ] {
            let vs = nn::VarStore::new(Device::Cpu);
            let wm = WorldModel::new(&vs.root(), &cfg, &a).unwrap();
            let (total, rep, _) = wm.loss(&batch, &mut Rng::new(0)).unwrap();
            assert!(total.double_value(&[]).is_finite());
            assert!(rep.kl.is_finite());
            assert!(rep.prior_entropy.is_finite());
            assert!(rep.post_entropy.is_finite());
            if !cfg.loss.harmonizers {
                let s = cfg.loss.scales;
                let t = rep.terms;
                let want = s.video * t.video
                    + s.motion * t.motion
                    + s.reward * t.reward
                    + s.cont * t.cont
                    + s.dyn_ * t.dyn_
                    + s.rep * t.rep;
                assert!(
                    (rep.total - want).abs() < 1e-3 * want.abs().max(1.0),
                    "{rep:?}"
                );
            }
            if !cfg.motion_predictor {
                assert_eq!(rep.terms.motion, 0.0);
            }
        }
        // No AMAS: the gate is 1 everywhere.
        let mut no_amas = base;
        no_amas.loss.amas = false;
        no_amas.loss.amas_rule = crate::config::AmasRule::Above;
        let vs = nn::VarStore::new(Device::Cpu);
        let wm = WorldModel::new(&vs.root(), &no_amas, &a).unwrap();
        assert_eq!(wm.loss(&batch, &mut Rng::new(0)).unwrap().1.amas_on, 1.0);
    }

    #[test]
    fn bad_batches_are_errors() {
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = Preset::Tiny.world_model();
        let wm = WorldModel::new(&vs.root(), &cfg, &ActionSpace::Discrete { n: 3 }).unwrap();
        let mut b = random_batch(&cfg, 2, 3, 3);
        b.actions = Tensor::zeros([2, 3, 5], (Kind::Float, Device::Cpu));
        let err = wm.loss(&b, &mut Rng::new(0)).unwrap_err().to_string();
        assert!(err.contains("actions"), "{err}");
        let mut b = random_batch(&cfg, 2, 3, 3);
        b.frames = Tensor::zeros([2, 3, 3, 32, 32], (Kind::Uint8, Device::Cpu));
        assert!(wm
            .loss(&b, &mut Rng::new(0))
            .unwrap_err()
            .to_string()
            .contains("frames"));
    }

    /// A `tiny` world model under `wm/` in `vs` (3 discrete actions) and its optimiser.
    fn tiny_trainable(vs: &nn::VarStore) -> (WorldModelConfig, WorldModel, AdamW) {
        let cfg = Preset::Tiny.world_model();
        let wm =
            WorldModel::new(&(vs.root() / "wm"), &cfg, &ActionSpace::Discrete { n: 3 }).unwrap();
        let opt = AdamW::from_vars(wm.variables(vs), cfg.optim);
        (cfg, wm, opt)
    }

    #[test]
    fn sigma_m_stays_bounded_over_batches_where_amas_is_off_everywhere() {
        // Every pixel moving (masks all 1, far above r_dizzy·HW): AMAS switches the motion term
        // off on every frame. The motion harmonizer gets no gradient from such batches, so
        // σ_m stays at its value instead of drifting towards 0 (spec §4.6, issue 13).
        let vs = nn::VarStore::new(Device::Cpu);
        let (cfg, wm, mut opt) = tiny_trainable(&vs);
        let mut batch = random_batch(&cfg, 1, 3, 3);
        batch.masks = batch.masks.ones_like();
        let s_m = || vs.variables()["wm.harmonizers.m"].double_value(&[]);
        let mut rng = Rng::new(0);
        // 50 whole updates here (each gives s_m exactly no gradient, so more would show
        // nothing new); the 1,000-step drift and its absence are in harmonizer.rs's test.
        for _ in 0..50 {
            let step = wm.train_step(&batch, &mut opt, &mut rng).unwrap();
            assert_eq!(step.report.amas_on, 0.0);
        }
        let sigma = s_m().exp();
        assert!((sigma - 1.0).abs() < 1e-6, "σ_m drifted to {sigma}");
        // A batch with motion still trains it.
        let moving = random_batch(&cfg, 1, 3, 3);
        wm.train_step(&moving, &mut opt, &mut rng).unwrap();
        assert!(s_m() != 0.0, "σ_m must train where there is motion");
    }

    #[test]
    fn train_step_changes_parameters_and_reports_every_term() {
        let vs = nn::VarStore::new(Device::Cpu);
        let (cfg, wm, mut opt) = tiny_trainable(&vs);
        let batch = random_batch(&cfg, 2, 4, 3);
        let before = wm.rssm.config().deter;
        let s0 = vs.variables()["wm.harmonizers.o"].double_value(&[]);
        let step = wm.train_step(&batch, &mut opt, &mut Rng::new(0)).unwrap();
        assert_eq!(before, 64);
        assert!(step.grad_norm > 0.0 && step.grad_norm.is_finite());
        assert_eq!(step.starts.deter.size(), vec![8, 64]);
        let s1 = vs.variables()["wm.harmonizers.o"].double_value(&[]);
        assert!(s1 != s0, "the video harmonizer must train");
        let t = step.report.terms;
        for v in [t.video, t.motion, t.reward, t.cont, t.dyn_, t.rep] {
            assert!(v.is_finite() && v >= 0.0, "{t:?}");
        }
        // Free bits: dyn and rep are at least 1.
        assert!(t.dyn_ >= 1.0 - 1e-6 && t.rep >= 1.0 - 1e-6);
    }
}
