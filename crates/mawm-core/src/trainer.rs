//! The training loop (Algorithm 1; spec §1, §2.6): prefill with a random policy, then alternate
//! environment steps and updates at a configurable ratio, with periodic evaluation, metrics
//! through a [`Recorder`], and checkpoints from which a run resumes exactly.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::agent::{ActCarry, Agent, UpdateReport};
use crate::checkpoint::{self, bulk, segments, Manifest, ReplayIndex};
use crate::config::Config;
use crate::env::{Action, Env, FRAME_BYTES, FRAME_SIDE};
use crate::error::{MawmError, Result};
pub use crate::evaluation::{eval_seed, evaluate_agent, evaluate_random, EvalStats};
use crate::images::{self, ImageSchedule};
use crate::metrics::{
    self, BehaviorRecord, EpisodeRecord, NonFiniteRecord, StatsRecord, WorldModelRecord,
};
use crate::motion::{MotionMasker, MASK_PIXELS};
use crate::recorder::Recorder;
use crate::replay::{Replay, ReplayConfig, Transition};
use crate::rng::{Rng, RngState};
use crate::rssm::RssmState;
use crate::schedule::UpdateSchedule;
use crate::space::ActionSpace;

/// The training schedule. `Default` is \[T\]'s Atari 100k schedule with MAWM's one update per
/// agent step (Table 8).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Agent-step budget, prefill included (Atari 100k: 100,000).
    pub steps: u64,
    /// Batch size B (16, Table 8) and sequence length T (64, Table 8).
    pub batch_size: i64,
    pub batch_length: i64,
    /// Updates per agent step (Table 8: 1); fractions accumulate.
    pub updates_per_step: f64,
    /// Random-policy steps before training (2500) and updates right after them (100).
    pub prefill: u64,
    pub pretrain: u64,
    pub replay: ReplayConfig,
    /// Evaluate every this many agent steps (0: only at the end), with this many episodes.
    pub eval_every: u64,
    pub eval_episodes: usize,
    /// Episodes of the evaluation at the end of training (0: `eval_episodes`); the suite
    /// protocols set it (Atari 100k: 100, DMC: 10; see [`crate::protocol`]).
    pub final_eval_episodes: usize,
    /// Metrics every this many agent steps.
    pub log_every: u64,
    /// Images (see [`crate::images`]): clips of this many consecutive agent steps (0: no
    /// images), one from the first step, one at the first update, then one at least every
    /// `image_every_secs` seconds and every `image_every` updates (0: no such trigger).
    pub image_clip: u64,
    pub image_every_secs: f64,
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

/// Progress counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Counters {
    /// Agent steps (each may repeat the action several frames).
    pub env_steps: u64,
    /// Updates applied (a skipped non-finite update does not count).
    pub updates: u64,
    pub episodes: u64,
    pub pretrained: bool,
    /// Updates skipped because a loss or gradient was not finite.
    #[serde(default)]
    pub skipped_updates: u64,
}

/// A snapshot for progress displays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    pub env_steps: u64,
    pub total_steps: u64,
    pub updates: u64,
    pub episodes: u64,
    pub last_return: Option<f64>,
    /// Agent steps and updates per second since the run (or resume) started.
    pub env_steps_per_sec: f64,
    pub updates_per_sec: f64,
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub counters: Counters,
    pub wall_secs: f64,
    /// Mean return of the last (up to) 10 training episodes.
    pub train_return: Option<f64>,
    pub final_eval: Option<EvalStats>,
    /// Stopped early by the caller (e.g. Ctrl-C).
    pub interrupted: bool,
}

#[derive(Serialize, Deserialize)]
struct TrainerExtra {
    policy_rng: RngState,
    train_rng: RngState,
    env_rng: RngState,
    eval_rng: RngState,
    debt: f64,
    first: bool,
    ep_return: f64,
    ep_len: u64,
    recent_returns: Vec<f64>,
    env: Option<serde_json::Value>,
    masker: Option<serde_json::Value>,
    env_protocol: serde_json::Value,
    has_carry: bool,
    action_space: ActionSpace,
    /// Non-finite updates in a row at the time of the checkpoint.
    #[serde(default)]
    nonfinite_streak: u32,
}

