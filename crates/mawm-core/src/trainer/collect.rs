//! Collecting experience (Algorithm 1, lines 3–8): one agent step — act (randomly while
//! prefilling), step the environment, mask the frame, store the transition — and the start of
//! each episode.

use tch::Device;

use super::Trainer;
use crate::env::frame_tensor;
use crate::env::motion::MASK_PIXELS;
use crate::env::space::ActionSpace;
use crate::env::Action;
use crate::error::{MawmError, Result};
use crate::replay::Transition;
use crate::trainer::images;
use crate::trainer::metrics::{self, EpisodeRecord};
use crate::trainer::recorder::Recorder;

impl Trainer {
    pub(super) fn start_episode(&mut self) -> Result<()> {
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
}
