//! When the trainer updates (Algorithm 1's schedule; spec §2): nothing during the `prefill`
//! random-policy steps, then `pretrain` updates at once, then `updates_per_step` per agent
//! step, a fraction carried over as debt (0.5 → one update every second step).

use crate::trainer::config::TrainConfig;

/// The update schedule's settings and its state (the state is checkpointed by the trainer).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateSchedule {
    prefill: u64,
    pretrain: u64,
    updates_per_step: f64,
    /// The pretraining burst has been run.
    pub pretrained: bool,
    /// Fractional updates owed.
    pub debt: f64,
}

impl UpdateSchedule {
    pub fn new(t: &TrainConfig) -> Self {
        Self {
            prefill: t.prefill,
            pretrain: t.pretrain,
            updates_per_step: t.updates_per_step,
            pretrained: false,
            debt: 0.0,
        }
    }

    /// Whether agent step `env_steps` (counted after it was taken) still acts randomly.
    pub fn prefilling(&self, env_steps: u64) -> bool {
        env_steps < self.prefill
    }

    /// The updates due after an agent step, now `env_steps` in all; advances the state.
    pub fn due(&mut self, env_steps: u64) -> u64 {
        if self.prefilling(env_steps) {
            return 0;
        }
        let mut n = 0;
        if !self.pretrained {
            n += self.pretrain;
            self.pretrained = true;
        }
        self.debt += self.updates_per_step;
        while self.debt >= 1.0 {
            n += 1;
            self.debt -= 1.0;
        }
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn schedule(prefill: u64, pretrain: u64, ratio: f64) -> UpdateSchedule {
        UpdateSchedule::new(&TrainConfig {
            prefill,
            pretrain,
            updates_per_step: ratio,
            ..Default::default()
        })
    }

    #[test]
    fn nothing_during_prefill_then_the_pretraining_burst_then_one_per_step() {
        let mut s = schedule(3, 5, 1.0);
        let due: Vec<u64> = (1..=6).map(|step| s.due(step)).collect();
        assert_eq!(due, [0, 0, 5 + 1, 1, 1, 1]);
        assert!(s.pretrained);
    }

    #[test]
    fn a_fractional_ratio_is_carried_as_debt() {
        let mut s = schedule(0, 0, 0.5);
        let due: Vec<u64> = (1..=6).map(|step| s.due(step)).collect();
        assert_eq!(due, [0, 1, 0, 1, 0, 1]);
        let mut s = schedule(0, 0, 2.5);
        let total: u64 = (1..=4).map(|step| s.due(step)).sum();
        assert_eq!((total, s.debt), (10, 0.0));
        // No training at all.
        let mut s = schedule(0, 0, 0.0);
        assert_eq!((1..=100).map(|step| s.due(step)).sum::<u64>(), 0);
    }

    #[test]
    fn a_resumed_schedule_goes_on_where_it_was() {
        let mut a = schedule(2, 3, 0.75);
        let before: Vec<u64> = (1..=5).map(|step| a.due(step)).collect();
        let mut b = schedule(2, 3, 0.75);
        b.pretrained = a.pretrained;
        b.debt = a.debt;
        assert_eq!(before, [0, 3, 1, 1, 1]);
        assert_eq!(
            (6..=9).map(|step| a.due(step)).collect::<Vec<_>>(),
            (6..=9).map(|step| b.due(step)).collect::<Vec<_>>()
        );
    }
}
