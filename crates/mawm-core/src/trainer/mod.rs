//! The training loop (Algorithm 1; spec §1, §2.6): prefill with a random policy, then alternate
//! environment steps and updates at a configurable ratio, with periodic evaluation, metrics
//! through a [`Recorder`], and checkpoints from which a run resumes exactly.

pub mod builder;
pub(crate) mod config;
pub mod evaluation;
pub(crate) mod images;
pub mod metrics;
pub mod recorder;
pub(crate) mod schedule;

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use tch::Device;

use crate::agent::{ActCarry, Agent, UpdateReport};
use crate::checkpoint::ReplayIndex;
use crate::config::Config;
use crate::env::motion::MotionMasker;
use crate::env::space::ActionSpace;
use crate::env::{Env, FRAME_SIDE};
use crate::error::{MawmError, Result};
use crate::replay::Replay;
use crate::rng::Rng;
use crate::trainer::config::TrainConfig;
use crate::trainer::evaluation::{evaluate_agent, EvalStats};
use crate::trainer::images::ImageSchedule;
use crate::trainer::recorder::Recorder;
use crate::trainer::schedule::UpdateSchedule;
use metrics::{BehaviorRecord, NonFiniteRecord, StatsRecord, WorldModelRecord};

mod collect;
pub mod offline;
mod resume;
mod state;

pub use offline::{OfflineProgress, OfflineTrainer};
pub use resume::load_agent;
pub use state::{Counters, ResumeOptions, ResumeReport};

/// A snapshot for progress displays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Agent steps taken.
    pub env_steps: u64,
    /// The run's budget of agent steps.
    pub total_steps: u64,
    /// Updates applied.
    pub updates: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// The last training episode's return.
    pub last_return: Option<f64>,
    /// Agent steps and updates per second since the run (or resume) started.
    pub env_steps_per_sec: f64,
    /// Updates per second since the run (or resume) started.
    pub updates_per_sec: f64,
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Agent steps, updates, episodes and skipped updates at the end.
    pub counters: Counters,
    /// Wall-clock seconds of this run (or resumed leg).
    pub wall_secs: f64,
    /// Mean return of the last (up to) 10 training episodes.
    pub train_return: Option<f64>,
    /// The final evaluation, if the budget reached it.
    pub final_eval: Option<EvalStats>,
    /// Stopped early by the caller (e.g. Ctrl-C).
    pub interrupted: bool,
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
    /// What a resume found (set by [`Trainer::resume_with_options`]).
    resumed: Option<state::ResumeReport>,
    /// The checkpoint root and agent step of the last checkpoint this trainer wrote or
    /// resumed from.
    saved_at: Option<(PathBuf, u64)>,
    images: ImageSchedule,
}

/// One update of `agent` on a batch sampled from `replay` (the world model, then the
/// actor-critic unless `train.behavior` is off), online and offline alike. A non-finite one is
/// skipped — an event on `nonfinite` at log step `at.0` — and gives `Ok(None)`;
/// `train.max_nonfinite_updates` of them in a row are an error whose message ends with `at.1`.
pub(crate) fn sampled_update(
    agent: &mut Agent,
    replay: &Replay,
    t: &TrainConfig,
    rng: &mut Rng,
    (counters, streak): (&mut Counters, &mut u32),
    rec: &mut dyn Recorder,
    at: (u64, &str),
) -> Result<Option<UpdateReport>> {
    let batch = replay.sample(
        t.batch_size as usize,
        t.batch_length as usize,
        rng,
        agent.device(),
    )?;
    let report = if t.behavior {
        agent.update(&batch, rng)
    } else {
        agent.update_world_model(&batch, rng)
    };
    match report {
        Ok(r) => {
            *streak = 0;
            counters.updates += 1;
            Ok(Some(r))
        }
        Err(MawmError::NonFinite(why)) => {
            counters.skipped_updates += 1;
            *streak += 1;
            let record = NonFiniteRecord {
                skipped_updates: counters.skipped_updates,
                in_a_row: *streak,
                reason: why.clone(),
            };
            metrics::log_event(rec, at.0, &record);
            if *streak >= t.max_nonfinite_updates {
                return Err(MawmError::NonFinite(format!(
                    "{} updates in a row were not finite (train.max_nonfinite_updates = {}), {}; \
                     the run stopped and its last checkpoint is the last good state. {why}",
                    streak, t.max_nonfinite_updates, at.1
                )));
            }
            Ok(None)
        }
        Err(e) => Err(e),
    }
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
            resumed: None,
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

    /// What resuming found: the checkpoint used, damaged ones skipped, replay steps lost,
    /// whether it could be verified. `None` for a trainer that was not resumed.
    pub fn resume_report(&self) -> Option<&state::ResumeReport> {
        self.resumed.as_ref()
    }

    /// Changes the run's budget (`train.steps`, a schedule key): the next [`Trainer::run`] goes
    /// on until this many agent steps.
    pub fn set_total_steps(&mut self, steps: u64) {
        self.cfg.train.steps = steps;
    }

    /// The environment's action space.
    pub fn action_space(&self) -> &ActionSpace {
        &self.space
    }

    /// The environment's protocol description, for logs.
    pub fn env_protocol(&self) -> serde_json::Value {
        self.env.protocol()
    }

    /// The motion masker's description (its kind and settings), as the MCAP log's metadata records it.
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

    /// One update on a freshly sampled batch. A non-finite loss or gradient skips the update
    /// (no parameter, optimiser or harmonizer changes; an event on `nonfinite`) and gives
    /// `Ok(None)`; `train.max_nonfinite_updates` of them in a row are a
    /// [`MawmError::NonFinite`] naming the terms that were not finite.
    pub fn update(&mut self, rec: &mut dyn Recorder) -> Result<Option<UpdateReport>> {
        let at = self.counters.env_steps;
        let report = sampled_update(
            &mut self.agent,
            &self.replay,
            &self.cfg.train,
            &mut self.train_rng,
            (&mut self.counters, &mut self.nonfinite_streak),
            rec,
            (at, &format!("the last at agent step {at}")),
        )?;
        if report.is_some() {
            self.last_update = report;
        }
        Ok(report)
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
            if self.periodic(rec, checkpoint_dir, (started, steps0, updates0))? {
                logged_at = Some(step);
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

    /// The work due after an agent step: metrics every `log_every` steps (true when written),
    /// an evaluation every `eval_every` (not at the end: the final one follows), a checkpoint
    /// every `checkpoint_every`. `since` is the run's start, steps and updates, for throughput.
    fn periodic(
        &mut self,
        rec: &mut dyn Recorder,
        checkpoint_dir: Option<&Path>,
        since: (Instant, u64, u64),
    ) -> Result<bool> {
        let t = self.cfg.train;
        let step = self.counters.env_steps;
        let due = |every: u64| every > 0 && step.is_multiple_of(every);
        let logged = due(t.log_every);
        if logged {
            self.record_metrics(rec, since.0, since.1, since.2);
        }
        if due(t.eval_every) && step < t.steps {
            if let Some(ev) = self.evaluate_own(t.eval_episodes)? {
                metrics::log_event(rec, step, &ev);
            }
        }
        if let (Some(dir), true) = (checkpoint_dir, due(t.checkpoint_every)) {
            self.save(dir)?;
            rec.flush()?;
        }
        Ok(logged)
    }
}
