//! Configuration: every number of the paper's Table 8 is a named field with that default, every
//! ablation of §4.3 / App. F is a switch, and presets are documented overrides of `paper`.
//!
//! Each part's config lives beside the code it configures
//! ([`WorldModelConfig`], [`BehaviorConfig`], [`TrainConfig`], …); this module assembles them into one tree, with the
//! presets ([`Preset`]), the modes ([`Mode`]), layering (a preset, then a file, then
//! `key=value` overrides) and validation. `Default` of every struct is the paper's value.

mod layering;
mod mode;
mod preset;
pub(crate) mod validate;

#[cfg(test)]
mod layering_tests;
#[cfg(test)]
mod tests;

use serde::{Deserialize, Serialize};

pub use crate::behavior::BehaviorConfig;
pub use crate::trainer::config::{EvalConfig, TrainConfig};
pub use crate::world_model::config::WorldModelConfig;

pub use layering::{first_difference, non_schedule_change, Layers, RESUMABLE_KEYS};

// Every part's config, each defined beside the code it configures: this is their public path.
pub use crate::behavior::{ActorConfig, ActorGradient, CriticConfig, ReturnNormConfig};
pub use crate::nn::twohot::TwoHotConfig;
pub use crate::optim::OptimConfig;
pub use crate::replay::ReplayConfig;
pub use crate::world_model::cbam::GateInit;
pub use crate::world_model::config::{HarmonizerSet, LossConfig, VideoTarget};
pub use crate::world_model::decoder::DecoderConfig;
pub use crate::world_model::encoder::EncoderConfig;
pub use crate::world_model::heads::HeadConfig;
pub use crate::world_model::losses::AmasRule;
pub use crate::world_model::rssm::RssmConfig;
pub use mode::Mode;
pub use preset::Preset;

/// Everything a run needs: the world model, behaviour learning and the training schedule.
/// Layering for users: a preset, then a file, then `key=value` overrides ([`Config::set`]).
/// `Config::default()` is the `paper` preset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// The world model.
    pub wm: WorldModelConfig,
    /// Behaviour learning (actor, critic, imagination).
    pub behavior: BehaviorConfig,
    /// The training schedule, replay, evaluation and logging.
    pub train: TrainConfig,
    /// Where evaluations run.
    pub eval: EvalConfig,
}
