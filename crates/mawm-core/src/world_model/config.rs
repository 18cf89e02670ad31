//! The world model's configuration (§3, App. B, Table 8): its parts' configs, the loss settings
//! of eqs. 2–8 and the plain-DreamerV3 variant.

use serde::{Deserialize, Serialize};

use crate::error::{MawmError, Result};
use crate::optim::OptimConfig;
use crate::world_model::decoder::DecoderConfig;
use crate::world_model::encoder::EncoderConfig;
use crate::world_model::heads::HeadConfig;
use crate::world_model::losses::{AmasRule, Terms};
use crate::world_model::rssm::RssmConfig;

/// Which losses get a learnable harmonizer (spec §4.6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HarmonizerSet {
    /// One per term of eq. 2: o, m, r, c, dyn, rep (default).
    Mawm6,
    /// HarmonyDream's three: video, reward, and one shared by dyn and rep; motion and continue
    /// keep their fixed scales.
    Harmonydream3,
}

/// What the video predictor predicts (§4.3 "With image reconstruction").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VideoTarget {
    /// o_t from the prior [ẑ_t ; h_t], before seeing o_t (RSSM-VP, eq. 7; default).
    NextFrame,
    /// o_t from the posterior [z_t ; h_t] (DreamerV3's reconstruction; ablation).
    Reconstruction,
}

/// World-model loss settings (eqs. 2–8, Table 8).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LossConfig {
    /// Table 8's β per term.
    pub scales: Terms<f64>,
    /// Free bits of KL balancing, on the KL summed over the latents (1 nat).
    pub free_bits: f64,
    /// Focal loss α (0.15).
    pub focal_alpha: f64,
    /// Focal loss γ (4).
    pub focal_gamma: f64,
    /// Motion-aware weight ω of eq. 8 (0.5).
    pub motion_weight: f64,
    /// Ratio of the motion-aware region r_dizzy (0.05).
    pub r_dizzy: f64,
    /// AMAS on; `false` is the "No AMAS" ablation (AMAS ≡ 1).
    pub amas: bool,
    /// Which direction AMAS's indicator takes.
    pub amas_rule: AmasRule,
    /// Include is_first steps in the video loss (Table 8: false).
    pub first_frame_prediction: bool,
    /// Keep the KL terms at is_first steps (DreamerV3 behaviour; spec §4.5).
    pub kl_on_first_step: bool,
    /// Learnable harmonizers on (Table 8: true).
    pub harmonizers: bool,
    /// Which losses get a harmonizer.
    pub harmonizer_set: HarmonizerSet,
    /// Eq. 2 as printed (`false`, the paper): the motion term β_m·(L̄_m·e^{−s_m} + ln(1 + σ_m))
    /// on every batch, also one where AMAS switched motion off on every frame (then only its
    /// regulariser acts, and it lowers s_m). `true`: the regulariser weighted by the share ρ of
    /// valid frames with the motion term on, β_m·(L̄_m·e^{−s_m} + ρ·ln(1 + σ_m)) — continuous in
    /// ρ, the same optimum of σ_m per on-frame — and at ρ = 0 s_m and its AdamW moments held
    /// exactly still (a deviation from eq. 2; no preset turns it on).
    pub motion_guard: bool,
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            scales: Terms::paper_scales(),
            free_bits: 1.0,
            focal_alpha: 0.15,
            focal_gamma: 4.0,
            motion_weight: 0.5,
            r_dizzy: 0.05,
            amas: true,
            amas_rule: AmasRule::AtMost,
            first_frame_prediction: false,
            kl_on_first_step: true,
            harmonizers: true,
            harmonizer_set: HarmonizerSet::Mawm6,
            motion_guard: false,
        }
    }
}

/// The world model (§3, App. B, Table 8).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldModelConfig {
    /// Image side (64; frames are 64×64×3).
    pub image_size: i64,
    /// Image channels (3).
    pub image_channels: i64,
    /// The CBAM image encoder.
    pub encoder: EncoderConfig,
    /// The RSSM.
    pub rssm: RssmConfig,
    /// The video and motion predictors.
    pub decoder: DecoderConfig,
    /// The reward and continue heads.
    pub heads: HeadConfig,
    /// The loss settings.
    pub loss: LossConfig,
    /// Motion prediction (Table 8: true); `false` removes the motion head, L_m and its harmonizer.
    pub motion_predictor: bool,
    /// What the video predictor predicts.
    pub video_target: VideoTarget,
    /// AdamW, lr 1e-4, ε 1e-8, betas (0.9, 0.999), gradient clipping 1000 (Table 8).
    pub optim: OptimConfig,
}

