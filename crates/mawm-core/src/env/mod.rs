//! The one environment interface of mawm. Synthetic, Python-backed and users' own
//! environments all implement [`Env`]; [`ActionRepeat`] and [`TimeLimit`] wrap any of them.

pub mod motion;
pub mod protocol;
pub mod shift;
pub mod space;
pub mod synthetic;

use tch::Tensor;

use crate::env::space::ActionSpace;
use crate::error::{MawmError, Result};

/// Side of the square frames every environment produces (64×64 RGB, Table 8).
pub const FRAME_SIDE: usize = 64;
/// Bytes of one frame: 64·64·3, row-major, channels last (HWC), u8.
pub const FRAME_BYTES: usize = FRAME_SIDE * FRAME_SIDE * 3;

/// An action for one environment.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// One of the space's `n` actions.
    Discrete(usize),
    /// In [−1, 1]^A; the environment maps it onto its own bounds.
    Continuous(Vec<f32>),
}

impl Action {
    /// The vector the world model consumes: one-hot for discrete actions.
    pub fn to_vec(&self, space: &ActionSpace) -> Vec<f32> {
        match (self, space) {
            (Action::Discrete(i), ActionSpace::Discrete { n }) => {
                let mut v = vec![0.0; *n];
                if *i < *n {
                    v[*i] = 1.0;
                }
                v
            }
            (Action::Continuous(v), _) => v.clone(),
            (Action::Discrete(i), ActionSpace::Continuous { low, .. }) => {
                let mut v = vec![0.0; low.len()];
                if *i < v.len() {
                    v[*i] = 1.0;
                }
                v
            }
        }
    }

    /// Reads an action back from the model's vector (argmax for discrete spaces).
    pub fn from_vec(v: &[f32], space: &ActionSpace) -> Action {
        match space {
            ActionSpace::Discrete { .. } => {
                let i = v
                    .iter()
                    .enumerate()
                    .max_by(|a, b| a.1.total_cmp(b.1))
                    .map(|(i, _)| i)
                    .unwrap_or(0);
                Action::Discrete(i)
            }
            ActionSpace::Continuous { .. } => {
                Action::Continuous(v.iter().map(|x| x.clamp(-1.0, 1.0)).collect())
            }
        }
    }
}

/// The frame shape every environment gives the trainer: (64, 64, 3).
pub const FRAME_SHAPE: [usize; 3] = [FRAME_SIDE, FRAME_SIDE, 3];

/// One 64×64×3 HWC u8 frame as the (1, 3, 64, 64) u8 tensor the agent acts on.
pub fn frame_tensor(frame: &[u8]) -> Tensor {
    let s = FRAME_SIDE as i64;
    Tensor::from_slice(frame)
        .view([1, s, s, 3])
        .permute([0, 3, 1, 2])
}

/// What one environment step returns.
#[derive(Debug, Clone)]
pub struct Step {
    /// The next frame, [`FRAME_BYTES`] bytes HWC.
    pub frame: Vec<u8>,
    /// The reward of this step.
    pub reward: f32,
    /// The episode ended inside the environment (game over, failure).
    pub terminated: bool,
    /// The episode was cut by a time limit.
    pub truncated: bool,
}

