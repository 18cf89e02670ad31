//! Action spaces: what the agent outputs and how the world model reads an action.

use serde::{Deserialize, Serialize};

/// The action space of an environment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionSpace {
    /// `n` discrete actions, fed to the model one-hot (Atari: the minimal action set).
    Discrete {
        /// How many actions there are.
        n: usize,
    },
    /// A box; the agent acts in [−1, 1]^dim and the environment maps that affinely onto
    /// [low, high] (DeepMind Control).
    Continuous {
        /// Each dimension's lower bound.
        low: Vec<f32>,
        /// Each dimension's upper bound.
        high: Vec<f32>,
    },
}

impl ActionSpace {
    /// Width A of the action vector the world model consumes.
    pub fn dim(&self) -> i64 {
        match self {
            ActionSpace::Discrete { n } => *n as i64,
            ActionSpace::Continuous { low, .. } => low.len() as i64,
        }
    }

    /// Whether actions are discrete.
    pub fn is_discrete(&self) -> bool {
        matches!(self, ActionSpace::Discrete { .. })
    }
}
