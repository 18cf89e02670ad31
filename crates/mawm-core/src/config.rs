//! Configuration: every number of the paper's Table 8 is a named field with that default, every
//! ablation of §4.3 / App. F is a switch, and presets are documented overrides of `paper`.
//!
//! `Default` of every struct is the paper's value; [`Preset`] gives the CPU-sized variants.

use std::fmt;
use std::str::FromStr;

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_defaults_are_table_8() {
        let c = Preset::Paper.world_model();
        assert_eq!(c, WorldModelConfig::default());
        assert_eq!((c.image_size, c.image_channels), (64, 3));
        assert_eq!(
            (c.rssm.z_num, c.rssm.z_class, c.rssm.stoch_dim()),
            (64, 32, 2048)
        );
        assert_eq!(
            (c.rssm.deter, c.rssm.hidden, c.heads.units),
            (512, 512, 512)
        );
        assert!(c.motion_predictor && c.loss.harmonizers && !c.loss.first_frame_prediction);
        assert_eq!(c.loss.r_dizzy, 0.05);
        let s = c.loss.scales;
        assert_eq!(
            (s.video, s.motion, s.reward, s.cont, s.dyn_, s.rep),
            (1.0, 0.5, 1.0, 1.0, 0.5, 0.1)
        );
        assert_eq!(
            (c.loss.focal_alpha, c.loss.focal_gamma, c.loss.motion_weight),
            (0.15, 4.0, 0.5)
        );
        let o = c.optim;
        assert_eq!(
            (o.lr, o.eps, o.beta1, o.beta2, o.clip),
            (1e-4, 1e-8, 0.9, 0.999, Some(1000.0))
        );
        assert_eq!(c.encoder.embed_dim(64), 4096);
        assert_eq!(c.rssm.feat_dim(), 2560);
        for p in Preset::ALL {
            p.world_model().validate().unwrap();
            assert_eq!(p.to_string().parse::<Preset>().unwrap(), p);
        }
    }

    #[test]
    fn presets_only_change_sizes() {
        let (paper, tiny) = (Preset::Paper.world_model(), Preset::Tiny.world_model());
        assert_eq!(paper.loss, tiny.loss);
        assert_eq!(paper.optim, tiny.optim);
        assert_eq!(paper.motion_predictor, tiny.motion_predictor);
        assert_ne!(paper.rssm, tiny.rssm);
    }

    #[test]
    fn tiny_recipe_changes_only_the_named_optimiser_and_video_keys() {
        let (paper, tiny) = (Config::preset(Preset::Paper), Config::preset(Preset::Tiny));
        let (p, t) = (paper.wm.optim, tiny.wm.optim);
        assert_eq!((t.lr, t.beta2), (1e-3, 0.9));
        assert_eq!(
            (t.beta1, t.eps, t.weight_decay, t.clip),
            (p.beta1, p.eps, p.weight_decay, p.clip)
        );
        assert_eq!(tiny.wm.loss.scales.video, 0.05);
        let mut loss = tiny.wm.loss;
        loss.scales.video = paper.wm.loss.scales.video;
        assert_eq!(loss, paper.wm.loss, "only the video weight differs");
        assert_eq!(tiny.behavior.actor_optim.lr, 3e-4);
        assert_eq!(tiny.behavior.critic_optim.lr, 3e-4);
        assert_eq!(
            tiny.behavior.actor_optim.beta2,
            paper.behavior.actor_optim.beta2
        );
        // `small` keeps Table 8's optimiser and loss.
        let small = Config::preset(Preset::Small);
        assert_eq!(
            (small.wm.optim, small.wm.loss),
            (paper.wm.optim, paper.wm.loss)
        );
        assert_eq!(small.behavior.actor_optim, paper.behavior.actor_optim);
    }

    #[test]
    fn unknown_keys_and_bad_values_name_the_key() {
        let err = serde_json::from_str::<WorldModelConfig>(r#"{"rssm": {"z_nmu": 3}}"#)
            .unwrap_err()
            .to_string();
        assert!(err.contains("z_nmu"), "{err}");
        let mut c = WorldModelConfig::default();
        c.loss.focal_alpha = 1.5;
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("loss.focal_alpha"));
        c = WorldModelConfig::default();
        c.encoder.cbam_out_reduction = 3;
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("cbam_out_reduction"));
        assert!("huge".parse::<Preset>().is_err());
        // A partial override keeps the other defaults.
        let c: WorldModelConfig =
            serde_json::from_str(r#"{"loss": {"amas": false, "amas_rule": "above"}}"#).unwrap();
        assert!(!c.loss.amas && c.loss.amas_rule == AmasRule::Above && c.loss.focal_alpha == 0.15);
    }
}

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
                // 5,000 steps ≈ 4,550 updates: ≈ 11 min on this project's 2-core Intel machine
                // (≈ 0.14 s per update). Measured on `dot` (50 evaluation episodes, random ≈ 7,
                // optimal ≈ 56.9): the policy starts to use the dot between 2,500 and 4,000
                // steps depending on the seed and the CPU (seed 0 was at 40.3 at 4,000 steps
                // here and at 24.6 on an AMD EPYC), so 4,000 steps was the floor, not a budget.
                // At 5,000 (4,500 for seed 1): seeds 0–3 score 55.8, 54.0, 54.9, 50.9 (+43 to
                // +48 over random); seed 4 does not learn (8.4 vs 7.5): its encoder's output
                // CBAM gate saturates at 0 (see `encoder.cbam_lr_scale`).
                c.train.steps = 5_000;
                c.train.eval_every = 1_000;
                // Dot episodes are 64 steps: 20 of them cost seconds and give a usable mean.
                c.train.eval_episodes = 20;
                c.train.log_every = 250;
            }
        }
        c
    }

    /// Merges a TOML document over this configuration (only the keys it names change).
    pub fn merge_toml(&self, text: &str) -> Result<Self> {
        let overlay: toml::Value =
            toml::from_str(text).map_err(|e| MawmError::Config(format!("config file: {e}")))?;
        let mut base = serde_json::to_value(self)?;
        merge_json(&mut base, serde_json::to_value(overlay)?, "")?;
        Self::from_json(base)
    }

    /// Applies one `key=value` override, e.g. `wm.loss.amas=false` or `train.steps=5000`.
    /// The value is read as TOML (numbers, booleans, strings, arrays); unknown keys are errors.
    pub fn set(&self, assignment: &str) -> Result<Self> {
        let (key, value) = assignment.split_once('=').ok_or_else(|| {
            MawmError::Config(format!("override `{assignment}`: expected key=value"))
        })?;
        let key = legacy_key(key.trim());
        let key = key.as_str();
        let parsed: toml::Value = toml::from_str(&format!("v = {}", value.trim()))
            .or_else(|_| toml::from_str(&format!("v = {:?}", value.trim())))
            .map_err(|e| MawmError::Config(format!("override `{key}`: bad value: {e}")))?;
        let v = serde_json::to_value(
            parsed
                .get("v")
                .cloned()
                .unwrap_or(toml::Value::Boolean(false)),
        )?;
        let mut base = serde_json::to_value(self)?;
        let mut node = &mut base;
        let parts: Vec<&str> = key.split('.').collect();
        for (i, part) in parts.iter().enumerate() {
            let obj = node.as_object_mut().ok_or_else(|| {
                MawmError::Config(format!(
                    "override `{key}`: `{}` is not a section",
                    parts[..i].join(".")
                ))
            })?;
            if !obj.contains_key(*part) {
                return Err(MawmError::Config(format!("unknown config key `{key}`")));
            }
            node = obj.get_mut(*part).expect("checked above");
        }
        if node.is_object() {
            return Err(MawmError::Config(format!(
                "override `{key}`: is a section, name a field inside it"
            )));
        }
        *node = v;
        Self::from_json(base).map_err(|e| MawmError::Config(format!("override `{key}`: {e}")))
    }

    fn from_json(v: serde_json::Value) -> Result<Self> {
        let c: Config = serde_path_to_error::deserialize(v)
            .map_err(|e| MawmError::Config(format!("{}: {}", e.path(), e.inner())))?;
        c.validate()?;
        Ok(c)
    }

    /// Checks every key (`validate.rs`); the error names the first bad one.
    pub fn validate(&self) -> Result<()> {
        crate::validate::config(self)
    }
}