impl Step {
    /// Whether the episode ended here (terminated or truncated).
    pub fn is_last(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// An episodic environment with 64×64 RGB frames.
pub trait Env: Send {
    /// The environment's action space (constant).
    fn action_space(&self) -> ActionSpace;

    /// The shape of its frames, (height, width, channels) of u8 values, HWC. The trainer and
    /// the world model take 64×64×3 ([`FRAME_SHAPE`]); an environment that states another
    /// shape is refused when the trainer is built, with both shapes in the message.
    fn frame_shape(&self) -> [usize; 3] {
        FRAME_SHAPE
    }

    /// Starts an episode; `seed` re-seeds the environment's randomness. Returns the first frame.
    fn reset(&mut self, seed: Option<u64>) -> Result<Vec<u8>>;

    /// Advances one step.
    fn step(&mut self, action: &Action) -> Result<Step>;

    /// A description of the environment and its protocol for logs (id, repeat, versions…).
    fn protocol(&self) -> serde_json::Value {
        serde_json::json!({})
    }

    /// The full state, for exact resume; `None` if the environment cannot be snapshotted
    /// (a resumed run then starts a fresh episode).
    fn snapshot(&self) -> Option<serde_json::Value> {
        None
    }

    /// Restores a state from [`Env::snapshot`].
    fn restore(&mut self, _state: &serde_json::Value) -> Result<()> {
        Err(MawmError::Env(
            "this environment cannot restore snapshots".into(),
        ))
    }
}

/// Repeats each action `repeat` times, summing rewards and stopping early at the end of an
/// episode (the Atari and DMC protocols, spec §2.2–2.3).
pub struct ActionRepeat<E> {
    inner: E,
    repeat: usize,
}

impl<E: Env> Env for ActionRepeat<E> {
    fn action_space(&self) -> ActionSpace {
        self.inner.action_space()
    }
    fn frame_shape(&self) -> [usize; 3] {
        self.inner.frame_shape()
    }
    fn reset(&mut self, seed: Option<u64>) -> Result<Vec<u8>> {
        self.inner.reset(seed)
    }
    fn step(&mut self, action: &Action) -> Result<Step> {
        let mut total = 0.0;
        let mut last = None;
        for _ in 0..self.repeat.max(1) {
            let s = self.inner.step(action)?;
            total += s.reward;
            let done = s.is_last();
            last = Some(s);
            if done {
                break;
            }
        }
        let mut s = last.ok_or_else(|| MawmError::Env("action repeat of 0".into()))?;
        s.reward = total;
        Ok(s)
    }
    fn protocol(&self) -> serde_json::Value {
        let mut p = self.inner.protocol();
        if let Some(o) = p.as_object_mut() {
            o.insert("action_repeat".into(), self.repeat.into());
        }
        p
    }
    fn snapshot(&self) -> Option<serde_json::Value> {
        self.inner.snapshot()
    }
    fn restore(&mut self, state: &serde_json::Value) -> Result<()> {
        self.inner.restore(state)
    }
}

/// Truncates episodes after `limit` steps (is_last without is_terminal).
pub struct TimeLimit<E> {
    inner: E,
    limit: usize,
    elapsed: usize,
}

impl<E> TimeLimit<E> {
    /// Wraps `inner` so that an episode is truncated after `limit` steps.
    pub fn new(inner: E, limit: usize) -> Self {
        Self {
            inner,
            limit,
            elapsed: 0,
        }
    }
}

impl<E: Env> Env for TimeLimit<E> {
    fn action_space(&self) -> ActionSpace {
        self.inner.action_space()
    }
    fn frame_shape(&self) -> [usize; 3] {
        self.inner.frame_shape()
    }
    fn reset(&mut self, seed: Option<u64>) -> Result<Vec<u8>> {
        self.elapsed = 0;
        self.inner.reset(seed)
    }
    fn step(&mut self, action: &Action) -> Result<Step> {
        let mut s = self.inner.step(action)?;
        self.elapsed += 1;
        if self.elapsed >= self.limit && !s.terminated {
            s.truncated = true;
        }
        Ok(s)
    }
    fn protocol(&self) -> serde_json::Value {
        let mut p = self.inner.protocol();
        if let Some(o) = p.as_object_mut() {
            o.insert("time_limit".into(), self.limit.into());
        }
        p
    }
    fn snapshot(&self) -> Option<serde_json::Value> {
        Some(serde_json::json!({ "elapsed": self.elapsed, "inner": self.inner.snapshot()? }))
    }
    fn restore(&mut self, state: &serde_json::Value) -> Result<()> {
        self.elapsed = state["elapsed"]
            .as_u64()
            .ok_or_else(|| MawmError::Env("bad TimeLimit snapshot".into()))?
            as usize;
        self.inner.restore(&state["inner"])
    }
}

impl Env for Box<dyn Env> {
    fn action_space(&self) -> ActionSpace {
        (**self).action_space()
    }
    fn frame_shape(&self) -> [usize; 3] {
        (**self).frame_shape()
    }
    fn reset(&mut self, seed: Option<u64>) -> Result<Vec<u8>> {
        (**self).reset(seed)
    }
    fn step(&mut self, action: &Action) -> Result<Step> {
        (**self).step(action)
    }
    fn protocol(&self) -> serde_json::Value {
        (**self).protocol()
    }
    fn snapshot(&self) -> Option<serde_json::Value> {
        (**self).snapshot()
    }
    fn restore(&mut self, state: &serde_json::Value) -> Result<()> {
        (**self).restore(state)
    }
}

/// Several environments of one kind stepped together, for collection throughput: the Python
/// bridge's subprocess workers (`mawm_py::PyVecEnv`) or [`SerialVecEnv`] for Rust environments.
/// Episodes are not reset automatically: the caller resets the environments that finished.
pub trait VecEnv: Send {
    /// How many environments step together.
    fn num_envs(&self) -> usize;
    /// The action space every environment shares.
    fn action_space(&self) -> ActionSpace;
    /// Resets environments `which[k]` with `seeds[k]`; their first frames in that order.
    fn reset(&mut self, which: &[usize], seeds: &[Option<u64>]) -> Result<Vec<Vec<u8>>>;
    /// Steps every environment with its action (`actions.len() == num_envs()`).
    fn step(&mut self, actions: &[Action]) -> Result<Vec<Step>>;
    /// A description of the environments and their protocol for logs.
    fn protocol(&self) -> serde_json::Value {
        serde_json::json!({})
    }
}

/// [`VecEnv`] over environments stepped one after the other in this thread.
pub struct SerialVecEnv<E: Env> {
    envs: Vec<E>,
}

impl<E: Env> SerialVecEnv<E> {
    /// Steps `envs` one after the other; they must share an action space.
    pub fn new(envs: Vec<E>) -> Result<Self> {
        if envs.is_empty() {
            return Err(MawmError::Env(
                "a vector environment needs at least one environment".into(),
            ));
        }
        Ok(Self { envs })
    }
}

impl<E: Env> VecEnv for SerialVecEnv<E> {
    fn num_envs(&self) -> usize {
        self.envs.len()
    }
    fn action_space(&self) -> ActionSpace {
        self.envs[0].action_space()
    }
    fn reset(&mut self, which: &[usize], seeds: &[Option<u64>]) -> Result<Vec<Vec<u8>>> {
        check_reset_args(which, seeds, self.envs.len())?;
        which
            .iter()
            .zip(seeds)
            .map(|(&i, &s)| self.envs[i].reset(s))
            .collect()
    }
    fn step(&mut self, actions: &[Action]) -> Result<Vec<Step>> {
        check_step_args(actions, self.envs.len())?;
        self.envs
            .iter_mut()
            .zip(actions)
            .map(|(e, a)| e.step(a))
            .collect()
    }
    fn protocol(&self) -> serde_json::Value {
        let mut p = self.envs[0].protocol();
        if let Some(o) = p.as_object_mut() {
            o.insert("workers".into(), self.envs.len().into());
            o.insert("vectorization".into(), "serial".into());
        }
        p
    }
}

/// Validates the arguments of [`VecEnv::step`]: one action per environment.
pub fn check_step_args(actions: &[Action], n: usize) -> Result<()> {
    if actions.len() != n {
        return Err(MawmError::Env(format!(
            "expected {n} actions, got {}",
            actions.len()
        )));
    }
    Ok(())
}

/// Validates the arguments of [`VecEnv::reset`].
pub fn check_reset_args(which: &[usize], seeds: &[Option<u64>], n: usize) -> Result<()> {
    if which.len() != seeds.len() {
        return Err(MawmError::Env(format!(
            "reset: {} environments but {} seeds",
            which.len(),
            seeds.len()
        )));
    }
    if let Some(&bad) = which.iter().find(|&&i| i >= n) {
        return Err(MawmError::Env(format!(
            "reset: environment {bad} does not exist ({n} environments)"
        )));
    }
    Ok(())
}

/// Checks a frame's size where environment data enters.
pub fn check_frame(frame: &[u8]) -> Result<()> {
    if frame.len() != FRAME_BYTES {
        return Err(MawmError::Env(format!(
            "frame has {} bytes, expected {FRAME_BYTES} (64×64×3 u8, HWC)",
            frame.len()
        )));
    }
    Ok(())
}

/// Checks what an environment step returned: the frame's size and a finite reward.
pub fn check_step(step: &Step) -> Result<()> {
    check_frame(&step.frame)?;
    if !step.reward.is_finite() {
        return Err(MawmError::Env(format!(
            "the environment returned a non-finite reward ({})",
            step.reward
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::synthetic::{DotEnv, DotKind};

    #[test]
    fn serial_vec_env_matches_separate_envs_and_checks_arguments() {
        let mut v = SerialVecEnv::new(vec![
            DotEnv::new(DotKind::Dot, 3),
            DotEnv::new(DotKind::Dot, 4),
        ])
        .unwrap();
        let (mut a, mut b) = (DotEnv::new(DotKind::Dot, 3), DotEnv::new(DotKind::Dot, 4));
        let first = v.reset(&[1, 0], &[Some(8), Some(7)]).unwrap();
        assert_eq!(first[0], b.reset(Some(8)).unwrap());
        assert_eq!(first[1], a.reset(Some(7)).unwrap());
        for t in 0..10 {
            let acts = [Action::Discrete(t % 5), Action::Discrete((t + 2) % 5)];
            let s = v.step(&acts).unwrap();
            let (sa, sb) = (a.step(&acts[0]).unwrap(), b.step(&acts[1]).unwrap());
            assert_eq!((&s[0].frame, s[0].reward), (&sa.frame, sa.reward));
            assert_eq!((&s[1].frame, s[1].reward), (&sb.frame, sb.reward));
        }
        assert_eq!(v.protocol()["workers"], 2);
        assert!(v.step(&[Action::Discrete(0)]).is_err());
        assert!(v.reset(&[2], &[None]).is_err());
        assert!(v.reset(&[0, 1], &[None]).is_err());
        assert!(SerialVecEnv::<DotEnv>::new(vec![]).is_err());
    }
}
