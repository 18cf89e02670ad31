//! Offline training: a recorded dataset ([`crate::data`]) instead of an environment. The same
//! updates (the world model, and the actor-critic in imagination unless `train.behavior` is
//! off), records, images, checkpoints and exact resume as [`super::Trainer`], on a clock of
//! updates: `train.log_every`, `image_every`, `eval_every` and `checkpoint_every` count updates
//! here, and so do the logs' steps and the checkpoints' names.
//!
//! ```
//! use mawm_core::prelude::*;
//! use mawm_core::data::{record, Actor, Dataset, DatasetWriter, Header};
//! use mawm_core::env::synthetic::{DotEnv, DotKind};
//! use mawm_core::trainer::OfflineTrainer;
//!
//! let dir = tempfile::tempdir().unwrap();
//! // A dataset of 100 random-policy steps (any `Env` and masker will do).
//! let (mut env, mut masker) = (DotEnv::new(DotKind::Dot, 0), Mog2::new(Default::default()));
//! let header = Header {
//!     env: "dot".into(), protocol: env.protocol(), action_space: env.action_space(),
//!     masker: masker.describe(), seed: 0, policy: "random".into(), target_steps: 100,
//!     episodes_max: None, mawm_version: "0.1.0".into(),
//! };
//! let mut w = DatasetWriter::create_or_continue(&dir.path().join("data"), header)?;
//! record(&mut env, &mut masker, &Actor::Random, &mut w, &|| false, &mut |_| {})?;
//! w.finish()?;
//!
//! // The world model alone, for a few updates, checkpointed at the end.
//! let dataset = Dataset::open(&dir.path().join("data"))?;
//! let mut cfg = Config::preset(Preset::Tiny);
//! (cfg.train.batch_size, cfg.train.batch_length, cfg.train.behavior) = (2, 8, false);
//! let mut t = OfflineTrainer::new(cfg, &dataset, tch::Device::Cpu)?;
//! let ck = dir.path().join("checkpoint");
//! let summary = t.run(3, &mut NullRecorder, Some(&ck), &|| false, &mut |_| {})?;
//! assert_eq!(summary.counters.updates, 3);
//! # Ok::<(), mawm_core::MawmError>(())
//! ```

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use tch::Device;

use super::evaluation::{evaluate_agent, EvalStats};
use super::images;
use super::metrics::{self, BehaviorRecord, StatsRecord, WorldModelRecord};
use super::recorder::Recorder;
use super::state::Counters;
use super::Summary;
use crate::agent::{Agent, UpdateReport};
use crate::checkpoint::{self, Manifest};
use crate::config::Config;
use crate::data::Dataset;
use crate::env::space::ActionSpace;
use crate::env::Env;
use crate::error::{MawmError, Result};
use crate::replay::Replay;
use crate::rng::{Rng, RngState};

/// The `kind` an offline checkpoint's trainer state records.
pub const OFFLINE_KIND: &str = "offline";

/// Which dataset a run trains on: a resume must find the same one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetRef {
    /// Where it was.
    pub dir: PathBuf,
    /// Its environment id, steps and episodes.
    pub env: String,
    /// Agent steps it holds.
    pub steps: u64,
    /// Episodes it holds.
    pub episodes: u64,
    /// Its episode files' checksums.
    pub files: Vec<String>,
}

impl DatasetRef {
    fn of(d: &Dataset) -> Self {
        let m = d.manifest();
        Self {
            dir: d.dir().to_path_buf(),
            env: m.header.env.clone(),
            steps: m.steps,
            episodes: m.episodes,
            files: m.files.iter().map(|f| f.crc32c.clone()).collect(),
        }
    }
}

