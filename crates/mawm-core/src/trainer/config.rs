//! The training schedule's configuration (`[train]`): budget, replay ratio, batch, evaluation,
//! logging and checkpoint intervals (Table 8 and \[T\]'s Atari 100k schedule).

use serde::{Deserialize, Serialize};

use crate::error::{MawmError, Result};
use crate::replay::ReplayConfig;

/// The training schedule. `Default` is \[T\]'s Atari 100k schedule with MAWM's one update per
/// agent step (Table 8).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Agent-step budget, prefill included (Atari 100k: 100,000).
    pub steps: u64,
    /// Batch size B (16, Table 8) and sequence length T (64, Table 8).
    pub batch_size: i64,
    /// Steps per training sequence.
    pub batch_length: i64,
    /// Updates per agent step (Table 8: 1); fractions accumulate.
    pub updates_per_step: f64,
    /// Random-policy steps before training (2500) and updates right after them (100).
    pub prefill: u64,
    /// Updates on the prefill before collection goes on.
    pub pretrain: u64,
    /// The replay buffer.
    pub replay: ReplayConfig,
    /// Evaluate every this many agent steps (0: only at the end), with this many episodes.
    pub eval_every: u64,
    /// Episodes of each periodic evaluation.
    pub eval_episodes: usize,
    /// Episodes of the evaluation at the end of training (0: `eval_episodes`); the suite
    /// protocols set it (Atari 100k: 100, DMC: 10; see [`crate::env::protocol`]).
    pub final_eval_episodes: usize,
    /// Metrics every this many agent steps.
    pub log_every: u64,
    /// Images (see `crate::trainer::images`): clips of this many consecutive agent steps (0: no
    /// images), one from the first step, one at the first update, then one at least every
    /// `image_every_secs` seconds and every `image_every` updates (0: no such trigger).
    pub image_clip: u64,
    /// Seconds between logged image clips (at least one per interval).
    pub image_every_secs: f64,
    /// Updates between logged image clips.
    pub image_every: u64,
    /// Checkpoint every this many agent steps (0: only at the end).
    pub checkpoint_every: u64,
    /// Store the replay buffer in checkpoints (needed for an exact resume).
    pub save_replay: bool,
    /// Complete checkpoints kept in the run's `checkpoint/` directory (the newest K; ≥ 1).
    pub keep_checkpoints: usize,
    /// A non-finite loss or gradient skips its update; this many in a row stop the run (≥ 1).
    pub max_nonfinite_updates: u32,
    /// Seeds parameter initialisation, the policy, replay sampling and environment resets.
    pub seed: u64,
    /// Train the actor-critic in imagination after each world-model step; `false` trains the
    /// world model alone (offline world-model studies; online the actor then stays as
    /// initialised).
    pub behavior: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            steps: 100_000,
            batch_size: 16,
            batch_length: 64,
            updates_per_step: 1.0,
            prefill: 2500,
            pretrain: 100,
            replay: ReplayConfig::default(),
            eval_every: 10_000,
            eval_episodes: 10,
            final_eval_episodes: 0,
            log_every: 1000,
            image_clip: 8,
            image_every_secs: 60.0,
            image_every: 1000,
            checkpoint_every: 10_000,
            save_replay: true,
            keep_checkpoints: 3,
            max_nonfinite_updates: 10,
            seed: 0,
            behavior: true,
        }
    }
}

impl TrainConfig {
    /// Episodes of the final evaluation: `final_eval_episodes`, or `eval_episodes` when 0.
    pub fn final_evaluation_episodes(&self) -> usize {
        if self.final_eval_episodes > 0 {
            self.final_eval_episodes
        } else {
            self.eval_episodes
        }
    }

    /// Checks the schedule's values; the message names the key.
    pub fn validate(&self) -> Result<()> {
        let bad = |k: &str, why: &str| Err(MawmError::Config(format!("train.{k}: {why}")));
        if self.batch_size < 1 || self.batch_length < 2 {
            return bad(
                "batch_size/batch_length",
                "need batch_size ≥ 1 and batch_length ≥ 2",
            );
        }
        if !(self.updates_per_step >= 0.0 && self.updates_per_step.is_finite()) {
            return bad("updates_per_step", "must be a finite number ≥ 0");
        }
        if self.replay.capacity < 2 {
            return bad("replay.capacity", "must be at least 2");
        }
        if self.keep_checkpoints < 1 {
            return bad("keep_checkpoints", "must be at least 1");
        }
        if !(self.image_every_secs >= 0.0 && self.image_every_secs.is_finite()) {
            return bad(
                "image_every_secs",
                "must be a finite number ≥ 0 (0: no time trigger)",
            );
        }
        if self.max_nonfinite_updates < 1 {
            return bad("max_nonfinite_updates", "must be at least 1");
        }
        Ok(())
    }
}