/// Owns the agent, the environment, the masker and the replay, and runs Algorithm 1.
pub struct Trainer {
    pub(crate) cfg: Config,
    pub(crate) agent: Agent,
    env: Box<dyn Env>,
    eval_env: Option<Box<dyn Env>>,
    masker: Box<dyn MotionMasker>,
    pub(crate) replay: Replay,
    pub(crate) counters: Counters,
    policy_rng: Rng,
    train_rng: Rng,
    env_rng: Rng,
    eval_rng: Rng,
    carry: Option<ActCarry>,
    frame: Vec<u8>,
    first: bool,
    ep_return: f64,
    ep_len: u64,
    recent_returns: Vec<f64>,
    schedule: UpdateSchedule,
    space: ActionSpace,
    last_update: Option<UpdateReport>,
    nonfinite_streak: u32,
    /// The checkpoint root and replay index of this run's last save (or resume), so that the
    /// next save there writes only the steps added since.
    saved_replay: Option<(PathBuf, ReplayIndex)>,
    /// The checkpoint root and agent step of the last checkpoint this trainer wrote or
    /// resumed from.
    saved_at: Option<(PathBuf, u64)>,
    images: ImageSchedule,
}

/// Loads the agent of a checkpoint (a run's checkpoint root or one checkpoint directory; no
/// replay, no trainer state) for evaluation.
pub fn load_agent(
    dir: &Path,
    space: &ActionSpace,
    device: Device,
) -> Result<(Agent, Config, Manifest)> {
    let (at, manifest, tensors) = checkpoint::open(dir, Device::Cpu)?;
    let cfg: Config =
        serde_json::from_value(manifest.config.clone()).map_err(|e| MawmError::Checkpoint {
            path: at.dir.clone(),
            reason: format!("config: {e}"),
        })?;
    let mut agent = Agent::new(&cfg, space, device, cfg.train.seed)?;
    agent.load_state(&tensors)?;
    Ok((agent, cfg, manifest))
}

/// One 64×64×3 HWC u8 frame as the (1, 3, 64, 64) u8 tensor the agent acts on.
pub fn frame_tensor(frame: &[u8]) -> Tensor {
    let s = FRAME_SIDE as i64;
    Tensor::from_slice(frame)
        .view([1, s, s, 3])
        .permute([0, 3, 1, 2])
}

impl Trainer {
    /// A fresh run: builds the agent from `cfg.train.seed` and starts the first episode.
    pub fn new(
        cfg: Config,
        env: Box<dyn Env>,
        masker: Box<dyn MotionMasker>,
        device: Device,
    ) -> Result<Self> {
        cfg.validate()?;
        if cfg.wm.image_size != FRAME_SIDE as i64 || cfg.wm.image_channels != 3 {
            return Err(MawmError::Config(format!(
                "wm.image_size = {} and wm.image_channels = {}: environments give {FRAME_SIDE}×{FRAME_SIDE}×3 frames, so they must be {FRAME_SIDE} and 3",
                cfg.wm.image_size, cfg.wm.image_channels
            )));
        }
        let shape = env.frame_shape();
        if shape != crate::env::FRAME_SHAPE {
            return Err(MawmError::Shape(format!(
                "the environment's frames are {shape:?} (height, width, channels), the world model takes {:?}; resize them to 64×64 RGB in the environment",
                crate::env::FRAME_SHAPE
            )));
        }
        crate::runtime::tune_allocator();
        let space = env.action_space();
        let agent = Agent::new(&cfg, &space, device, cfg.train.seed)?;
        let root = Rng::new(cfg.train.seed);
        let replay = Replay::new(cfg.train.replay, space.dim() as usize)?;
        let mut t = Self {
            agent,
            env,
            eval_env: None,
            masker,
            replay,
            counters: Counters::default(),
            policy_rng: root.fork("policy"),
            train_rng: root.fork("train"),
            env_rng: root.fork("env"),
            eval_rng: root.fork("eval"),
            carry: None,
            frame: Vec::new(),
            first: true,
            ep_return: 0.0,
            ep_len: 0,
            recent_returns: Vec::new(),
            schedule: UpdateSchedule::new(&cfg.train),
            space,
            last_update: None,
            nonfinite_streak: 0,
            saved_replay: None,
            saved_at: None,
            images: ImageSchedule::new(
                cfg.train.image_clip,
                cfg.train.image_every_secs,
                cfg.train.image_every,
            ),
            cfg,
        };
        t.start_episode()?;
        Ok(t)
    }