/// What an offline checkpoint records besides the agent's tensors.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct OfflineState {
    /// Always [`OFFLINE_KIND`].
    pub kind: String,
    /// The dataset trained on.
    pub dataset: DatasetRef,
    /// Updates applied and skipped.
    pub counters: Counters,
    /// The batch-sampling stream.
    pub train_rng: RngState,
    /// The evaluation stream.
    pub eval_rng: RngState,
    /// The action space of the agent (the dataset's).
    pub action_space: ActionSpace,
    /// Non-finite updates in a row at the time of the checkpoint.
    pub nonfinite_streak: u32,
}

/// How far an offline run is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OfflineProgress {
    /// Updates applied and the budget.
    pub updates: u64,
    /// The budget of updates.
    pub total_updates: u64,
    /// Updates per second since the run (or resumed leg) started.
    pub updates_per_sec: f64,
}

/// Trains an agent from a dataset.
pub struct OfflineTrainer {
    cfg: Config,
    agent: Agent,
    replay: Replay,
    dataset: DatasetRef,
    counters: Counters,
    train_rng: Rng,
    eval_rng: Rng,
    eval_env: Option<Box<dyn Env>>,
    last_update: Option<UpdateReport>,
    nonfinite_streak: u32,
    saved_at: Option<(PathBuf, u64)>,
}

impl OfflineTrainer {
    /// A fresh run on `dataset`: the agent from `cfg.train.seed`, the replay holding the whole
    /// dataset.
    pub fn new(cfg: Config, dataset: &Dataset, device: Device) -> Result<Self> {
        cfg.validate()?;
        if cfg.wm.image_size != crate::env::FRAME_SIDE as i64 || cfg.wm.image_channels != 3 {
            return Err(crate::data::data_err(
                dataset.dir(),
                format!(
                    "holds 64×64×3 frames; the model takes wm.image_size = {} and wm.image_channels = {}",
                    cfg.wm.image_size, cfg.wm.image_channels
                ),
            ));
        }
        let space = dataset.manifest().header.action_space.clone();
        let agent = Agent::new(&cfg, &space, device, cfg.train.seed)?;
        let replay = dataset.to_replay()?;
        if (replay.len() as i64) < cfg.train.batch_length {
            return Err(crate::data::data_err(
                dataset.dir(),
                format!(
                    "holds {} rows, fewer than a training sequence (train.batch_length = {})",
                    replay.len(),
                    cfg.train.batch_length
                ),
            ));
        }
        let root = Rng::new(cfg.train.seed);
        Ok(Self {
            agent,
            replay,
            dataset: DatasetRef::of(dataset),
            counters: Counters {
                env_steps: dataset.manifest().steps,
                episodes: dataset.manifest().episodes,
                ..Counters::default()
            },
            train_rng: root.fork("train"),
            eval_rng: root.fork("eval"),
            eval_env: None,
            last_update: None,
            nonfinite_streak: 0,
            saved_at: None,
            cfg,
        })
    }

