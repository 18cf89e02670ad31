#![deny(missing_docs)]
//! # mawm-core
//!
//! MAWM, the Motion-Aware World Model (DreamerV3 with a CBAM encoder, next-frame video
//! prediction, a motion predictor trained with focal loss on GMM motion masks, AMAS and loss
//! harmonizers), on `tch` tensors. This crate has no Python dependency: any Rust program can
//! embed it with its own environment (`use mawm_core::prelude::*`; [`tch`] is re-exported so
//! the versions cannot mismatch).
//!
//! ## The pieces, in the order data flows
//! - [`env`](mod@env): the [`Env`](env::Env) trait (64×64×3 u8 frames, actions, an action
//!   space), the benchmark protocols, the synthetic tasks and per-pixel motion masks
//!   ([`env::motion::Mog2`], a Rust MOG2 port);
//! - the replay: a step ring buffer and sequence sampling; [`data`]: recorded datasets of
//!   whole episodes, for offline training;
//! - the [`world_model`] (encoder with CBAM → RSSM, the latent dynamics → decoders for the next
//!   frame and the motion mask, and the reward and continue heads), with its harmonized loss
//!   (eq. 2) and AdamW;
//! - behaviour learning in imagination (actor, critic, λ-returns, two-hot values);
//! - [`agent`]: world model + behaviour, one update and one acting step, and the deployable
//!   [`agent::policy::Policy`];
//! - [`trainer`]: Algorithm 1 — collect, store, update, evaluate, log through a
//!   [`trainer::recorder::Recorder`], [`checkpoint`] and resume exactly; [`trainer::builder`]
//!   is its embedding API;
//! - [`config`] (every Table 8 value, validated; every part's config is public there),
//!   [`runtime`] (devices, threads), [`stats`] (bootstrap intervals for studies),
//!   [`MawmError`].
//!
//! The networks, losses, optimiser, replay and random streams are internal: they are reached
//! through [`agent::Agent`], [`world_model::WorldModel`] and [`agent::policy::Policy`], so they
//! can change without breaking an embedder.
//!
//! ```
//! use mawm_core::prelude::*;
//! use mawm_core::env::synthetic::{DotEnv, DotKind};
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

pub mod agent;
pub(crate) mod behavior;
pub mod checkpoint;
pub mod config;
pub mod data;
pub mod env;
pub(crate) mod error;
pub(crate) mod nn;
pub(crate) mod optim;
pub(crate) mod replay;
pub(crate) mod rng;
pub mod runtime;
pub mod stats;
pub mod trainer;
pub mod world_model;

pub use error::{MawmError, Result};
pub use tch;

/// Unstable building blocks that this repository's own binary, benchmarks, tests and
/// diagnostics reach into. Not part of the API: no semver promise.
#[doc(hidden)]
pub mod internals {
    pub use crate::checkpoint::checksum::{seal, SEAL_BLANK};
    pub use crate::checkpoint::segments::read as read_segments;
    pub use crate::nn::layers::{channels_last, Norm};
    pub use crate::nn::twohot::TwoHot;
    pub use crate::optim::AdamW;
    pub use crate::replay::{Replay, Transition};
    pub use crate::rng::{with_hashed_noise, with_init_seed, Rng};
    pub use crate::world_model::encoder::Encoder;
}

/// What an embedder needs: `use mawm_core::prelude::*`.
pub mod prelude {
    pub use crate::agent::policy::Policy;
    pub use crate::config::{Config, Mode, Preset};
    pub use crate::env::motion::{Mog2, MotionMasker};
    pub use crate::env::space::ActionSpace;
    pub use crate::env::{Action, Env, Step};
    pub use crate::error::{MawmError, Result};
    pub use crate::trainer::builder::{RunOptions, TrainerBuilder};
    pub use crate::trainer::evaluation::EvalStats;
    pub use crate::trainer::recorder::{MemoryRecorder, NullRecorder, Recorder};
    pub use crate::trainer::{Summary, Trainer};
    pub use tch;
}
