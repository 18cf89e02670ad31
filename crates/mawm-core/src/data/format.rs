//! The on-disk format of a dataset: its manifest and the header of what recorded it.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::env::space::ActionSpace;
use crate::error::MawmError;

/// The `format` field of every dataset manifest.
pub const FORMAT: &str = "mawm-dataset";
/// The version of the on-disk layout this build reads and writes.
pub const VERSION: u32 = 1;
/// The manifest's file name.
pub const MANIFEST: &str = "manifest.json";
/// The episode files' directory.
pub const EPISODES_DIR: &str = "episodes";

/// What `manifest.json` records.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// The layout's version ([`VERSION`] when written by this build).
    pub version: u32,
    /// What recorded it and how.
    #[serde(flatten)]
    pub header: Header,
    /// Agent steps recorded (environment steps; an episode of k steps stores k + 1 rows).
    pub steps: u64,
    /// Whole episodes recorded.
    pub episodes: u64,
    /// Whether the recording reached its target; `false` after an interruption.
    pub complete: bool,
    /// The episode files, in order.
    pub files: Vec<EpisodeFile>,
}

/// One file of whole episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeFile {
    /// Path relative to the dataset directory.
    pub file: String,
    /// The index of its first episode in the dataset.
    pub first_episode: u64,
    /// Each episode's return (sum of rewards).
    pub returns: Vec<f64>,
    /// Each episode's length in agent steps.
    pub lengths: Vec<u64>,
    /// Rows it holds (the lengths plus one per episode).
    pub rows: u64,
    /// Its CRC-32C when written.
    pub crc32c: String,
}

/// What recorded a dataset and what it was asked for; a continued recording must match it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// The environment id (`mawm envs`).
    pub env: String,
    /// The environment's own description of itself and its protocol ([`crate::env::Env::protocol`]).
    pub protocol: serde_json::Value,
    /// Its action space.
    pub action_space: ActionSpace,
    /// The motion masker and its settings ([`crate::env::motion::MotionMasker::describe`]).
    pub masker: serde_json::Value,
    /// The seed of the episodes' environment seeds and the policy's draws.
    pub seed: u64,
    /// `random`, or the run directory whose agent acted.
    pub policy: String,
    /// The agent steps asked for: recording stops after the episode that reaches them.
    pub target_steps: u64,
    /// At most this many episodes, if set.
    pub episodes_max: Option<u64>,
    /// The mawm version that recorded it.
    pub mawm_version: String,
}

/// A dataset error naming the directory or file it concerns.
pub(crate) fn data_err(path: &Path, reason: impl Into<String>) -> MawmError {
    MawmError::Dataset {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}
