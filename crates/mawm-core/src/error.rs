//! The core's error type, grouped by concern.

use std::path::PathBuf;

/// Every fallible operation of `mawm-core` returns this error.
#[derive(Debug, thiserror::Error)]
pub enum MawmError {
    /// A configuration value or device string is invalid; the message names the key.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// An environment misbehaved or was asked for something it cannot do.
    #[error("environment error: {0}")]
    Env(String),
    /// A checkpoint could not be written or read back.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The checkpoint directory or file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// A checkpoint file is not what was written (its checksum differs, it is truncated or
    /// missing): `holds` says what it held.
    #[error("damaged checkpoint file {path} ({holds}): {reason}")]
    Damaged {
        /// The damaged file.
        path: PathBuf,
        /// What it held (for the message).
        holds: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A recorded dataset is missing, partial, of another format version or does not fit
    /// what it is used for.
    #[error("dataset {path}: {reason}")]
    Dataset {
        /// The dataset directory or file.
        path: PathBuf,
        /// What is wrong, and what to do.
        reason: String,
    },
    /// A tensor had an unexpected shape or dtype where user data enters.
    #[error("shape mismatch: {0}")]
    Shape(String),
    /// A loss or gradient became NaN or infinite; the step that produced it was not applied.
    #[error("non-finite training: {0}")]
    NonFinite(String),
    /// Statistics asked of scores that cannot give them (no runs, a non-finite score).
    #[error("statistics: {0}")]
    Stats(String),
    /// An error raised inside libtorch.
    #[error(transparent)]
    Torch(#[from] tch::TchError),
    /// File-system errors.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// JSON (manifests, configs) that could not be (de)serialised.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
}

impl MawmError {
    /// Whether continuing the run from a checkpoint can get past this error: an environment or
    /// I/O failure (a crashed simulator, a full disk) can; a configuration, shape, checkpoint or
    /// non-finite error would only repeat.
    pub fn is_resumable(&self) -> bool {
        matches!(self, MawmError::Env(_) | MawmError::Io(_))
    }
}

/// Shorthand used throughout the crate.
pub type Result<T, E = MawmError> = std::result::Result<T, E>;