    /// Sets the environment used for evaluation episodes (periodic and final).
    pub fn with_eval_env(mut self, env: Box<dyn Env>) -> Self {
        self.eval_env = Some(env);
        self
    }

    /// The run's configuration.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// The agent (world model + actor-critic) being trained.
    pub fn agent(&self) -> &Agent {
        &self.agent
    }

    /// Steps, updates and episodes so far.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The replay buffer.
    pub fn replay(&self) -> &Replay {
        &self.replay
    }

    /// Changes the run's budget (`train.steps`, a schedule key): the next [`Trainer::run`] goes
    /// on until this many agent steps.
    pub fn set_total_steps(&mut self, steps: u64) {
        self.cfg.train.steps = steps;
    }

    pub fn action_space(&self) -> &ActionSpace {
        &self.space
    }

    /// The environment's protocol description, for logs.
    pub fn env_protocol(&self) -> serde_json::Value {
        self.env.protocol()
    }

    pub fn masker_description(&self) -> serde_json::Value {
        self.masker.describe()
    }

    /// Updates per agent step actually performed so far × B·T / steps: the replay ratio.
    pub fn replay_ratio(&self) -> f64 {
        let bt = (self.cfg.train.batch_size * self.cfg.train.batch_length) as f64;
        if self.counters.env_steps == 0 {
            0.0
        } else {
            self.counters.updates as f64 * bt / self.counters.env_steps as f64
        }
    }

    fn start_episode(&mut self) -> Result<()> {
        let seed = self.env_rng.next_u64();
        let frame = self.env.reset(Some(seed))?;
        crate::env::check_frame(&frame)?;
        self.masker.reset(&frame)?;
        let zeros = vec![0.0; self.space.dim() as usize];
        self.replay.add(&Transition {
            frame: &frame,
            mask: &[0u8; MASK_PIXELS],
            action: &zeros,
            reward: 0.0,
            is_first: true,
            is_terminal: false,
            is_last: false,
        })?;
        self.frame = frame;
        self.first = true;
        self.carry = None;
        self.ep_return = 0.0;
        self.ep_len = 0;
        Ok(())
    }

    fn random_action(&mut self) -> Action {
        match &self.space {
            ActionSpace::Discrete { n } => {
                Action::Discrete(self.policy_rng.below(*n as u64) as usize)
            }
            ActionSpace::Continuous { low, .. } => Action::Continuous(
                (0..low.len())
                    .map(|_| (2.0 * self.policy_rng.unit() - 1.0) as f32)
                    .collect(),
            ),
        }
    }

    /// One agent step: act (randomly during prefill), step, mask, store; starts a new episode at
    /// the end of one. Returns the finished episode's return, if any.
    pub fn env_step(&mut self, rec: &mut dyn Recorder) -> Result<Option<f64>> {
        let action = if self.schedule.prefilling(self.counters.env_steps) {
            self.random_action()
        } else {
            let (a, carry) = self.agent.act(
                &frame_tensor(&self.frame),
                &[self.first],
                self.carry.as_ref(),
                true,
                &mut self.policy_rng,
            );
            self.carry = Some(carry);
            Action::from_vec(
                &Vec::<f32>::try_from(a.squeeze_dim(0).to_device(Device::Cpu))?,
                &self.space,
            )
        };
        let step = self.env.step(&action)?;
        crate::env::check_step(&step).map_err(|e| {
            MawmError::Env(format!("{e} at agent step {}", self.counters.env_steps + 1))
        })?;
        let mask = self.masker.mask(&step.frame)?;
        self.replay.add(&Transition {
            frame: &step.frame,
            mask: &mask,
            action: &action.to_vec(&self.space),
            reward: step.reward,
            is_first: false,
            is_terminal: step.terminated,
            is_last: step.is_last(),
        })?;
        self.counters.env_steps += 1;
        if self.images.on_step(self.counters.updates) {
            let trained = self.counters.updates > 0;
            images::record_latest(
                rec,
                self.counters.env_steps,
                &self.replay,
                trained.then_some(&self.agent.wm),
                self.agent.device(),
                &mut self.eval_rng.fork("images"),
            );
        }
        self.ep_return += step.reward as f64;
        self.ep_len += 1;
        let last = step.is_last();
        self.frame = step.frame;
        self.first = false;
        if last {
            let ret = self.ep_return;
            self.counters.episodes += 1;
            self.recent_returns.push(ret);
            if self.recent_returns.len() > 10 {
                self.recent_returns.remove(0);
            }
            metrics::log_event(
                rec,
                self.counters.env_steps,
                &EpisodeRecord {
                    return_: ret,
                    length: self.ep_len,
                    episode: self.counters.episodes,
                    terminated: step.terminated,
                },
            );
            self.start_episode()?;
            return Ok(Some(ret));
        }
        Ok(None)
    }