impl Default for WorldModelConfig {
    fn default() -> Self {
        Self {
            image_size: 64,
            image_channels: 3,
            encoder: EncoderConfig::default(),
            rssm: RssmConfig::default(),
            decoder: DecoderConfig::default(),
            heads: HeadConfig::default(),
            loss: LossConfig::default(),
            motion_predictor: true,
            video_target: VideoTarget::NextFrame,
            optim: OptimConfig::default(),
        }
    }
}

impl WorldModelConfig {
    /// Plain DreamerV3 at the same sizes: every MAWM addition switched off — no motion
    /// predictor, reconstruction instead of next-frame prediction, no CBAM, no harmonizers, no
    /// AMAS and no motion weighting of the video loss (ω = 0: the plain squared error).
    pub fn plain_dreamerv3(mut self) -> Self {
        self.motion_predictor = false;
        self.video_target = VideoTarget::Reconstruction;
        self.encoder.cbam = false;
        self.loss.harmonizers = false;
        self.loss.amas = false;
        self.loss.motion_weight = 0.0;
        self
    }

    /// Checks the values a user can get wrong; the message names the key.
    pub fn validate(&self) -> Result<()> {
        let bad = |k: &str, why: &str| Err(MawmError::Config(format!("wm.{k}: {why}")));
        if self.image_size < 16 || self.image_size % 16 != 0 {
            return bad(
                "image_size",
                "must be a positive multiple of 16 (four stride-2 stages)",
            );
        }
        if self.image_channels <= 0 {
            return bad("image_channels", "must be positive");
        }
        for (k, v) in [
            ("encoder.depth", self.encoder.depth),
            ("rssm.z_num", self.rssm.z_num),
            ("rssm.z_class", self.rssm.z_class),
            ("rssm.deter", self.rssm.deter),
            ("rssm.hidden", self.rssm.hidden),
            ("decoder.depth", self.decoder.depth),
            ("heads.units", self.heads.units),
            ("heads.layers", self.heads.layers),
            ("encoder.cbam_in_kernel", self.encoder.cbam_in_kernel),
            ("encoder.cbam_out_kernel", self.encoder.cbam_out_kernel),
        ] {
            if v <= 0 {
                return bad(k, "must be positive");
            }
        }
        for (k, kernel) in [
            ("encoder.cbam_in_kernel", self.encoder.cbam_in_kernel),
            ("encoder.cbam_out_kernel", self.encoder.cbam_out_kernel),
        ] {
            if kernel % 2 == 0 {
                return bad(k, "must be odd (same-size spatial attention)");
            }
        }
        if !(self.encoder.cbam_lr_scale >= 0.0 && self.encoder.cbam_lr_scale.is_finite()) {
            return bad("encoder.cbam_lr_scale", "must be a finite number ≥ 0");
        }
        if self.encoder.cbam_in_reduction <= 0
            || self.image_channels % self.encoder.cbam_in_reduction != 0
        {
            return bad(
                "encoder.cbam_in_reduction",
                "must divide the image channels",
            );
        }
        if self.encoder.cbam_out_reduction <= 0
            || self.encoder.out_channels() % self.encoder.cbam_out_reduction != 0
        {
            return bad("encoder.cbam_out_reduction", "must divide 8·encoder.depth");
        }
        if !(0.0..1.0).contains(&self.rssm.unimix) {
            return bad("rssm.unimix", "must be in [0, 1)");
        }
        if !(0.0..=1.0).contains(&self.loss.focal_alpha) {
            return bad("loss.focal_alpha", "must be in [0, 1]");
        }
        if self.loss.focal_gamma < 0.0 {
            return bad("loss.focal_gamma", "must be ≥ 0");
        }
        if !(0.0..=1.0).contains(&self.loss.motion_weight) {
            return bad("loss.motion_weight", "must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.loss.r_dizzy) {
            return bad("loss.r_dizzy", "must be in [0, 1]");
        }
        if self.loss.free_bits < 0.0 {
            return bad("loss.free_bits", "must be ≥ 0");
        }
        if self.optim.lr <= 0.0 || self.optim.eps <= 0.0 {
            return bad("optim", "lr and eps must be positive");
        }
        Ok(())
    }
}