/// Where evaluations run (`[eval]`).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// The evaluation environment: empty for the training environment, `@SHIFT` for the
    /// training environment under a visual shift (`@color_hard`), or another environment id
    /// with the same frames and actions. The binary builds it from the id; an embedder passes
    /// its own with `Trainer::with_eval_env`.
    pub env: String,
    /// Visual shifts (names, `mawm envs`) under which the trained agent is evaluated after the
    /// final evaluation: clean and under each, on the same episodes (`final_eval_episodes`
    /// each, the evaluation seed); the returns go to the run's `summary.json` (`shifts`).
    pub shifts: Vec<String>,
}

/// `id`'s shift, if it has one, exists and fits its environment; the error names `key`.
fn check_shift(key: &str, id: &str) -> Result<()> {
    match crate::env::shift::Shift::split(id) {
        Ok(_) => Ok(()),
        Err(MawmError::Env(m)) => Err(MawmError::Config(format!("{key}: {m}"))),
        Err(other) => Err(MawmError::Config(format!("{key}: {other}"))),
    }
}

impl EvalConfig {
    /// The ids `shifts` evaluates on: the evaluation environment under each shift.
    pub fn shifted_ids(&self, train_id: &str) -> Result<Vec<String>> {
        if self.shifts.is_empty() {
            return Ok(Vec::new());
        }
        let base = self.env_id(train_id)?;
        if base.contains('@') {
            return Err(MawmError::Config(format!(
                "eval.shifts: the evaluation environment `{base}` is shifted already; evaluate it clean to compare shifts"
            )));
        }
        self.shifts
            .iter()
            .map(|s| {
                let id = format!("{base}@{}", s.trim_start_matches('@'));
                check_shift("eval.shifts", &id)?;
                Ok(id)
            })
            .collect()
    }

    /// The evaluation environment's id for a run training on `train_id`.
    pub fn env_id(&self, train_id: &str) -> Result<String> {
        let e = self.env.trim();
        if e.is_empty() {
            return Ok(train_id.to_string());
        }
        if let Some(shift) = e.strip_prefix('@') {
            if train_id.contains('@') {
                return Err(MawmError::Config(format!(
                    "eval.env `{e}`: the training environment `{train_id}` has a shift already; name the evaluation environment in full"
                )));
            }
            let id = format!("{train_id}@{shift}");
            check_shift("eval.env", &id)?;
            return Ok(id);
        }
        check_shift("eval.env", e)?;
        Ok(e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::EvalConfig;

    #[test]
    fn the_evaluation_environment_is_the_training_one_a_shift_of_it_or_another() {
        let e = |s: &str| EvalConfig {
            env: s.into(),
            shifts: Vec::new(),
        };
        assert_eq!(e("").env_id("dot").unwrap(), "dot");
        assert_eq!(e("@palette").env_id("dot").unwrap(), "dot@palette");
        assert_eq!(
            e("dot-texture@moving_bg").env_id("dot").unwrap(),
            "dot-texture@moving_bg"
        );
        let err = e("@sepia").env_id("dot").unwrap_err().to_string();
        assert!(err.contains("eval.env") && err.contains("sepia"), "{err}");
        let err = e("@palette")
            .env_id("dot@moving_bg")
            .unwrap_err()
            .to_string();
        assert!(err.contains("has a shift already"), "{err}");
        let err = e("@moving_bg")
            .env_id("atari:pong")
            .unwrap_err()
            .to_string();
        assert!(err.contains("does not apply"), "{err}");
        let shifts = |env: &str, s: &[&str]| EvalConfig {
            env: env.into(),
            shifts: s.iter().map(|x| x.to_string()).collect(),
        };
        assert_eq!(
            shifts("", &["palette", "moving_bg"])
                .shifted_ids("dot")
                .unwrap(),
            ["dot@palette", "dot@moving_bg"]
        );
        assert!(shifts("", &[]).shifted_ids("dot").unwrap().is_empty());
        let err = shifts("@palette", &["moving_bg"])
            .shifted_ids("dot")
            .unwrap_err();
        assert!(err.to_string().contains("shifted already"), "{err}");
        let err = shifts("", &["moving_bg"])
            .shifted_ids("atari:pong")
            .unwrap_err();
        assert!(err.to_string().contains("eval.shifts"), "{err}");
    }
}