    /// One update on a freshly sampled batch. A non-finite loss or gradient skips the update
    /// (no parameter, optimiser or harmonizer changes; an event on `nonfinite`) and gives
    /// `Ok(None)`; `train.max_nonfinite_updates` of them in a row are a
    /// [`MawmError::NonFinite`] naming the terms that were not finite.
    pub fn update(&mut self, rec: &mut dyn Recorder) -> Result<Option<UpdateReport>> {
        let t = self.cfg.train;
        let batch = self.replay.sample(
            t.batch_size as usize,
            t.batch_length as usize,
            &mut self.train_rng,
            self.agent.device(),
        )?;
        let report = match self.agent.update(&batch, &mut self.train_rng) {
            Ok(r) => r,
            Err(MawmError::NonFinite(why)) => {
                self.counters.skipped_updates += 1;
                self.nonfinite_streak += 1;
                metrics::log_event(
                    rec,
                    self.counters.env_steps,
                    &NonFiniteRecord {
                        skipped_updates: self.counters.skipped_updates,
                        in_a_row: self.nonfinite_streak,
                        reason: why.clone(),
                    },
                );
                if self.nonfinite_streak >= t.max_nonfinite_updates {
                    return Err(MawmError::NonFinite(format!(
                        "{} updates in a row were not finite (train.max_nonfinite_updates = {}), the \
                         last at agent step {}; the run stopped and its last checkpoint is the last \
                         good state. {why}",
                        self.nonfinite_streak, t.max_nonfinite_updates, self.counters.env_steps
                    )));
                }
                return Ok(None);
            }
            Err(e) => return Err(e),
        };
        self.nonfinite_streak = 0;
        self.counters.updates += 1;
        self.last_update = Some(report);
        Ok(Some(report))
    }

    /// Runs the updates that are due after an agent step ([`UpdateSchedule`]).
    fn train_due(&mut self, rec: &mut dyn Recorder) -> Result<()> {
        let due = self.schedule.due(self.counters.env_steps);
        self.counters.pretrained = self.schedule.pretrained;
        for _ in 0..due {
            self.update(rec)?;
        }
        Ok(())
    }

    fn record_metrics(
        &self,
        rec: &mut dyn Recorder,
        started: Instant,
        steps_at_start: u64,
        updates_at_start: u64,
    ) {
        let step = self.counters.env_steps;
        if let Some(u) = &self.last_update {
            metrics::log_metrics(rec, step, &WorldModelRecord::from(u));
            metrics::log_metrics(rec, step, &BehaviorRecord::from(u));
        }
        let secs = started.elapsed().as_secs_f64().max(1e-9);
        let stats = StatsRecord {
            env_steps: step,
            updates: self.counters.updates,
            episodes: self.counters.episodes,
            skipped_updates: self.counters.skipped_updates,
            env_steps_per_sec: (step - steps_at_start) as f64 / secs,
            updates_per_sec: (self.counters.updates - updates_at_start) as f64 / secs,
            replay_steps: self.replay.len() as u64,
            replay_bytes: self.replay.bytes() as u64,
            replay_ratio: self.replay_ratio(),
            train_return: self.recent_mean(),
        };
        metrics::log_metrics(rec, step, &stats);
    }

    fn recent_mean(&self) -> Option<f64> {
        (!self.recent_returns.is_empty())
            .then(|| self.recent_returns.iter().sum::<f64>() / self.recent_returns.len() as f64)
    }

    /// Runs `episodes` evaluation episodes on `env` with the actor's mode (spec §2.7); no
    /// training, no step counting, nothing stored.
    pub fn evaluate(&mut self, env: &mut dyn Env, episodes: usize) -> Result<EvalStats> {
        evaluate_agent(&self.agent, env, episodes, &mut self.eval_rng)
    }