    /// Continues the offline run saved at `dir` (a run's checkpoint root or one checkpoint) on
    /// `dataset`, which must be the one it trained on; `edit` may change the schedule (the
    /// caller checks which keys).
    pub fn resume(
        dir: &Path,
        dataset: &Dataset,
        device: Device,
        edit: impl FnOnce(&mut Config),
    ) -> Result<Self> {
        let (at, manifest, tensors) = checkpoint::open(dir, Device::Cpu)?;
        let bad = |reason: String| MawmError::Checkpoint {
            path: at.dir.clone(),
            reason,
        };
        if manifest.extra.get("kind").and_then(|k| k.as_str()) != Some(OFFLINE_KIND) {
            return Err(bad(
                "not an offline run's checkpoint (resume it without --offline)".into(),
            ));
        }
        let state: OfflineState = serde_json::from_value(manifest.extra.clone())
            .map_err(|e| bad(format!("offline trainer state: {e}")))?;
        let now = DatasetRef::of(dataset);
        if (now.steps, now.episodes, &now.files)
            != (
                state.dataset.steps,
                state.dataset.episodes,
                &state.dataset.files,
            )
        {
            return Err(bad(format!(
                "trained on the dataset {} ({} steps, {} episodes); {} holds other data ({} steps, {} episodes)",
                state.dataset.dir.display(),
                state.dataset.steps,
                state.dataset.episodes,
                dataset.dir().display(),
                now.steps,
                now.episodes
            )));
        }
        if state.action_space != dataset.manifest().header.action_space {
            return Err(bad(format!(
                "the agent acts in {:?}, the dataset {} in {:?}",
                state.action_space,
                dataset.dir().display(),
                dataset.manifest().header.action_space
            )));
        }
        let mut cfg: Config = serde_json::from_value(manifest.config.clone())
            .map_err(|e| bad(format!("config: {e}")))?;
        edit(&mut cfg);
        let mut t = Self::new(cfg, dataset, device)?;
        t.agent.load_state(&tensors)?;
        t.counters = state.counters;
        t.train_rng = Rng::from_state(&state.train_rng);
        t.eval_rng = Rng::from_state(&state.eval_rng);
        t.nonfinite_streak = state.nonfinite_streak;
        t.saved_at = Some((at.root, t.counters.updates));
        Ok(t)
    }

    /// Sets the environment a periodic and final evaluation plays the policy in.
    pub fn with_eval_env(mut self, env: Box<dyn Env>) -> Self {
        self.eval_env = Some(env);
        self
    }

    /// The run's configuration.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// The agent being trained.
    pub fn agent(&self) -> &Agent {
        &self.agent
    }

    /// Updates so far (and the dataset's steps and episodes).
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// One update on a freshly sampled batch; a non-finite one is skipped (`Ok(None)`), as
    /// online.
    pub fn update(&mut self, rec: &mut dyn Recorder) -> Result<Option<UpdateReport>> {
        let at = self.counters.updates;
        let report = super::sampled_update(
            &mut self.agent,
            &self.replay,
            &self.cfg.train,
            &mut self.train_rng,
            (&mut self.counters, &mut self.nonfinite_streak),
            rec,
            (at, &format!("after update {at}")),
        )?;
        if report.is_some() {
            self.last_update = report;
        }
        Ok(report)
    }

    fn record_metrics(&self, rec: &mut dyn Recorder, started: Instant, updates0: u64) {
        let step = self.counters.updates;
        if let Some(u) = &self.last_update {
            metrics::log_metrics(rec, step, &WorldModelRecord::from(u));
            if self.cfg.train.behavior {
                metrics::log_metrics(rec, step, &BehaviorRecord::from(u));
            }
        }
        let secs = started.elapsed().as_secs_f64().max(1e-9);
        let bt = (self.cfg.train.batch_size * self.cfg.train.batch_length) as f64;
        let stats = StatsRecord {
            env_steps: self.counters.env_steps,
            updates: step,
            episodes: self.counters.episodes,
            skipped_updates: self.counters.skipped_updates,
            env_steps_per_sec: 0.0,
            updates_per_sec: (step - updates0) as f64 / secs,
            replay_steps: self.replay.len() as u64,
            replay_bytes: self.replay.bytes() as u64,
            replay_ratio: step as f64 * bt / self.counters.env_steps.max(1) as f64,
            train_return: None,
        };
        metrics::log_metrics(rec, step, &stats);
    }

    fn evaluate_own(&mut self, episodes: usize) -> Result<Option<EvalStats>> {
        match self.eval_env.as_mut() {
            Some(env) => {
                evaluate_agent(&self.agent, env.as_mut(), episodes, &mut self.eval_rng).map(Some)
            }
            None => Ok(None),
        }
    }

