//! The trainer's saved state as typed records: its counters, the checkpointed trainer state,
//! and what resuming was asked to do and did.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::checkpoint::{segments, store};
use crate::env::space::ActionSpace;
use crate::rng::RngState;

/// Progress counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Counters {
    /// Agent steps (each may repeat the action several frames).
    pub env_steps: u64,
    /// Updates applied (a skipped non-finite update does not count).
    pub updates: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// Whether the pretraining updates on the prefill have run.
    pub pretrained: bool,
    /// Updates skipped because a loss or gradient was not finite.
    #[serde(default)]
    pub skipped_updates: u64,
}

/// Everything of the trainer a checkpoint holds besides tensors (the agent, the current frame,
/// the acting carry, bulk env/masker data): one record, written whole as the manifest's
/// `extra` and read back whole on resume. Field names are those of earlier checkpoints, which
/// keep resuming.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainerState {
    /// Progress counters. Checkpoints written before this record held them have none here
    /// (their manifest's `counters` have them).
    #[serde(default)]
    pub counters: Option<Counters>,
    /// The four random streams: acting, batch sampling, episode seeds, evaluation.
    pub policy_rng: RngState,
    pub train_rng: RngState,
    pub env_rng: RngState,
    pub eval_rng: RngState,
    /// Updates owed by the update schedule ([`crate::trainer::schedule::UpdateSchedule`]).
    pub debt: f64,
    /// The episode in progress: whether the next step is its first, its return and length.
    pub first: bool,
    pub ep_return: f64,
    pub ep_len: u64,
    /// Returns of the last (up to) 10 training episodes.
    pub recent_returns: Vec<f64>,
    /// The environment's and masker's snapshots (their bulk arrays are tensors), when they
    /// support one; without both, a resume starts a new episode.
    pub env: Option<serde_json::Value>,
    pub masker: Option<serde_json::Value>,
    /// The environment's protocol and action space, which a resumed run's must equal.
    pub env_protocol: serde_json::Value,
    pub action_space: ActionSpace,
    /// Whether `trainer/carry/*` tensors hold the acting carry.
    pub has_carry: bool,
    /// Non-finite updates in a row at the time of the checkpoint.
    #[serde(default)]
    pub nonfinite_streak: u32,
}

/// How [`Trainer::resume_with_options`](crate::trainer::Trainer::resume_with_options) treats
/// damage.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ResumeOptions {
    /// Go on without a damaged replay segment's steps (they are listed in the report) instead
    /// of stopping.
    pub allow_replay_loss: bool,
}

/// What a resume found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ResumeReport {
    /// The checkpoint directory the run continued from.
    pub dir: PathBuf,
    /// Its agent step.
    pub step: u64,
    /// Newer checkpoints passed over because they did not read or verify, newest first.
    pub skipped: Vec<store::Skipped>,
    /// Agent steps of training lost by falling back (the newest skipped checkpoint's step
    /// minus the one used).
    pub steps_lost: u64,
    /// Damaged replay segments left out (only with [`ResumeOptions::allow_replay_loss`]).
    pub replay_lost: Vec<segments::Lost>,
    /// Whether the checkpoint carried checksums (`false`: written before them, unverified).
    pub verified: bool,
}
