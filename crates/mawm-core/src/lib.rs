//! # mawm-core
//!
//! MAWM, the Motion-Aware World Model (DreamerV3 with a CBAM encoder, next-frame video
//! prediction, a motion predictor trained with focal loss on GMM motion masks, AMAS and loss
//! harmonizers), on `tch` tensors. This crate has no Python dependency: any Rust program can
//! embed it with its own environment.
//!
//! Building blocks in this version:
//! - [`twohot`]: symlog / symexp and the 255-bin two-hot distribution (reward head, critic);
//! - [`dist`]: one-hot categoricals with unimix and straight-through samples (latents, discrete
//!   actor), the bounded Normal of the continuous actor, the Bernoulli continue head;
//! - [`returns`]: λ-returns and the percentile return normaliser;
//! - [`optim`]: AdamW with global-norm clipping and a savable state;
//! - [`device`]: CUDA-when-available device selection;
//! - [`checkpoint`]: atomic safetensors + JSON checkpoints.
//!
//! ```
//! use mawm_core::twohot::{symlog, TwoHot, TwoHotConfig};
//! use tch::{Device, Tensor};
//!
//! let th = TwoHot::new(TwoHotConfig::default(), Device::Cpu);
//! let target = th.encode(&Tensor::from_slice(&[1.0f32]));
//! assert_eq!(target.size(), vec![1, 255]);
//! assert!((symlog(&Tensor::from_slice(&[1.0f32])).double_value(&[0]) - 2f64.ln()).abs() < 1e-6);
//! ```

pub mod acting;
pub mod actor;
pub mod agent;
pub mod behavior;
pub mod cbam;
pub mod checkpoint;
pub mod config;
pub mod critic;
pub mod decoder;
pub mod device;
pub mod dist;
pub mod encoder;
pub mod env;
pub mod error;
pub mod finite;
pub mod fused;
pub mod harmonizer;
pub mod heads;
pub mod layers;
pub mod losses;
pub mod motion;
pub mod optim;
pub mod policy;
pub mod protocol;
pub mod readback;
pub mod recorder;
pub mod replay;
pub mod returns;
pub mod rng;
pub mod rssm;
pub mod runtime;
pub mod scores;
pub mod space;
pub mod stats;
pub mod synthetic;
pub mod trainer;
pub mod twohot;
pub mod validate;
pub mod world_model;

pub use agent::Agent;
pub use config::{Config, Preset, WorldModelConfig};
pub use device::DeviceSpec;
pub use env::{Action, Env, Step};
pub use error::{MawmError, Result};
pub use protocol::{Protocol, Suite};
pub use space::ActionSpace;
pub use trainer::{TrainConfig, Trainer};
pub use world_model::{Batch, WorldModel};