    /// Runs until `total_updates` updates are applied or `stop()` says so (checked between
    /// updates). With `checkpoint_dir`, checkpoints every `train.checkpoint_every` updates and
    /// at the end.
    pub fn run(
        &mut self,
        total_updates: u64,
        rec: &mut dyn Recorder,
        checkpoint_dir: Option<&Path>,
        stop: &dyn Fn() -> bool,
        progress: &mut dyn FnMut(&OfflineProgress),
    ) -> Result<Summary> {
        let t = self.cfg.train;
        let started = Instant::now();
        let updates0 = self.counters.updates;
        let mut interrupted = false;
        let mut logged_at = None;
        metrics::announce(rec);
        let due = |every: u64, n: u64| every > 0 && n.is_multiple_of(every);
        while self.counters.updates < total_updates {
            if stop() {
                interrupted = true;
                break;
            }
            if self.update(rec)?.is_none() {
                continue;
            }
            let n = self.counters.updates;
            if due(t.log_every, n) {
                self.record_metrics(rec, started, updates0);
                logged_at = Some(n);
            }
            if due(t.image_every, n) && t.image_clip > 0 {
                let device = self.agent.device();
                let mut rng = self.eval_rng.fork("images");
                images::record_latest(rec, n, &self.replay, Some(&self.agent.wm), device, &mut rng);
            }
            if due(t.eval_every, n) && n < total_updates {
                if let Some(ev) = self.evaluate_own(t.eval_episodes)? {
                    metrics::log_event(rec, n, &ev);
                }
            }
            if let (Some(dir), true) = (checkpoint_dir, due(t.checkpoint_every, n)) {
                self.save(dir)?;
                rec.flush()?;
            }
            let secs = started.elapsed().as_secs_f64().max(1e-9);
            progress(&OfflineProgress {
                updates: n,
                total_updates,
                updates_per_sec: (n - updates0) as f64 / secs,
            });
        }
        let final_eval = if interrupted {
            None
        } else {
            self.evaluate_own(t.final_evaluation_episodes())?
        };
        if let Some(ev) = &final_eval {
            metrics::log_event(rec, self.counters.updates, ev);
        }
        if logged_at != Some(self.counters.updates) {
            self.record_metrics(rec, started, updates0);
        }
        if let Some(dir) = checkpoint_dir {
            let current = self
                .saved_at
                .as_ref()
                .is_some_and(|(r, s)| r == dir && *s == self.counters.updates);
            if !current {
                self.save(dir)?;
            }
        }
        rec.flush()?;
        Ok(Summary {
            counters: self.counters,
            wall_secs: started.elapsed().as_secs_f64(),
            train_return: None,
            final_eval,
            interrupted,
        })
    }