/// Keys a resumed run may change (the schedule); everything else is the model and what it
/// learns, and stays as the checkpoint has it.
pub const RESUMABLE_KEYS: &[&str] = &[
    "train.steps",
    "train.eval_every",
    "train.eval_episodes",
    "train.final_eval_episodes",
    "train.log_every",
    "train.image_clip",
    "train.image_every_secs",
    "train.image_every",
    "train.checkpoint_every",
    "train.keep_checkpoints",
    "train.max_nonfinite_updates",
];

fn flatten(
    v: &serde_json::Value,
    path: &str,
    out: &mut std::collections::BTreeMap<String, serde_json::Value>,
) {
    match v {
        serde_json::Value::Object(o) if !o.is_empty() => {
            for (k, x) in o {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                flatten(x, &p, out);
            }
        }
        _ => {
            out.insert(path.to_string(), v.clone());
        }
    }
}

/// The first key (dotted path, in sorted order) whose value differs between `a` and `b`, with
/// both values as JSON text (`absent` where a side lacks it).
pub fn first_difference(
    a: &serde_json::Value,
    b: &serde_json::Value,
) -> Option<(String, String, String)> {
    let (mut fa, mut fb) = (
        std::collections::BTreeMap::new(),
        std::collections::BTreeMap::new(),
    );
    flatten(a, "", &mut fa);
    flatten(b, "", &mut fb);
    let show =
        |v: Option<&serde_json::Value>| v.map(|x| x.to_string()).unwrap_or_else(|| "absent".into());
    let keys: std::collections::BTreeSet<String> = fa.keys().chain(fb.keys()).cloned().collect();
    let key = keys.into_iter().find(|k| fa.get(k) != fb.get(k))?;
    let (was, now) = (show(fa.get(&key)), show(fb.get(&key)));
    Some((key, was, now))
}