    fn evaluate_own(&mut self, episodes: usize) -> Result<Option<EvalStats>> {
        match self.eval_env.take() {
            Some(mut env) => {
                let r = self.evaluate(env.as_mut(), episodes);
                self.eval_env = Some(env);
                r.map(Some)
            }
            None => Ok(None),
        }
    }

    /// Runs until the step budget is spent or `stop()` says so (checked between agent steps, so
    /// the current update always finishes). With `checkpoint_dir`, writes periodic checkpoints,
    /// a final one, and one before returning an environment or I/O error
    /// ([`MawmError::is_resumable`]); other errors leave the last periodic checkpoint.
    pub fn run(
        &mut self,
        rec: &mut dyn Recorder,
        checkpoint_dir: Option<&Path>,
        stop: &dyn Fn() -> bool,
        progress: &mut dyn FnMut(&Progress),
    ) -> Result<Summary> {
        let t = self.cfg.train;
        let started = Instant::now();
        let (steps0, updates0) = (self.counters.env_steps, self.counters.updates);
        let mut last_return = self.recent_returns.last().copied();
        let mut interrupted = false;
        let mut logged_at = None;
        metrics::announce(rec);
        while self.counters.env_steps < t.steps {
            if stop() {
                interrupted = true;
                break;
            }
            let stepped = self.env_step(rec).and_then(|ret| {
                if ret.is_some() {
                    last_return = ret;
                }
                self.train_due(rec)
            });
            if let Err(e) = stepped {
                if let (Some(dir), true) = (checkpoint_dir, e.is_resumable()) {
                    // Keep the run: the state is consistent up to the last completed step.
                    // Anything else keeps the last periodic checkpoint as the last good state.
                    self.save_if_new(dir)?;
                }
                rec.flush()?;
                return Err(e);
            }
            let step = self.counters.env_steps;
            if t.log_every > 0 && step.is_multiple_of(t.log_every) {
                self.record_metrics(rec, started, steps0, updates0);
                logged_at = Some(step);
            }
            if t.eval_every > 0 && step.is_multiple_of(t.eval_every) && step < t.steps {
                if let Some(ev) = self.evaluate_own(t.eval_episodes)? {
                    metrics::log_event(rec, step, &ev);
                }
            }
            if let (Some(dir), true) = (
                checkpoint_dir,
                t.checkpoint_every > 0 && step.is_multiple_of(t.checkpoint_every),
            ) {
                self.save(dir)?;
                rec.flush()?;
            }
            let secs = started.elapsed().as_secs_f64().max(1e-9);
            progress(&Progress {
                env_steps: step,
                total_steps: t.steps,
                updates: self.counters.updates,
                episodes: self.counters.episodes,
                last_return,
                env_steps_per_sec: (step - steps0) as f64 / secs,
                updates_per_sec: (self.counters.updates - updates0) as f64 / secs,
            });
        }
        let final_eval = if interrupted {
            None
        } else {
            self.evaluate_own(t.final_evaluation_episodes())?
        };
        if let Some(ev) = &final_eval {
            metrics::log_event(rec, self.counters.env_steps, ev);
        }
        // The closing record, unless this step's is already written (one record per step).
        if logged_at != Some(self.counters.env_steps) {
            self.record_metrics(rec, started, steps0, updates0);
        }
        if let Some(dir) = checkpoint_dir {
            self.save_if_new(dir)?;
        }
        rec.flush()?;
        Ok(Summary {
            counters: self.counters,
            wall_secs: started.elapsed().as_secs_f64(),
            train_return: self.recent_mean(),
            final_eval,
            interrupted,
        })
    }

    /// [`Trainer::save`] unless `root` already has this run's checkpoint of the current agent
    /// step (a periodic checkpoint at the end of the budget): training state is the same, and a
    /// duplicate would cost a full model write and a slot of `keep_checkpoints`.
    fn save_if_new(&mut self, root: &Path) -> Result<()> {
        let current = self
            .saved_at
            .as_ref()
            .is_some_and(|(r, s)| r == root && *s == self.counters.env_steps);
        if !(current && root.join(crate::checkpoint::store::LATEST).exists()) {
            self.save(root)?;
        }
        Ok(())
    }