    /// Writes a checkpoint (the agent and this trainer's state; not the dataset, which the
    /// checkpoint names) as `step-<updates>` under `root`. Returns its directory.
    pub fn save(&mut self, root: &Path) -> Result<PathBuf> {
        let tensors = self.agent.state_tensors();
        let state = OfflineState {
            kind: OFFLINE_KIND.into(),
            dataset: self.dataset.clone(),
            counters: self.counters,
            train_rng: self.train_rng.state(),
            eval_rng: self.eval_rng.state(),
            action_space: self.agent.action_space().clone(),
            nonfinite_streak: self.nonfinite_streak,
        };
        let mut m = Manifest::new(serde_json::to_value(&self.cfg)?);
        // The store's index of checkpoints reads its step here: updates, offline.
        m.counters.insert("env_steps".into(), self.counters.updates);
        m.counters.insert("updates".into(), self.counters.updates);
        m.extra = serde_json::to_value(&state)?;
        let n = self.counters.updates;
        let c = checkpoint::commit(root, n, &tensors, m, None, self.cfg.train.keep_checkpoints)?;
        self.saved_at = Some((root.to_path_buf(), n));
        Ok(c.dir)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Preset;
    use crate::data::{record, Actor, DatasetWriter, Header};
    use crate::env::motion::{Mog2, Mog2Config, MotionMasker};
    use crate::env::synthetic::{DotEnv, DotKind};
    use crate::trainer::recorder::NullRecorder;

    /// A random-policy `dot` dataset of `steps` steps in `dir`.
    fn dot_dataset(dir: &Path, steps: u64) -> Dataset {
        let mut env = DotEnv::new(DotKind::Dot, 0);
        let mut masker = Mog2::new(Mog2Config::default());
        let header = Header {
            env: "dot".into(),
            protocol: env.protocol(),
            action_space: env.action_space(),
            masker: masker.describe(),
            seed: 1,
            policy: "random".into(),
            target_steps: steps,
            episodes_max: None,
            mawm_version: "test".into(),
        };
        let mut w = DatasetWriter::create_or_continue(dir, header).unwrap();
        record(
            &mut env,
            &mut masker,
            &Actor::Random,
            &mut w,
            &|| false,
            &mut |_| {},
        )
        .unwrap();
        w.finish().unwrap();
        Dataset::open(dir).unwrap()
    }

    fn config(behavior: bool) -> Config {
        let mut cfg = Config::preset(Preset::Tiny);
        cfg.train.batch_size = 4;
        cfg.train.batch_length = 16;
        cfg.train.behavior = behavior;
        cfg.train.log_every = 0;
        cfg.train.image_clip = 0;
        cfg.train.eval_every = 0;
        cfg.train.checkpoint_every = 0;
        cfg
    }

    #[test]
    fn the_world_model_loss_falls_on_a_recorded_dataset() {
        crate::runtime::set_threads(1);
        let tmp = tempfile::tempdir().unwrap();
        let ds = dot_dataset(&tmp.path().join("ds"), 2000);
        let mut t = OfflineTrainer::new(config(false), &ds, Device::Cpu).unwrap();
        let mut video = Vec::new();
        for _ in 0..200 {
            if let Some(r) = t.update(&mut NullRecorder).unwrap() {
                video.push(r.wm.terms.video);
                assert!(
                    r.ac.actor_loss.is_nan(),
                    "no actor-critic update without behavior"
                );
            }
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let (first, last) = (mean(&video[..20]), mean(&video[180..]));
        assert!(last < 0.1 * first, "video loss {first:.2} → {last:.2}");
    }

    #[test]
    fn an_offline_run_resumed_from_its_checkpoint_equals_one_that_never_stopped() {
        crate::runtime::set_threads(1);
        let tmp = tempfile::tempdir().unwrap();
        let ds = dot_dataset(&tmp.path().join("ds"), 300);
        let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
        let mut whole = OfflineTrainer::new(config(true), &ds, Device::Cpu).unwrap();
        whole
            .run(12, &mut NullRecorder, Some(&a), &|| false, &mut |_| {})
            .unwrap();
        let mut first = OfflineTrainer::new(config(true), &ds, Device::Cpu).unwrap();
        first
            .run(5, &mut NullRecorder, Some(&b), &|| false, &mut |_| {})
            .unwrap();
        let mut rest = OfflineTrainer::resume(&b, &ds, Device::Cpu, |_| {}).unwrap();
        assert_eq!(rest.counters().updates, 5);
        let s = rest
            .run(12, &mut NullRecorder, Some(&b), &|| false, &mut |_| {})
            .unwrap();
        assert_eq!(s.counters.updates, 12);
        let state = |t: &OfflineTrainer| -> std::collections::BTreeMap<String, tch::Tensor> {
            t.agent().state_tensors().into_iter().collect()
        };
        let (x, y) = (state(&whole), state(&rest));
        assert_eq!(x.keys().collect::<Vec<_>>(), y.keys().collect::<Vec<_>>());
        for (n, p) in &x {
            assert!(p.equal(&y[n]), "{n} differs");
        }
        // Another dataset is refused by name.
        let other = dot_dataset(&tmp.path().join("other"), 200);
        let e = OfflineTrainer::resume(&b, &other, Device::Cpu, |_| {})
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("holds other data"), "{e}");
    }
}
