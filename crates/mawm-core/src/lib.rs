//! # mawm-core
//!
//! MAWM, the Motion-Aware World Model (DreamerV3 with a CBAM encoder, next-frame video
//! prediction, a motion predictor trained with focal loss on GMM motion masks, AMAS and loss
//! harmonizers), on `tch` tensors. This crate has no Python dependency: any Rust program can
//! embed it with its own environment (`use mawm_core::prelude::*`; [`tch`] is re-exported so
//! the versions cannot mismatch).
//!
//! ## The pieces, in the order data flows
//! (The network modules are internal; their configuration is public in [`config`].)
//! - [`env`](mod@env): the [`Env`] trait (64×64×3 u8 frames, [`Action`]s, [`ActionSpace`]) and
//!   [`motion`]: per-pixel motion masks (a Rust MOG2 port, [`motion::Mog2`]);
//! - [`replay`]: the step ring buffer and sequence sampling;
//! - the [`world_model`] (`encoder` with CBAM → `rssm`, the latent dynamics → `decoder`s for
//!   the next frame and the motion mask, and the reward and continue heads), with its
//!   [`losses`] (harmonized, eq. 2) and [`optim`]iser;
//! - behaviour learning in imagination (actor, critic, λ-returns, [`twohot`] values);
//! - [`agent`]: world model + behaviour, one update and one acting step;
//! - [`trainer`]: Algorithm 1 — collect, store, update, evaluate, log through a
//!   [`recorder::Recorder`], [`checkpoint`] and resume exactly; [`builder`] is its embedding API;
//! - [`policy`]: a trained agent's acting part, for deployment without the training stack;
//! - [`config`] (every Table 8 value, validated), [`protocol`] (Atari 100k, DMC), [`stats`]
//!   (bootstrap intervals for studies), [`error`].
//!
//! ```
//! use mawm_core::prelude::*;
//! use mawm_core::synthetic::{DotEnv, DotKind};
//!
//! let mut cfg = Config::preset(Preset::Tiny);
//! cfg.train.steps = 30; // CI size; the demo runs 5,000
//! cfg.train.prefill = 20;
//! cfg.train.batch_size = 2;
//! cfg.train.batch_length = 8;
//! cfg.train.eval_episodes = 1;
//! let dir = tempfile::tempdir().unwrap();
//! let mut t = Trainer::builder(cfg, |seed| Ok(Box::new(DotEnv::new(DotKind::Dot, seed)) as Box<dyn Env>)).build()?;
//! let summary = t.run_with(RunOptions { checkpoint_dir: Some(&dir.path().join("checkpoint")), ..Default::default() })?;
//! println!("agent return {:?}", summary.final_eval.map(|e| e.mean));
//! let mut policy = Policy::load(&dir.path().join("checkpoint"), tch::Device::Cpu)?;
//! let action = policy.act(&vec![0u8; 64 * 64 * 3])?;
//! # let _ = action;
//! # Ok::<(), mawm_core::MawmError>(())
//! ```

pub(crate) mod acting;
pub(crate) mod actor;
pub mod agent;
pub(crate) mod batch;
pub(crate) mod behavior;
pub mod builder;
pub(crate) mod cbam;
pub mod checkpoint;
pub mod config;
pub(crate) mod critic;
pub(crate) mod decoder;
pub mod device;
pub(crate) mod dist;
pub(crate) mod encoder;
pub mod env;
pub mod error;
pub mod evaluation;
pub(crate) mod finite;
pub(crate) mod fused;
pub(crate) mod harmonizer;
pub(crate) mod heads;
pub mod images;
pub(crate) mod inference;
pub(crate) mod layers;
pub mod losses;
pub mod metrics;
pub mod motion;
pub mod optim;
pub mod policy;
pub mod protocol;
pub(crate) mod readback;
pub mod recorder;
pub mod replay;
pub(crate) mod returns;
pub mod rng;
pub(crate) mod rssm;
pub mod runtime;
pub mod schedule;
pub mod scores;
pub mod space;
pub(crate) mod split_linear;
pub mod stats;
pub mod synthetic;
pub(crate) mod train_config;
pub mod trainer;
pub(crate) mod two_cores;
pub mod twohot;
pub(crate) mod validate;
pub mod world_model;

pub use tch;

pub use agent::Agent;
pub use builder::{RunOptions, TrainerBuilder};
pub use config::{Config, Mode, Preset, WorldModelConfig};
pub use device::DeviceSpec;
pub use env::{Action, Env, Step};
pub use error::{MawmError, Result};
pub use protocol::{Protocol, Suite};
pub use space::ActionSpace;
pub use trainer::{TrainConfig, Trainer};
pub use world_model::{Batch, WorldModel};

/// Unstable building blocks that this repository's own benchmarks and diagnostics
/// (`examples/`, `benches/`) reach into. Not part of the API: no semver promise.
#[doc(hidden)]
pub mod internals {
    pub use crate::encoder::Encoder;
    pub use crate::fused::cpu_supported as fused_norm_supported;
    pub use crate::fused::{cbam_gate, conv_mid, deconv_mid, deconv_out};
    pub use crate::layers::{channels_last, Norm};
}

/// What an embedder needs: `use mawm_core::prelude::*`.
pub mod prelude {
    pub use crate::builder::{RunOptions, TrainerBuilder};
    pub use crate::config::{Config, Mode, Preset};
    pub use crate::env::{Action, Env, Step};
    pub use crate::error::{MawmError, Result};
    pub use crate::motion::{Mog2, MotionMasker};
    pub use crate::policy::Policy;
    pub use crate::recorder::{MemoryRecorder, NullRecorder, Recorder};
    pub use crate::space::ActionSpace;
    pub use crate::trainer::{EvalStats, Summary, Trainer};
    pub use tch;
}