    /// Writes a checkpoint of everything needed to continue — parameters, optimiser moments,
    /// return normaliser, counters, RNG states, the acting carry, the environment and masker
    /// state (when they support it) and, if configured, the replay — as a new `step-*`
    /// checkpoint under `root` (see [`crate::checkpoint::store`]): of the replay only the steps
    /// added since this run's last checkpoint in `root` are written. Returns its directory.
    pub fn save(&mut self, root: &Path) -> Result<PathBuf> {
        let mut tensors = self.agent.state_tensors();
        tensors.push(("trainer/frame".into(), Tensor::from_slice(&self.frame)));
        if let Some(c) = &self.carry {
            tensors.push(("trainer/carry/deter".into(), c.state.deter.shallow_clone()));
            tensors.push(("trainer/carry/stoch".into(), c.state.stoch.shallow_clone()));
            tensors.push((
                "trainer/carry/logits".into(),
                c.state.logits.shallow_clone(),
            ));
            tensors.push(("trainer/carry/action".into(), c.action.shallow_clone()));
        }
        let env = self
            .env
            .snapshot()
            .map(|v| bulk::split(&v, "trainer/env", &mut tensors));
        let masker = self
            .masker
            .snapshot()
            .map(|v| bulk::split(&v, "trainer/masker", &mut tensors));
        let extra = TrainerExtra {
            policy_rng: self.policy_rng.state(),
            train_rng: self.train_rng.state(),
            env_rng: self.env_rng.state(),
            eval_rng: self.eval_rng.state(),
            debt: self.schedule.debt,
            first: self.first,
            ep_return: self.ep_return,
            ep_len: self.ep_len,
            recent_returns: self.recent_returns.clone(),
            env,
            masker,
            env_protocol: self.env.protocol(),
            has_carry: self.carry.is_some(),
            action_space: self.space.clone(),
            nonfinite_streak: self.nonfinite_streak,
        };
        let mut m = Manifest::new(serde_json::to_value(&self.cfg)?);
        m.counters
            .insert("env_steps".into(), self.counters.env_steps);
        m.counters.insert("updates".into(), self.counters.updates);
        m.counters.insert("episodes".into(), self.counters.episodes);
        m.counters
            .insert("pretrained".into(), self.counters.pretrained as u64);
        m.counters
            .insert("skipped_updates".into(), self.counters.skipped_updates);
        m.extra = serde_json::to_value(&extra)?;
        let prev = self
            .saved_replay
            .as_ref()
            .filter(|(r, _)| r == root)
            .map(|(_, ix)| ix);
        let replay = self.cfg.train.save_replay.then_some((&self.replay, prev));
        let c = checkpoint::commit(
            root,
            self.counters.env_steps,
            &tensors,
            m,
            replay,
            self.cfg.train.keep_checkpoints,
        )?;
        self.saved_replay = c.index.map(|ix| (root.to_path_buf(), ix));
        self.saved_at = Some((root.to_path_buf(), self.counters.env_steps));
        Ok(c.dir)
    }

    /// Continues the run saved at `dir` (a run's checkpoint root, following `latest`, or one
    /// checkpoint directory) with a new environment and masker of the same kind. `steps`
    /// optionally changes the budget.
    pub fn resume(
        dir: &Path,
        env: Box<dyn Env>,
        masker: Box<dyn MotionMasker>,
        device: Device,
        steps: Option<u64>,
    ) -> Result<Self> {
        Self::resume_with(dir, env, masker, device, |c| {
            let mut c = c.clone();
            if let Some(s) = steps {
                c.train.steps = s;
            }
            Ok(c)
        })
    }

