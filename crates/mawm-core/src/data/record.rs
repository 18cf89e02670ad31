//! Recording episodes of an environment into a dataset: act (at random, or with a trained
//! agent), step, mask each frame as training does, store — whole episodes only.

use tch::Device;

use super::writer::DatasetWriter;
use crate::agent::Agent;
use crate::env::motion::MotionMasker;
use crate::env::space::ActionSpace;
use crate::env::{check_frame, check_step, frame_tensor, Action, Env};
use crate::error::{MawmError, Result};
use crate::replay::Transition;
use crate::rng::Rng;

/// Who chooses the actions.
pub enum Actor<'a> {
    /// Uniformly random actions (discrete), or uniform in [−1, 1] per dimension (continuous).
    Random,
    /// A trained agent's policy, sampling its actions as it does while collecting.
    Agent(&'a Agent),
}

/// How a call to [`record`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Recorded {
    /// The target was reached; the dataset is complete.
    Complete,
    /// `stop` said to stop: the whole episodes so far are written, the one under way dropped;
    /// recording again with the same settings continues.
    Stopped,
}

fn random_action(space: &ActionSpace, rng: &mut Rng) -> Action {
    match space {
        ActionSpace::Discrete { n } => Action::Discrete(rng.below(*n as u64) as usize),
        ActionSpace::Continuous { low, .. } => Action::Continuous(
            (0..low.len())
                .map(|_| (2.0 * rng.unit() - 1.0) as f32)
                .collect(),
        ),
    }
}

/// Records episodes of `env` into `writer` until it has its target, calling `progress` with
/// the agent steps so far after each step. Episode k's environment seed and the policy's draws
/// come from the recording's seed and k alone, so a recording continued after an interruption
/// holds the same episodes as one that never stopped.
pub fn record(
    env: &mut dyn Env,
    masker: &mut dyn MotionMasker,
    actor: &Actor<'_>,
    writer: &mut DatasetWriter,
    stop: &dyn Fn() -> bool,
    progress: &mut dyn FnMut(u64),
) -> Result<Recorded> {
    let space = env.action_space();
    if space != writer.manifest().header.action_space {
        return Err(MawmError::Env(format!(
            "the environment acts in {space:?}, the dataset was recorded in {:?}",
            writer.manifest().header.action_space
        )));
    }
    let seed = writer.manifest().header.seed;
    while !writer.is_done() {
        let k = writer.episodes();
        let root = Rng::new(seed).fork(&format!("episode {k}"));
        let mut policy_rng = root.fork("policy");
        let frame = env.reset(Some(root.fork("env").next_u64()))?;
        check_frame(&frame)?;
        masker.reset(&frame)?;
        writer.begin(&frame);
        let (mut frame, mut first, mut carry) = (frame, true, None);
        let base = writer.steps();
        let mut t = 0u64;
        loop {
            if stop() {
                writer.flush()?;
                return Ok(Recorded::Stopped);
            }
            let action = match actor {
                Actor::Random => random_action(&space, &mut policy_rng),
                Actor::Agent(agent) => {
                    let (a, c) = agent.act(
                        &frame_tensor(&frame),
                        &[first],
                        carry.as_ref(),
                        true,
                        &mut policy_rng,
                    );
                    carry = Some(c);
                    Action::from_vec(
                        &Vec::<f32>::try_from(a.squeeze_dim(0).to_device(Device::Cpu))?,
                        &space,
                    )
                }
            };
            let step = env.step(&action)?;
            check_step(&step)
                .map_err(|e| MawmError::Env(format!("{e} at step {} of episode {k}", t + 1)))?;
            let mask = masker.mask(&step.frame)?;
            writer.step(&Transition {
                frame: &step.frame,
                mask: &mask,
                action: &action.to_vec(&space),
                reward: step.reward,
                is_first: false,
                is_terminal: step.terminated,
                is_last: step.is_last(),
            });
            t += 1;
            progress(base + t);
            if step.is_last() {
                break;
            }
            frame = step.frame;
            first = false;
        }
        writer.end()?;
    }
    Ok(Recorded::Complete)
}