/// The first key outside [`RESUMABLE_KEYS`] that differs between `saved` and `now`.
pub fn non_schedule_change(saved: &Config, now: &Config) -> Option<(String, String, String)> {
    let mut a = serde_json::to_value(saved).ok()?;
    let mut b = serde_json::to_value(now).ok()?;
    for key in RESUMABLE_KEYS {
        let (section, field) = key.split_once('.')?;
        for v in [&mut a, &mut b] {
            if let Some(o) = v.get_mut(section).and_then(|s| s.as_object_mut()) {
                o.remove(field);
            }
        }
    }
    first_difference(&a, &b)
}

/// Recursive merge of `overlay` into `base`; keys absent from `base` are errors naming the path.
/// `wm.loss.scales.o` etc. (the paper's subscripts) as the names the configuration uses.
fn legacy_key(key: &str) -> String {
    if let Some(term) = key.strip_prefix("wm.loss.scales.") {
        if let Some((_, name)) = crate::losses::TERM_ALIASES.iter().find(|(a, _)| *a == term) {
            return format!("wm.loss.scales.{name}");
        }
    }
    key.to_string()
}

fn merge_json(base: &mut serde_json::Value, overlay: serde_json::Value, path: &str) -> Result<()> {
    match (base, overlay) {
        (serde_json::Value::Object(b), serde_json::Value::Object(o)) => {
            for (k, v) in o {
                let k = match legacy_key(&format!("{path}.{k}")).rsplit_once('.') {
                    // A config file's `[wm.loss.scales] o = …`.
                    Some((_, name)) if path == "wm.loss.scales" => name.to_string(),
                    _ => k,
                };
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match b.get_mut(&k) {
                    Some(slot) if slot.is_object() => merge_json(slot, v, &p)?,
                    Some(slot) => *slot = v,
                    None => return Err(MawmError::Config(format!("unknown config key `{p}`"))),
                }
            }
            Ok(())
        }
        (b, o) => {
            *b = o;
            Ok(())
        }
    }
}

#[cfg(test)]
mod layering_tests {
    use super::*;

    #[test]
    fn the_papers_term_subscripts_still_name_the_loss_scales() {
        let base = Config::preset(Preset::Paper);
        let a = base.set("wm.loss.scales.o=0.25").unwrap();
        assert_eq!(a.wm.loss.scales.video, 0.25);
        let b = base
            .merge_toml("[wm.loss.scales]\nm = 0.75\ncont = 0.5\n")
            .unwrap();
        assert_eq!(
            (b.wm.loss.scales.motion, b.wm.loss.scales.cont),
            (0.75, 0.5)
        );
        // Old checkpoints' JSON.
        let mut v = serde_json::to_value(&base).unwrap();
        let scales = v["wm"]["loss"]["scales"].as_object_mut().unwrap();
        let video = scales.remove("video").unwrap();
        scales.insert("o".into(), video);
        assert_eq!(Config::from_json(v).unwrap(), base);
        // The names are the logs' names.
        let names: Vec<String> = serde_json::to_value(base.wm.loss.scales)
            .unwrap()
            .as_object()
            .unwrap()
            .keys()
            .cloned()
            .collect();
        assert_eq!(names, ["cont", "dyn", "motion", "rep", "reward", "video"]);
    }

    #[test]
    fn file_then_overrides_and_errors_name_the_key() {
        let c = Config::preset(Preset::Tiny);
        let c = c
            .merge_toml("[wm.loss]\namas = false\n[train]\nsteps = 123\n")
            .unwrap();
        assert!(!c.wm.loss.amas);
        assert_eq!(c.train.steps, 123);
        assert_eq!(c.wm.rssm.deter, 64, "untouched keys keep the preset");
        let c = c
            .set("wm.loss.amas_rule=above")
            .unwrap()
            .set("behavior.gamma=0.99")
            .unwrap();
        assert_eq!(c.wm.loss.amas_rule, AmasRule::Above);
        assert_eq!(c.behavior.gamma, 0.99);
        let e = c.set("wm.loss.amsa=false").unwrap_err().to_string();
        assert!(e.contains("wm.loss.amsa"), "{e}");
        let e = c.set("wm.loss.focal_alpha=2.0").unwrap_err().to_string();
        assert!(e.contains("focal_alpha"), "{e}");
        let e = c.set("train.steps=many").unwrap_err().to_string();
        assert!(e.contains("train.steps"), "{e}");
        let e = c.merge_toml("[wm]\nfoo = 1\n").unwrap_err().to_string();
        assert!(e.contains("wm.foo"), "{e}");
        assert!(c.set("wm").is_err());
        // The paper preset's schedule is [T]'s.
        let p = Config::preset(Preset::Paper);
        assert_eq!(
            (
                p.train.batch_size,
                p.train.batch_length,
                p.train.prefill,
                p.train.pretrain
            ),
            (16, 64, 2500, 100)
        );
        assert_eq!(p.train.updates_per_step, 1.0);
        assert_eq!(p.behavior.horizon, 15);
    }
}