    /// [`Trainer::resume`] with the saved configuration edited by `edit`, which may change only
    /// the schedule ([`crate::config::RESUMABLE_KEYS`]: the budget, evaluation, logging and
    /// checkpoint intervals); any other change, a different environment (its id or protocol)
    /// or action space, and every tensor of the wrong name, kind or shape are errors naming
    /// what differs.
    pub fn resume_with(
        dir: &Path,
        env: Box<dyn Env>,
        masker: Box<dyn MotionMasker>,
        device: Device,
        edit: impl FnOnce(&Config) -> Result<Config>,
    ) -> Result<Self> {
        let (at, manifest, tensors) = checkpoint::open(dir, Device::Cpu)?;
        let ck = |reason: String| MawmError::Checkpoint {
            path: at.dir.clone(),
            reason,
        };
        let saved: Config = serde_json::from_value(manifest.config.clone())
            .map_err(|e| ck(format!("config: {e}")))?;
        let cfg = edit(&saved)?;
        cfg.validate()?;
        if let Some((key, was, now)) = crate::config::non_schedule_change(&saved, &cfg) {
            return Err(MawmError::Config(format!(
                "a resumed run can change only its schedule ({}); `{key}` would change from {was} to {now}",
                crate::config::RESUMABLE_KEYS.join(", ")
            )));
        }
        let extra: TrainerExtra = serde_json::from_value(manifest.extra.clone())
            .map_err(|e| ck(format!("trainer state: {e}")))?;
        if env.action_space() != extra.action_space {
            return Err(ck(format!(
                "environment action space {:?} differs from the checkpoint's {:?}",
                env.action_space(),
                extra.action_space
            )));
        }
        if let Some((key, was, now)) =
            crate::config::first_difference(&extra.env_protocol, &env.protocol())
        {
            return Err(ck(format!(
                "the environment differs from the checkpoint's: `{key}` is {now}, the checkpoint's {was}"
            )));
        }
        let mut t = Self::new(cfg, env, masker, device)?;
        t.agent.load_state(&tensors)?;
        let counter = |k: &str| manifest.counters.get(k).copied().unwrap_or(0);
        t.counters = Counters {
            env_steps: counter("env_steps"),
            updates: counter("updates"),
            episodes: counter("episodes"),
            pretrained: counter("pretrained") == 1,
            skipped_updates: counter("skipped_updates"),
        };
        t.policy_rng = Rng::from_state(&extra.policy_rng);
        t.train_rng = Rng::from_state(&extra.train_rng);
        t.env_rng = Rng::from_state(&extra.env_rng);
        t.eval_rng = Rng::from_state(&extra.eval_rng);
        t.schedule.debt = extra.debt;
        t.schedule.pretrained = t.counters.pretrained;
        t.recent_returns = extra.recent_returns;
        t.nonfinite_streak = extra.nonfinite_streak;
        t.saved_at = Some((at.root.clone(), t.counters.env_steps));
        t.replay = Replay::new(t.cfg.train.replay, t.space.dim() as usize)?;
        match &manifest.replay {
            Some(ix) => {
                segments::read(&at.root, ix, &mut t.replay)?;
                t.saved_replay = Some((at.root.clone(), ix.clone()));
            }
            // Format 1: the whole replay inside the tensor file.
            None if tensors.contains("replay/frames") => {
                t.replay.push_rows(&tensors, "replay/", 0)?;
                t.replay
                    .set_added(tensors.i64s("replay/added", 1)?[0].max(0) as u64)?;
            }
            None => {}
        }
        let snapshot = |v: &Option<serde_json::Value>| -> Result<Option<serde_json::Value>> {
            v.as_ref().map(|v| bulk::join(v, &tensors)).transpose()
        };
        let restored = match (snapshot(&extra.env)?, snapshot(&extra.masker)?) {
            (Some(e), Some(m)) => t.env.restore(&e).is_ok() && t.masker.restore(&m).is_ok(),
            _ => false,
        };
        if restored {
            let frame = tensors.checked("trainer/frame", Kind::Uint8, &[FRAME_BYTES as i64])?;
            t.frame = Vec::<u8>::try_from(frame)?;
            t.first = extra.first;
            t.ep_return = extra.ep_return;
            t.ep_len = extra.ep_len;
            t.carry = if extra.has_carry {
                let r = &t.cfg.wm.rssm;
                let a = t.space.dim();
                let get = |k: &str, shape: &[i64]| -> Result<Tensor> {
                    Ok(tensors.checked(k, Kind::Float, shape)?.to_device(device))
                };
                Some(ActCarry {
                    state: RssmState {
                        deter: get("trainer/carry/deter", &[1, r.deter])?,
                        stoch: get("trainer/carry/stoch", &[1, r.z_num * r.z_class])?,
                        logits: get("trainer/carry/logits", &[1, r.z_num, r.z_class])?,
                    },
                    action: get("trainer/carry/action", &[1, a])?,
                })
            } else {
                None
            };
        } else {
            // The episode Trainer::new started was dropped with its replay; start it again
            // so that its first step is stored with is_first (and never joins the old data).
            t.start_episode()?;
        }
        Ok(t)
    }
}
