//! Checkpointing the trainer (everything a run needs to continue exactly) and resuming from a
//! checkpoint.

use std::path::{Path, PathBuf};

use tch::{Device, Kind, Tensor};

use super::state::{Counters, ResumeOptions, ResumeReport, TrainerState};
use super::Trainer;
use crate::agent::{ActCarry, Agent};
use crate::checkpoint::{self, bulk, segments, Loaded, Located, Manifest};
use crate::config::Config;
use crate::env::motion::MotionMasker;
use crate::env::space::ActionSpace;
use crate::env::{Env, FRAME_BYTES};
use crate::error::{MawmError, Result};
use crate::replay::Replay;
use crate::rng::Rng;
use crate::world_model::rssm::RssmState;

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

impl Trainer {
    /// [`Trainer::save`] unless `root` already has this run's checkpoint of the current agent
    /// step (a periodic checkpoint at the end of the budget): training state is the same, and a
    /// duplicate would cost a full model write and a slot of `keep_checkpoints`.
    pub(super) fn save_if_new(&mut self, root: &Path) -> Result<()> {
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
    /// checkpoint under `root` (see `crate::checkpoint::store`): of the replay only the steps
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
        let extra = TrainerState {
            counters: Some(self.counters),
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
        // The store's own index of checkpoints (`latest_step`) reads the agent step here.
        m.counters
            .insert("env_steps".into(), self.counters.env_steps);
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
        Self::resume_with_options(dir, env, masker, device, edit, ResumeOptions::default())
    }

    /// [`Trainer::resume_with`] from the newest checkpoint under `dir` that verifies (each file
    /// against its checksum; see [`checkpoint::store::open_newest_good`]), with `opts` for a
    /// damaged replay segment. [`Trainer::resume_report`] says what was found.
    pub fn resume_with_options(
        dir: &Path,
        env: Box<dyn Env>,
        masker: Box<dyn MotionMasker>,
        device: Device,
        edit: impl FnOnce(&Config) -> Result<Config>,
        opts: ResumeOptions,
    ) -> Result<Self> {
        let (at, manifest, tensors, skipped) =
            checkpoint::store::open_newest_good(dir, Device::Cpu)?;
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
        let state: TrainerState = serde_json::from_value(manifest.extra.clone())
            .map_err(|e| ck(format!("trainer state: {e}")))?;
        if env.action_space() != state.action_space {
            return Err(ck(format!(
                "environment action space {:?} differs from the checkpoint's {:?}",
                env.action_space(),
                state.action_space
            )));
        }
        if let Some((key, was, now)) =
            crate::config::first_difference(&state.env_protocol, &env.protocol())
        {
            return Err(ck(format!(
                "the environment differs from the checkpoint's: `{key}` is {now}, the checkpoint's {was}"
            )));
        }
        let mut t = Self::new(cfg, env, masker, device)?;
        t.agent.load_state(&tensors)?;
        t.counters = state.counters.unwrap_or_else(|| {
            // Written before the trainer state held the counters.
            let counter = |k: &str| manifest.counters.get(k).copied().unwrap_or(0);
            Counters {
                env_steps: counter("env_steps"),
                updates: counter("updates"),
                episodes: counter("episodes"),
                pretrained: counter("pretrained") == 1,
                skipped_updates: counter("skipped_updates"),
            }
        });
        t.policy_rng = Rng::from_state(&state.policy_rng);
        t.train_rng = Rng::from_state(&state.train_rng);
        t.env_rng = Rng::from_state(&state.env_rng);
        t.eval_rng = Rng::from_state(&state.eval_rng);
        t.schedule.debt = state.debt;
        t.schedule.pretrained = t.counters.pretrained;
        t.recent_returns = state.recent_returns.clone();
        t.nonfinite_streak = state.nonfinite_streak;
        t.saved_at = Some((at.root.clone(), t.counters.env_steps));
        let replay_lost = t.restore_replay(&at, &manifest, &tensors, opts)?;
        t.restore_episode(&state, &tensors, device)?;
        let step = t.counters.env_steps;
        let newest = skipped
            .iter()
            .filter_map(|s| checkpoint::store::step_of(&s.name))
            .max()
            .unwrap_or(step);
        t.resumed = Some(ResumeReport {
            dir: at.dir.clone(),
            step,
            steps_lost: newest.saturating_sub(step),
            skipped,
            replay_lost,
            verified: manifest.verified(),
        });
        Ok(t)
    }

    /// The replay of the checkpoint: its segments (format 2) or its rows (format 1).
    fn restore_replay(
        &mut self,
        at: &Located,
        manifest: &Manifest,
        tensors: &Loaded,
        opts: ResumeOptions,
    ) -> Result<Vec<segments::Lost>> {
        self.replay = Replay::new(self.cfg.train.replay, self.space.dim() as usize)?;
        let mut lost = Vec::new();
        match &manifest.replay {
            Some(ix) => {
                lost = segments::read_allowing_loss(
                    &at.root,
                    ix,
                    &mut self.replay,
                    opts.allow_replay_loss,
                )?;
                // After a loss the next checkpoint writes the replay afresh: no later index may
                // list the lost segments.
                self.saved_replay = lost.is_empty().then(|| (at.root.clone(), ix.clone()));
            }
            // Format 1: the whole replay inside the tensor file.
            None if tensors.contains("replay/frames") => {
                self.replay.push_rows(tensors, "replay/", 0)?;
                self.replay
                    .set_added(tensors.i64s("replay/added", 1)?[0].max(0) as u64)?;
            }
            None => {}
        }
        Ok(lost)
    }

    /// The episode in progress, where the environment and masker restore their snapshots;
    /// otherwise a new episode.
    fn restore_episode(
        &mut self,
        state: &TrainerState,
        tensors: &Loaded,
        device: Device,
    ) -> Result<()> {
        let snapshot = |v: &Option<serde_json::Value>| -> Result<Option<serde_json::Value>> {
            v.as_ref().map(|v| bulk::join(v, tensors)).transpose()
        };
        let restored = match (snapshot(&state.env)?, snapshot(&state.masker)?) {
            (Some(e), Some(m)) => self.env.restore(&e).is_ok() && self.masker.restore(&m).is_ok(),
            _ => false,
        };
        if !restored {
            // The episode Trainer::new started was dropped with its replay; start it again
            // so that its first step is stored with is_first (and never joins the old data).
            return self.start_episode();
        }
        let frame = tensors.checked("trainer/frame", Kind::Uint8, &[FRAME_BYTES as i64])?;
        self.frame = Vec::<u8>::try_from(frame)?;
        self.first = state.first;
        self.ep_return = state.ep_return;
        self.ep_len = state.ep_len;
        self.carry = None;
        if state.has_carry {
            let r = &self.cfg.wm.rssm;
            let get = |k: &str, shape: &[i64]| -> Result<Tensor> {
                Ok(tensors.checked(k, Kind::Float, shape)?.to_device(device))
            };
            self.carry = Some(ActCarry {
                state: RssmState {
                    deter: get("trainer/carry/deter", &[1, r.deter])?,
                    stoch: get("trainer/carry/stoch", &[1, r.z_num * r.z_class])?,
                    logits: get("trainer/carry/logits", &[1, r.z_num, r.z_class])?,
                },
                action: get("trainer/carry/action", &[1, self.space.dim()])?,
            });
        }
        Ok(())
    }
}
