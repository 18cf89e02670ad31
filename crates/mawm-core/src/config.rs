//! Configuration: every number of the paper's Table 8 is a named field with that default, every
//! ablation of §4.3 / App. F is a switch, and presets are documented overrides of `paper`.
//!
//! `Default` of every struct is the paper's value; [`Preset`] gives the CPU-sized variants.

use serde::{Deserialize, Serialize};

use crate::error::{MawmError, Result};
use crate::losses::Terms;

// The configuration tree's types that live next to the code they configure, nameable from here.
pub use crate::actor::ActorConfig;
pub use crate::behavior::{ActorGradient, BehaviorConfig};
pub use crate::critic::CriticConfig;
pub use crate::optim::OptimConfig;
pub use crate::replay::ReplayConfig;
pub use crate::returns::ReturnNormConfig;
pub use crate::trainer::TrainConfig;
pub use crate::twohot::TwoHotConfig;

/// The CBAM image encoder (Table 3, eqs. 9–10).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EncoderConfig {
    /// Filters of the first conv; doubled at each of the four stages (32 → 256).
    pub depth: i64,
    /// Both CBAM stages on (Table 9 "− CBAM" is `false`).
    pub cbam: bool,
    /// Channel-attention reduction r of the input CBAM (1).
    pub cbam_in_reduction: i64,
    /// Spatial-attention kernel k of the input CBAM (3).
    pub cbam_in_kernel: i64,
    /// Channel-attention reduction r of the output CBAM (2).
    pub cbam_out_reduction: i64,
    /// Spatial-attention kernel k of the output CBAM (1).
    pub cbam_out_kernel: i64,
    /// Learning-rate multiplier of the CBAM parameters (1: the paper trains every parameter at
    /// the world model's rate). Tried against `dot` seed 4's closed output gate (see
    /// `cbam_spatial_init`): 0.1 let that encoder encode the dot by 5,000 steps, too late for
    /// the policy; not a default.
    pub cbam_lr_scale: f64,
    /// Initial weights of both CBAM spatial-gate convolutions. `trunc_normal` is spec §3.7 (every
    /// hidden weight). The output gate σ(w₁·mean_c + w₂·max_c) has only two weights (σ_w ≈ 0.82
    /// at k = 1) and reads post-SiLU maps whose channel max reaches 3–9, so some seeds start with
    /// the gate all but shut and it never opens (σ′ ≈ 0): `dot` seed 4 draws w = (−1.65, −0.93),
    /// its embedding's spread across states is 0.003 before the first update and 0.0000 from
    /// step 1,250 on (the weights had moved by < 0.005). `zeros` starts every seed with the gate
    /// at ½ everywhere, a seed-independent start.
    pub cbam_spatial_init: GateInit,
}

/// How a CBAM spatial gate's convolution starts (`encoder.cbam_spatial_init`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GateInit {
    /// Truncated normal, fan-avg (spec §3.7).
    TruncNormal,
    /// All zeros: σ(0) = ½ at every pixel.
    Zeros,
}

impl Default for EncoderConfig {
    fn default() -> Self {
        Self {
            depth: 32,
            cbam: true,
            cbam_in_reduction: 1,
            cbam_in_kernel: 3,
            cbam_out_reduction: 2,
            cbam_out_kernel: 1,
            cbam_lr_scale: 1.0,
            cbam_spatial_init: GateInit::TruncNormal,
        }
    }
}

impl EncoderConfig {
    /// Channels after the last conv stage (8·depth).
    pub fn out_channels(&self) -> i64 {
        8 * self.depth
    }
    /// Size of the flattened embedding e_t for a square image of side `image` (4 stride-2 stages).
    pub fn embed_dim(&self, image: i64) -> i64 {
        self.out_channels() * (image / 16) * (image / 16)
    }
}

/// The RSSM (eq. 1, Table 4, Table 8).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RssmConfig {
    /// Number of stochastic variables Z_num (64).
    pub z_num: i64,
    /// Classes per stochastic variable Z_class (32).
    pub z_class: i64,
    /// Deterministic units N_deter (512).
    pub deter: i64,
    /// RSSM hidden units N_hid (512).
    pub hidden: i64,
    /// Uniform mixed into every latent categorical (0.01).
    pub unimix: f64,
}

impl Default for RssmConfig {
    fn default() -> Self {
        Self {
            z_num: 64,
            z_class: 32,
            deter: 512,
            hidden: 512,
            unimix: 0.01,
        }
    }
}

impl RssmConfig {
    /// N_stoch = Z_num·Z_class (2048).
    pub fn stoch_dim(&self) -> i64 {
        self.z_num * self.z_class
    }
    /// Width of s_t = [z_t ; h_t] (2560).
    pub fn feat_dim(&self) -> i64 {
        self.stoch_dim() + self.deter
    }
}

/// The video and motion predictors' transposed-conv stack (Tables 5–6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DecoderConfig {
    /// Filters before the last deconv (32); the stack runs 8·depth → 4·depth → 2·depth → depth.
    pub depth: i64,
}

impl Default for DecoderConfig {
    fn default() -> Self {
        Self { depth: 32 }
    }
}

/// Reward and continue heads (Table 7).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HeadConfig {
    /// MLP units N_unit (512).
    pub units: i64,
    /// Hidden layers (2).
    pub layers: i64,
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

impl Terms<f64> {
    /// Table 8's β: video 1.0, motion 0.5, reward 1.0, cont 1.0, dyn 0.5, rep 0.1.
    pub fn paper_scales() -> Self {
        Terms {
            video: 1.0,
            motion: 0.5,
            reward: 1.0,
            cont: 1.0,
            dyn_: 0.5,
            rep: 0.1,
        }
    }
}

/// Which direction the AMAS indicator of eq. 5 takes (spec §4.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AmasRule {
    /// 1[n ≤ r_dizzy·h·w]: motion focus on while the moving area is small (default).
    AtMost,
    /// 1[n > r_dizzy·h·w], as eq. 5 is printed.
    Above,
}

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
    pub amas_rule: AmasRule,
    /// Include is_first steps in the video loss (Table 8: false).
    pub first_frame_prediction: bool,
    /// Keep the KL terms at is_first steps (DreamerV3 behaviour; spec §4.5).
    pub kl_on_first_step: bool,
    /// Learnable harmonizers on (Table 8: true).
    pub harmonizers: bool,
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
    pub image_channels: i64,
    pub encoder: EncoderConfig,
    pub rssm: RssmConfig,
    pub decoder: DecoderConfig,
    pub heads: HeadConfig,
    pub loss: LossConfig,
    /// Motion prediction (Table 8: true); `false` removes the motion head, L_m and its harmonizer.
    pub motion_predictor: bool,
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

mod mode;
mod preset;
pub use mode::Mode;
pub use preset::Preset;

#[cfg(test)]
mod tests;

/// Everything a run needs: the world model, behaviour learning and the training schedule.
/// Layering for users: a preset, then a file, then `key=value` overrides ([`Config::set`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub wm: WorldModelConfig,
    pub behavior: crate::behavior::BehaviorConfig,
    pub train: crate::trainer::TrainConfig,
}

impl Default for Config {
    fn default() -> Self {
        Self::preset(Preset::Paper)
    }
}

impl Config {
    /// Checks every key (`validate.rs`); the error names the first bad one.
    pub fn validate(&self) -> Result<()> {
        crate::validate::config(self)
    }
}

mod layering;
pub use layering::{first_difference, non_schedule_change, RESUMABLE_KEYS};

#[cfg(test)]
mod layering_tests;
