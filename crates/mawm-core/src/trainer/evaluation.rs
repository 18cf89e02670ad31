//! Evaluation (spec §2.7): episodes of the agent (the actor's mode, posteriors sampled), of a
//! deployable [`Policy`], or of a uniform random policy (the baseline), all through one episode
//! loop. Each episode's reset seed comes from the given random stream.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use tch::Device;

use crate::agent::policy::Policy;
use crate::agent::{ActCarry, Agent};
use crate::env::frame_tensor;
use crate::env::space::ActionSpace;
use crate::env::{Action, Env};
use crate::error::{MawmError, Result};
use crate::rng::Rng;

/// Returns of a set of evaluation episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EvalStats {
    /// Episodes evaluated.
    pub episodes: usize,
    /// Mean return.
    pub mean: f64,
    /// Median return.
    pub median: f64,
    /// Standard deviation of the returns.
    pub std: f64,
    /// Every episode's return.
    pub returns: Vec<f64>,
}

impl EvalStats {
    /// The statistics of `returns`.
    pub fn from_returns(returns: Vec<f64>) -> Self {
        let n = returns.len().max(1) as f64;
        let mean = returns.iter().sum::<f64>() / n;
        let std = (returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
        let mut s = returns.clone();
        s.sort_by(f64::total_cmp);
        let median = if s.is_empty() {
            0.0
        } else if s.len() % 2 == 1 {
            s[s.len() / 2]
        } else {
            (s[s.len() / 2 - 1] + s[s.len() / 2]) / 2.0
        };
        Self {
            episodes: returns.len(),
            mean,
            median,
            std,
            returns,
        }
    }
}

/// The seed of the evaluation environment (and of the random baseline) for a run with training
/// seed `seed`: a fixed offset, so evaluation episodes never replay the training episodes.
pub fn eval_seed(seed: u64) -> u64 {
    seed.wrapping_add(1_000_003)
}

/// `episodes` episodes on `env`; `act(frame, first, rng)` chooses each action (`first`: the
/// episode's first frame). Frames and steps are checked.
pub fn run_episodes(
    env: &mut dyn Env,
    episodes: usize,
    rng: &mut Rng,
    mut act: impl FnMut(&[u8], bool, &mut Rng) -> Result<Action>,
) -> Result<EvalStats> {
    let mut returns = Vec::with_capacity(episodes);
    for _ in 0..episodes {
        let mut frame = env.reset(Some(rng.next_u64()))?;
        let mut first = true;
        let mut total = 0.0;
        loop {
            crate::env::check_frame(&frame)?;
            let action = act(&frame, first, rng)?;
            let s = env.step(&action)?;
            crate::env::check_step(&s)?;
            total += s.reward as f64;
            first = false;
            let last = s.is_last();
            frame = s.frame;
            if last {
                break;
            }
        }
        returns.push(total);
    }
    Ok(EvalStats::from_returns(returns))
}

/// Episodes of `agent`: the actor's mode, filtering with sampled posteriors (from `rng`).
pub fn evaluate_agent(
    agent: &Agent,
    env: &mut dyn Env,
    episodes: usize,
    rng: &mut Rng,
) -> Result<EvalStats> {
    let space = agent.action_space().clone();
    let mut carry: Option<ActCarry> = None;
    run_episodes(env, episodes, rng, |frame, first, rng| {
        if first {
            carry = None;
        }
        let (a, c) = agent.act(&frame_tensor(frame), &[first], carry.as_ref(), false, rng);
        carry = Some(c);
        Ok(Action::from_vec(
            &Vec::<f32>::try_from(a.squeeze_dim(0).to_device(Device::Cpu))?,
            &space,
        ))
    })
}

/// Episodes of a deployable policy (reset at each episode; its own sampling stream).
pub fn evaluate_policy(
    policy: &mut Policy,
    env: &mut dyn Env,
    episodes: usize,
    rng: &mut Rng,
) -> Result<EvalStats> {
    if env.action_space() != *policy.action_space() {
        return Err(MawmError::Config(format!(
            "the policy acts in {:?}, the environment's action space is {:?}",
            policy.action_space(),
            env.action_space()
        )));
    }
    run_episodes(env, episodes, rng, |frame, first, _| {
        if first {
            policy.reset();
        }
        policy.act(frame)
    })
}

/// Episodes of a uniform random policy (the comparison baseline).
pub fn evaluate_random(env: &mut dyn Env, episodes: usize, rng: &mut Rng) -> Result<EvalStats> {
    let space = env.action_space();
    run_episodes(env, episodes, rng, |_, _, rng| {
        Ok(match &space {
            ActionSpace::Discrete { n } => Action::Discrete(rng.below(*n as u64) as usize),
            ActionSpace::Continuous { low, .. } => Action::Continuous(
                (0..low.len())
                    .map(|_| (2.0 * rng.unit() - 1.0) as f32)
                    .collect(),
            ),
        })
    })
}
