//! AdamW on plain tensors with global-norm gradient clipping and a state that can be saved
//! and restored (tch's own optimisers cannot export their moments).
//!
//! Update (Loshchilov & Hutter; PyTorch's `AdamW`), for each parameter p with gradient g at
//! step t: p ← p − lr·wd·p; m ← β1·m + (1 − β1)·g; v ← β2·v + (1 − β2)·g²;
//! p ← p − lr·(m / (1 − β1^t)) / (√(v / (1 − β2^t)) + ε).

use std::collections::HashMap;

use serde::{Deserialize, Serialize};
use tch::{nn::VarStore, Kind, Tensor};

use crate::error::{MawmError, Result};

/// Optimiser settings. `Default` is the world model's (Table 8: AdamW, lr 1e-4, ε 1e-8,
/// betas (0.9, 0.999), clipping 1000; weight decay 0.01 as spec §4.7 resolves).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimConfig {
    pub lr: f64,
    pub eps: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub weight_decay: f64,
    /// Global gradient-norm clipping threshold; `None` disables clipping.
    pub clip: Option<f64>,
}

impl Default for OptimConfig {
    fn default() -> Self {
        Self {
            lr: 1e-4,
            eps: 1e-8,
            beta1: 0.9,
            beta2: 0.999,
            weight_decay: 0.01,
            clip: Some(1000.0),
        }
    }
}

impl OptimConfig {
    /// Actor and critic (spec §5.7): Adam lr 3e-5, ε 1e-5, clipping 100, no weight decay.
    pub fn actor_critic() -> Self {
        Self {
            lr: 3e-5,
            eps: 1e-5,
            weight_decay: 0.0,
            clip: Some(100.0),
            ..Self::default()
        }
    }
}

/// What one optimiser step saw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepStats {
    /// Global L2 norm of all gradients before clipping.
    pub grad_norm: f64,
}

struct Slot {
    name: String,
    param: Tensor,
    m: Tensor,
    v: Tensor,
}

/// AdamW over a fixed, named list of parameters.
pub struct AdamW {
    pub cfg: OptimConfig,
    slots: Vec<Slot>,
    step: i64,
}

impl AdamW {
    /// Over every trainable variable of `vs`, named as in the var store.
    pub fn new(vs: &VarStore, cfg: OptimConfig) -> Self {
        let mut vars: Vec<(String, Tensor)> = vs
            .variables()
            .into_iter()
            .filter(|(_, t)| t.requires_grad())
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        Self::from_vars(vars, cfg)
    }

    /// Over an explicit list of (name, parameter); parameters must require gradients.
    pub fn from_vars(vars: Vec<(String, Tensor)>, cfg: OptimConfig) -> Self {
        let slots = vars
            .into_iter()
            .map(|(name, param)| {
                let m = param.zeros_like().detach();
                let v = param.zeros_like().detach();
                Slot { name, param, m, v }
            })
            .collect();
        Self {
            cfg,
            slots,
            step: 0,
        }
    }

    /// Number of steps taken.
    pub fn steps(&self) -> i64 {
        self.step
    }

