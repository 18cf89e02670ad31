//! The world model's training batch: B sequences of T steps as the replay stores them, checked
//! against the model's shapes.

use tch::{Kind, Tensor};

use crate::error::{MawmError, Result};
use crate::rng::Rng;
use crate::world_model::config::WorldModelConfig;

/// A batch of B sequences of T steps, as the replay stores them (spec §2.1).
#[derive(Debug)]
pub struct Batch {
    /// o_t, (B, T, C, H, W) u8.
    pub frames: Tensor,
    /// m_t, (B, T, H, W) in {0, 1} (any numeric kind).
    pub masks: Tensor,
    /// a_{t−1} stored at t, (B, T, A) float (one-hot for discrete actions).
    pub actions: Tensor,
    /// r_t, (B, T) float.
    pub rewards: Tensor,
    /// (B, T) in {0, 1}; 1 at index 0 of every chunk and at episode junctions.
    pub is_first: Tensor,
    /// (B, T) in {0, 1}; the continue target is 1 − is_terminal.
    pub is_terminal: Tensor,
}

impl Batch {
    /// B × T steps of random data of this shape on the CPU, for benchmarks and tests (`mawm
    /// bench update`, `examples/wm_stages`, the world-model bench, the unit tests): frames uniform in 0…255, ~3 % of mask pixels set, uniform
    /// one-hot actions over `actions` classes, standard-normal rewards, a start at each
    /// sequence's first step and no terminal.
    pub fn random(b: i64, t: i64, actions: i64, image_size: i64, rng: &mut Rng) -> Batch {
        let cpu = tch::Device::Cpu;
        let is_first = Tensor::zeros([b, t], (Kind::Float, cpu));
        let _ = is_first.narrow(1, 0, 1).fill_(1.0);
        Batch {
            frames: (rng.uniform(&[b, t, 3, image_size, image_size], cpu) * 255.0)
                .to_kind(Kind::Uint8),
            masks: rng
                .uniform(&[b, t, image_size, image_size], cpu)
                .gt(0.97)
                .to_kind(Kind::Uint8),
            actions: (rng.uniform(&[b, t], cpu) * actions as f64)
                .to_kind(Kind::Int64)
                .clamp_max(actions - 1)
                .one_hot(actions)
                .to_kind(Kind::Float),
            rewards: rng.normal(&[b, t], cpu),
            is_first,
            is_terminal: Tensor::zeros([b, t], (Kind::Float, cpu)),
        }
    }

    /// Checks shapes against the model; the message names the offending field.
    pub fn validate(&self, cfg: &WorldModelConfig, action_dim: i64) -> Result<(i64, i64)> {
        let f = self.frames.size();
        if f.len() != 5 || f[2..] != [cfg.image_channels, cfg.image_size, cfg.image_size] {
            return Err(MawmError::Shape(format!(
                "frames must be (B, T, {}, {}, {}), got {f:?}",
                cfg.image_channels, cfg.image_size, cfg.image_size
            )));
        }
        let (b, t) = (f[0], f[1]);
        let expect = |name: &str, got: Vec<i64>, want: Vec<i64>| {
            if got != want {
                Err(MawmError::Shape(format!(
                    "{name} must be {want:?}, got {got:?}"
                )))
            } else {
                Ok(())
            }
        };
        expect(
            "masks",
            self.masks.size(),
            vec![b, t, cfg.image_size, cfg.image_size],
        )?;
        expect("actions", self.actions.size(), vec![b, t, action_dim])?;
        expect("rewards", self.rewards.size(), vec![b, t])?;
        expect("is_first", self.is_first.size(), vec![b, t])?;
        expect("is_terminal", self.is_terminal.size(), vec![b, t])?;
        Ok((b, t))
    }

    /// The same batch on `device`, with float actions, rewards and flags.
    pub fn to_device(&self, device: tch::Device) -> Batch {
        Batch {
            frames: self.frames.to_device(device),
            masks: self.masks.to_device(device).to_kind(Kind::Float),
            actions: self.actions.to_device(device).to_kind(Kind::Float),
            rewards: self.rewards.to_device(device).to_kind(Kind::Float),
            is_first: self.is_first.to_device(device).to_kind(Kind::Float),
            is_terminal: self.is_terminal.to_device(device).to_kind(Kind::Float),
        }
    }
}
