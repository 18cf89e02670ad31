//! The benchmark protocols the paper trains and evaluates the `paper` preset with (§4.1, §4.2):
//! Atari 100k = 100k agent steps (400k frames, action repeat 4) and a final evaluation of 100
//! episodes; DeepMind Control = 500k agent steps (1M frames, action repeat 2) and 10 final
//! evaluation episodes (spec §2.7).

use serde::{Deserialize, Serialize};

use crate::trainer::config::TrainConfig;

/// A benchmark suite with a protocol of its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Suite {
    /// Atari 100k (paper §4.1).
    Atari100k,
    /// The DeepMind Control Suite (paper §4.2).
    Dmc,
}

/// What a suite's protocol fixes: the agent-step budget and the final evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Protocol {
    /// The benchmark suite.
    pub suite: Suite,
    /// Agent steps, prefill included.
    pub steps: u64,
    /// Episodes of the evaluation at the end of training (periodic ones keep
    /// `train.eval_episodes`: they are for monitoring).
    pub final_eval_episodes: usize,
}

impl Protocol {
    /// §4.2: "evaluated by conducting 100 evaluation episodes at the end of training".
    pub const ATARI_100K: Protocol = Protocol {
        suite: Suite::Atari100k,
        steps: 100_000,
        final_eval_episodes: 100,
    };
    /// §4.1: "the number of environment steps is 1M, which amounts to 500k interactions".
    pub const DMC: Protocol = Protocol {
        suite: Suite::Dmc,
        steps: 500_000,
        final_eval_episodes: 10,
    };

    /// The paper's protocol of `suite`.
    pub fn of(suite: Suite) -> Self {
        match suite {
            Suite::Atari100k => Self::ATARI_100K,
            Suite::Dmc => Self::DMC,
        }
    }

    /// Sets the keys this protocol fixes.
    pub fn apply(&self, t: &mut TrainConfig) {
        t.steps = self.steps;
        t.final_eval_episodes = self.final_eval_episodes;
    }

    /// The keys of `t` that differ from this protocol (overridden after it was applied).
    pub fn overridden(&self, t: &TrainConfig) -> Vec<String> {
        let mut v = Vec::new();
        if t.steps != self.steps {
            v.push(format!(
                "train.steps = {} (protocol: {})",
                t.steps, self.steps
            ));
        }
        if t.final_evaluation_episodes() != self.final_eval_episodes {
            v.push(format!(
                "train.final_eval_episodes = {} (protocol: {})",
                t.final_evaluation_episodes(),
                self.final_eval_episodes
            ));
        }
        v
    }

    /// The suite's name: `Atari 100k`, `DeepMind Control`.
    pub fn name(&self) -> &'static str {
        match self.suite {
            Suite::Atari100k => "Atari 100k",
            Suite::Dmc => "DeepMind Control",
        }
    }

    /// For people: `Atari 100k (100000 agent steps, final evaluation of 100 episodes)`.
    pub fn describe(&self) -> String {
        format!(
            "{} ({} agent steps, final evaluation of {} episodes)",
            self.name(),
            self.steps,
            self.final_eval_episodes
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn applying_sets_the_budget_and_the_final_evaluation_and_reports_overrides() {
        let mut t = TrainConfig {
            steps: 5,
            ..TrainConfig::default()
        };
        Protocol::DMC.apply(&mut t);
        assert_eq!((t.steps, t.final_evaluation_episodes()), (500_000, 10));
        assert!(Protocol::DMC.overridden(&t).is_empty());
        t.steps = 1000;
        let o = Protocol::DMC.overridden(&t);
        assert_eq!(o.len(), 1);
        assert!(o[0].starts_with("train.steps = 1000"), "{o:?}");
        Protocol::ATARI_100K.apply(&mut t);
        assert_eq!(t.final_evaluation_episodes(), 100);
        // Periodic evaluations keep their own count.
        assert_eq!(t.eval_episodes, TrainConfig::default().eval_episodes);
    }
}