    /// Clears every parameter's gradient.
    pub fn zero_grad(&mut self) {
        for s in &mut self.slots {
            let mut g = s.param.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
    }

    /// Global L2 norm of the current gradients.
    pub fn grad_norm(&self) -> f64 {
        let mut total = 0.0;
        for s in &self.slots {
            let g = s.param.grad();
            if g.defined() {
                total += g.square().sum(Kind::Double).double_value(&[]);
            }
        }
        total.sqrt()
    }

    /// Scales all gradients by min(1, max_norm / (norm + 1e-6)) (PyTorch's `clip_grad_norm_`);
    /// returns the norm before clipping.
    pub fn clip_grad_norm(&mut self, max_norm: f64) -> f64 {
        let norm = self.grad_norm();
        let coef = max_norm / (norm + 1e-6);
        if coef < 1.0 {
            for s in &mut self.slots {
                let mut g = s.param.grad();
                if g.defined() {
                    let _ = g.g_mul_scalar_(coef);
                }
            }
        }
        norm
    }

    /// Clips (if configured) and applies one AdamW update with the current gradients.
    pub fn step(&mut self) -> StepStats {
        let grad_norm = match self.cfg.clip {
            Some(c) => self.clip_grad_norm(c),
            None => self.grad_norm(),
        };
        self.step += 1;
        let OptimConfig {
            lr,
            eps,
            beta1,
            beta2,
            weight_decay,
            ..
        } = self.cfg;
        let bc1 = 1.0 - beta1.powi(self.step as i32);
        let bc2 = 1.0 - beta2.powi(self.step as i32);
        tch::no_grad(|| {
            for s in &mut self.slots {
                let g = s.param.grad();
                if !g.defined() {
                    continue;
                }
                if weight_decay != 0.0 {
                    let _ = s.param.g_mul_scalar_(1.0 - lr * weight_decay);
                }
                let _ = s.m.g_mul_scalar_(beta1);
                let _ = s.m.g_add_(&(&g * (1.0 - beta1)));
                let _ = s.v.g_mul_scalar_(beta2);
                let _ = s.v.g_add_(&(g.square() * (1.0 - beta2)));
                let denom = (&s.v / bc2).sqrt() + eps;
                let update = (&s.m / bc1) / denom * lr;
                let _ = s.param.g_sub_(&update);
            }
        });
        StepStats { grad_norm }
    }

    /// Zeroes gradients, back-propagates `loss`, and steps.
    pub fn backward_step(&mut self, loss: &Tensor) -> StepStats {
        self.zero_grad();
        loss.backward();
        self.step()
    }

    /// The optimiser state as named tensors: `m/<param>`, `v/<param>` and `step`.
    pub fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.slots.len() + 1);
        for s in &self.slots {
            out.push((format!("m/{}", s.name), s.m.shallow_clone()));
            out.push((format!("v/{}", s.name), s.v.shallow_clone()));
        }
        out.push(("step".to_string(), Tensor::from_slice(&[self.step])));
        out
    }

    /// Restores a state written by [`AdamW::state_tensors`]; every parameter must be present
    /// with the same shape.
    pub fn load_state(&mut self, state: &HashMap<String, Tensor>) -> Result<()> {
        let get = |key: &str| -> Result<&Tensor> {
            state
                .get(key)
                .ok_or_else(|| MawmError::Shape(format!("optimiser state lacks `{key}`")))
        };
        for s in &mut self.slots {
            for (which, dst) in [("m", &mut s.m), ("v", &mut s.v)] {
                let key = format!("{which}/{}", s.name);
                let src = get(&key)?;
                if src.size() != dst.size() {
                    return Err(MawmError::Shape(format!(
                        "optimiser state `{key}` has shape {:?}, parameter has {:?}",
                        src.size(),
                        dst.size()
                    )));
                }
                tch::no_grad(|| dst.f_copy_(src))?;
            }
        }
        self.step = get("step")?.int64_value(&[0]);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{nn, Device};

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() < tol, "{a} vs {b}");
    }

    /// Two AdamW steps on f(w) = ½·Σ c_i w_i², worked out by hand (lr 0.1, β 0.9/0.999,
    /// ε 1e-8, wd 0.1). With w = (1, −2), c = (1, 3): g₁ = (1, −6).
    /// Step 1: decay w ← w·(1 − 0.01) = (0.99, −1.98); m̂ = g, v̂ = g² → update = lr·sign(g)
    ///   ⇒ w = (0.89, −1.88).
    /// Step 2: g₂ = (0.89, −5.64); m = 0.9·0.1·g₁ + 0.1·g₂ = (0.179, −1.104); bias 0.19 →
    ///   m̂ = (0.942105, −5.810526); v = 0.999·0.001·g₁² + 0.001·g₂² = (0.0017911, 0.0677736);
    ///   bias 0.001999 → v̂ = (0.895998, 33.903752), √ = (0.946572, 5.822693);
    ///   w ← w·0.99 − 0.1·m̂/√v̂ = (0.881100 − 0.099528, −1.861200 + 0.099791)
    ///   = (0.781572, −1.761409).
    #[test]
    fn two_steps_by_hand() {
        let vs = nn::VarStore::new(Device::Cpu);
        let w = vs
            .root()
            .var_copy("w", &Tensor::from_slice(&[1.0f32, -2.0]));
        let c = Tensor::from_slice(&[1.0f32, 3.0]);
        let cfg = OptimConfig {
            lr: 0.1,
            weight_decay: 0.1,
            clip: None,
            ..OptimConfig::default()
        };
        let mut opt = AdamW::new(&vs, cfg);
        for _ in 0..2 {
            let loss = (&c * w.square()).sum(Kind::Float) * 0.5;
            opt.backward_step(&loss);
        }
        close(w.double_value(&[0]), 0.781572, 2e-6);
        close(w.double_value(&[1]), -1.761409, 2e-6);
        assert_eq!(opt.steps(), 2);
    }

    #[test]
    fn clipping_scales_to_the_global_norm() {
        let vs = nn::VarStore::new(Device::Cpu);
        let a = vs.root().var_copy("a", &Tensor::from_slice(&[0.0f32, 0.0]));
        let b = vs.root().var_copy("b", &Tensor::from_slice(&[0.0f32]));
        let mut opt = AdamW::new(
            &vs,
            OptimConfig {
                clip: Some(1.0),
                ..OptimConfig::default()
            },
        );
        // Gradients (3, 0) and (4): global norm 5.
        let loss = (&a * Tensor::from_slice(&[3.0f32, 0.0])).sum(Kind::Float)
            + (&b * 4.0).sum(Kind::Float);
        opt.zero_grad();
        loss.backward();
        let norm = opt.clip_grad_norm(1.0);
        close(norm, 5.0, 1e-6);
        close(opt.grad_norm(), 1.0, 1e-5);
        close(a.grad().double_value(&[0]), 0.6, 1e-5);
        close(b.grad().double_value(&[0]), 0.8, 1e-5);
    }

    #[test]
    fn state_round_trip_continues_identically() {
        let run = |split: bool| -> Vec<f32> {
            let vs = nn::VarStore::new(Device::Cpu);
            let w = vs
                .root()
                .var_copy("w", &Tensor::from_slice(&[1.0f32, -2.0, 0.5]));
            let mut opt = AdamW::new(
                &vs,
                OptimConfig {
                    lr: 0.05,
                    ..OptimConfig::default()
                },
            );
            let loss_of = |w: &Tensor| {
                (w.square() * Tensor::from_slice(&[1.0f32, 2.0, 3.0])).sum(Kind::Float)
            };
            for _ in 0..3 {
                opt.backward_step(&loss_of(&w));
            }
            if !split {
                for _ in 0..3 {
                    opt.backward_step(&loss_of(&w));
                }
                return Vec::try_from(&w).unwrap();
            }
            let state: HashMap<String, Tensor> = opt
                .state_tensors()
                .into_iter()
                .map(|(k, t)| (k, t.copy()))
                .collect();
            let saved_w = w.detach().copy();
            // A fresh parameter and optimiser, restored from the saved state.
            let vs2 = nn::VarStore::new(Device::Cpu);
            let w2 = vs2.root().var_copy("w", &saved_w);
            let mut opt2 = AdamW::new(
                &vs2,
                OptimConfig {
                    lr: 0.05,
                    ..OptimConfig::default()
                },
            );
            opt2.load_state(&state).unwrap();
            assert_eq!(opt2.steps(), 3);
            for _ in 0..3 {
                opt2.backward_step(&loss_of(&w2));
            }
            Vec::try_from(&w2).unwrap()
        };
        assert_eq!(run(false), run(true));
    }

    #[test]
    fn load_state_rejects_missing_or_misshaped() {
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = vs.root().var_copy("w", &Tensor::from_slice(&[1.0f32, 2.0]));
        let mut opt = AdamW::new(&vs, OptimConfig::default());
        let mut st: HashMap<String, Tensor> = HashMap::new();
        assert!(opt.load_state(&st).is_err());
        st.insert("m/w".into(), Tensor::zeros([3], (Kind::Float, Device::Cpu)));
        st.insert("v/w".into(), Tensor::zeros([2], (Kind::Float, Device::Cpu)));
        st.insert("step".into(), Tensor::from_slice(&[1i64]));
        let err = opt.load_state(&st).unwrap_err().to_string();
        assert!(err.contains("m/w"), "{err}");
    }
}
