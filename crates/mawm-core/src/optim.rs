//! AdamW on plain tensors with global-norm gradient clipping and a state that can be saved
//! and restored (tch's own optimisers cannot export their moments).
//!
//! Update (Loshchilov & Hutter; PyTorch's `AdamW`), for each parameter p with gradient g at
//! step t: p ← p − lr·wd·p; m ← β1·m + (1 − β1)·g; v ← β2·v + (1 − β2)·g²;
//! p ← p − lr·(m / (1 − β1^t)) / (√(v / (1 − β2^t)) + ε).

use serde::{Deserialize, Serialize};
use tch::{nn::VarStore, Kind, Tensor};

use crate::checkpoint::Loaded;
use crate::error::Result;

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
    /// Global gradient-norm clipping threshold; `None` disables clipping (written `"off"` in
    /// TOML and JSON: `--set wm.optim.clip=off`).
    #[serde(with = "clip_setting")]
    pub clip: Option<f64>,
}

/// `clip` as a number, or `"off"` (also accepted: `false`, `"none"`) for no clipping. Not
/// null: a NaN from TOML arrives as null and must be refused, not read as "off".
mod clip_setting {
    use serde::{de, Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
        match v {
            Some(x) => s.serialize_f64(*x),
            None => s.serialize_str("off"),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Num(f64),
            Flag(bool),
            Word(String),
        }
        match Raw::deserialize(d) {
            Ok(Raw::Num(x)) => Ok(Some(x)),
            Ok(Raw::Flag(false)) => Ok(None),
            Ok(Raw::Word(w)) if w == "off" || w == "none" => Ok(None),
            _ => Err(de::Error::custom(
                "expected a positive clipping threshold or \"off\"",
            )),
        }
    }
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

/// What one optimiser step saw, as scalar tensors on the parameters' device (read them with
/// one batched read-back, or `double_value` where a synchronisation is fine).
#[derive(Debug)]
pub struct StepStats {
    /// Global L2 norm of all gradients before clipping (f64).
    pub(crate) grad_norm: Tensor,
    /// Whether the step was applied: the loss and the gradient norm were finite (bool). A
    /// non-finite step leaves parameters and moments exactly as they were.
    pub(crate) finite: Tensor,
}

/// A loss's gradient for one optimiser, flat (see [`AdamW::flat_grad`]).
pub struct FlatGrad {
    /// All parameters' gradients concatenated in the optimiser's order.
    pub(crate) flat: Tensor,
    /// Whether the loss depends on each parameter.
    pub(crate) used: Vec<bool>,
}

struct Slot {
    name: String,
    param: Tensor,
}

/// AdamW over a fixed, named list of parameters.
///
/// The moments of all parameters live in two flat buffers, so an update is a handful of
/// tensor ops whatever the number of parameters: gradients come from
/// [`Tensor::run_backward`] for exactly this optimiser's parameters (nothing accumulates in
/// `.grad`, nothing else receives a gradient), are concatenated once, and the global norm,
/// clipping and the moment updates run on the flat vector.
pub struct AdamW {
    pub(crate) cfg: OptimConfig,
    slots: Vec<Slot>,
    sizes: Vec<i64>,
    /// First and second moments of all parameters, concatenated in slot order.
    m: Tensor,
    v: Tensor,
    /// The last step's (unclipped) gradient, flat; empty before the first step.
    last_grad: Option<Tensor>,
    /// Per-parameter learning-rate multipliers (1 for all but the parameters given to
    /// [`AdamW::scale_lr`]); `None` while all are 1.
    lr_scale: Option<(Vec<f64>, Tensor)>,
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

    /// Over an explicit list of (name, parameter); parameters must require gradients and share
    /// one device.
    pub fn from_vars(vars: Vec<(String, Tensor)>, cfg: OptimConfig) -> Self {
        let sizes: Vec<i64> = vars.iter().map(|(_, t)| t.numel() as i64).collect();
        let total: i64 = sizes.iter().sum();
        let device = vars
            .first()
            .map(|(_, t)| t.device())
            .unwrap_or(tch::Device::Cpu);
        let zeros = || Tensor::zeros([total], (Kind::Float, device));
        let slots = vars
            .into_iter()
            .map(|(name, param)| Slot { name, param })
            .collect();
        Self {
            cfg,
            slots,
            sizes,
            m: zeros(),
            v: zeros(),
            last_grad: None,
            lr_scale: None,
            step: 0,
        }
    }

    /// Multiplies the learning rate (and so the weight-decay step) of every parameter whose
    /// name starts with `prefix` by `factor`; returns how many parameters matched.
    pub fn scale_lr(&mut self, prefix: &str, factor: f64) -> usize {
        let mut per: Vec<f64> = match &self.lr_scale {
            Some((v, _)) => v.clone(),
            None => vec![1.0; self.slots.len()],
        };
        let mut hits = 0;
        for (i, s) in self.slots.iter().enumerate() {
            if s.name.starts_with(prefix) {
                per[i] *= factor;
                hits += 1;
            }
        }
        if per.iter().all(|f| *f == 1.0) {
            self.lr_scale = None;
            return hits;
        }
        let parts: Vec<Tensor> = per
            .iter()
            .zip(&self.sizes)
            .map(|(f, n)| Tensor::full([*n], *f, (Kind::Float, self.m.device())))
            .collect();
        self.lr_scale = Some((per, Tensor::cat(&parts, 0)));
        hits
    }

    /// Number of steps taken.
    pub fn steps(&self) -> i64 {
        self.step
    }

    fn params(&self) -> Vec<&Tensor> {
        self.slots.iter().map(|s| &s.param).collect()
    }

    /// Gradients of `loss` for this optimiser's parameters, concatenated, and which
    /// parameters `loss` depends on at all (the others get zeros here and are left untouched
    /// by [`AdamW::step_with`], as PyTorch skips parameters without a gradient).
    pub fn flat_grad(&self, loss: &Tensor) -> FlatGrad {
        let grads = Tensor::run_backward(&[loss], &self.params(), false, false);
        let used: Vec<bool> = grads.iter().map(|g| g.defined()).collect();
        let flat: Vec<Tensor> = grads
            .iter()
            .zip(&self.slots)
            .map(|(g, s)| {
                if g.defined() {
                    g.reshape([-1])
                } else {
                    s.param.zeros_like().detach().reshape([-1])
                }
            })
            .collect();
        FlatGrad {
            flat: Tensor::cat(&flat, 0),
            used,
        }
    }

    /// The flat tensor `flat` split into one tensor per parameter, shaped like it.
    fn unflatten(&self, flat: &Tensor) -> Vec<Tensor> {
        flat.split_with_sizes(&self.sizes, 0)
            .into_iter()
            .zip(&self.slots)
            .map(|(t, s)| t.view_as(&s.param))
            .collect()
    }

    /// The last step's gradients (before clipping) by parameter name; empty before the first
    /// step.
    pub fn last_grads(&self) -> Vec<(String, Tensor)> {
        match &self.last_grad {
            Some(g) => self
                .slots
                .iter()
                .map(|s| s.name.clone())
                .zip(self.unflatten(g))
                .collect(),
            None => Vec::new(),
        }
    }

    /// Clips `grad` (flat) to the configured global norm (PyTorch's `clip_grad_norm_`: scale
    /// by min(1, max_norm / (norm + 1e-6))) and applies one AdamW update with it — only if
    /// `finite` (a bool scalar, e.g. "the loss is finite") holds and the gradient norm is
    /// finite; otherwise parameters and moments are left exactly as they were. Nothing here
    /// waits for the device: the clipping factor and the guard stay tensors.
    pub fn step_with(&mut self, grad: FlatGrad, finite: &Tensor) -> StepStats {
        let FlatGrad { flat: grad, used } = grad;
        // Squares summed in f64: a float `norm()` over ~10⁶ entries drifts by ~1e-4 relative.
        let norm = grad.square().sum(Kind::Double).sqrt();
        let ok = finite.logical_and(&norm.isfinite());
        let g = match self.cfg.clip {
            // coef = min(1, c / (norm + 1e-6)); g·1 is g exactly when no clipping is due.
            Some(c) => {
                &grad
                    * ((&norm + 1e-6).reciprocal() * c)
                        .clamp_max(1.0)
                        .to_kind(Kind::Float)
            }
            None => grad.shallow_clone(),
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
            let m = self.m.lerp(&g, 1.0 - beta1);
            let v = (&self.v * beta2).addcmul(&(&g * (1.0 - beta2)), &g);
            // Moments of parameters the loss does not touch stay as they were (PyTorch skips
            // parameters without a gradient); so do all moments of a non-finite step.
            let keep = self.keep_mask(&used, &ok);
            self.m.copy_(&m.where_self(&keep, &self.m));
            self.v.copy_(&v.where_self(&keep, &self.v));
            // lr·(m/bc1)/(√(v/bc2) + ε), the same quantity PyTorch's AdamW computes.
            let denom = (&self.v / bc2).sqrt() + eps;
            let mut update = (&self.m / denom) * (lr / bc1);
            if let Some((_, scale)) = &self.lr_scale {
                update *= scale;
            }
            // A non-finite step: decay factor 1 and a zero update (where, not ·0: NaN·0 = NaN).
            let one = Tensor::ones([], (Kind::Float, self.m.device()));
            let decay_of = |f: f64| {
                one.full_like(1.0 - lr * f * weight_decay)
                    .where_self(&ok, &one)
            };
            let decay = decay_of(1.0);
            let update = update.where_self(&keep, &update.zeros_like());
            for (i, (s, u)) in self.slots.iter().zip(self.unflatten(&update)).enumerate() {
                if !used[i] {
                    continue;
                }
                let mut p = s.param.shallow_clone();
                if weight_decay != 0.0 {
                    match &self.lr_scale {
                        Some((per, _)) if per[i] != 1.0 => {
                            let _ = p.g_mul_(&decay_of(per[i]));
                        }
                        _ => {
                            let _ = p.g_mul_(&decay);
                        }
                    }
                }
                let _ = p.g_sub_(&u);
            }
        });
        self.last_grad = Some(grad);
        StepStats {
            grad_norm: norm,
            finite: ok,
        }
    }

    /// Flat bool mask: true where a parameter received a gradient and the step is finite.
    fn keep_mask(&self, used: &[bool], ok: &Tensor) -> Tensor {
        let device = self.m.device();
        if used.iter().all(|u| *u) {
            return ok.shallow_clone();
        }
        let parts: Vec<Tensor> = used
            .iter()
            .zip(&self.sizes)
            .map(|(u, n)| {
                if *u {
                    Tensor::ones([*n], (Kind::Bool, device))
                } else {
                    Tensor::zeros([*n], (Kind::Bool, device))
                }
            })
            .collect();
        Tensor::cat(&parts, 0).logical_and(ok)
    }

    /// Undoes the step counter of a step that [`AdamW::step_with`] did not apply (the caller
    /// learnt afterwards that it was not finite).
    pub fn uncount_step(&mut self) {
        self.step = (self.step - 1).max(0);
    }

    /// Back-propagates `loss` to this optimiser's parameters and steps, if `loss` and the
    /// gradient are finite.
    pub fn backward_step(&mut self, loss: &Tensor) -> StepStats {
        let g = self.flat_grad(loss);
        let finite = loss.isfinite().all();
        self.step_with(g, &finite)
    }

    /// [`AdamW::backward_step`] that also requires the bool scalar `guard` (e.g. "the world
    /// model's step of this update was finite").
    pub fn backward_step_if(&mut self, loss: &Tensor, guard: &Tensor) -> StepStats {
        let g = self.flat_grad(loss);
        let finite = loss.isfinite().all().logical_and(guard);
        self.step_with(g, &finite)
    }

    /// The optimiser state as named tensors: `m/<param>`, `v/<param>` and `step`.
    pub fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.slots.len() + 1);
        let (m, v) = (self.unflatten(&self.m), self.unflatten(&self.v));
        for ((s, m), v) in self.slots.iter().zip(m).zip(v) {
            out.push((format!("m/{}", s.name), m));
            out.push((format!("v/{}", s.name), v));
        }
        out.push(("step".to_string(), Tensor::from_slice(&[self.step])));
        out
    }

    /// Restores a state written by [`AdamW::state_tensors`]; every parameter must be present
    /// with its kind and shape.
    pub fn load_state(&mut self, state: &Loaded) -> Result<()> {
        let (m, v) = (self.unflatten(&self.m), self.unflatten(&self.v));
        for ((s, m), v) in self.slots.iter().zip(m).zip(v) {
            for (which, mut dst) in [("m", m), ("v", v)] {
                let src = state.checked_like(&format!("{which}/{}", s.name), &dst)?;
                tch::no_grad(|| dst.f_copy_(src))?;
            }
        }
        self.step = state.i64s("step", 1)?[0];
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;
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
                weight_decay: 0.0,
                ..OptimConfig::default()
            },
        );
        // Gradients (3, 0) and (4): global norm 5, clipped to (0.6, 0) and (0.8).
        let loss = (&a * Tensor::from_slice(&[3.0f32, 0.0])).sum(Kind::Float)
            + (&b * 4.0).sum(Kind::Float);
        let stats = opt.backward_step(&loss);
        close(stats.grad_norm.double_value(&[]), 5.0, 1e-6);
        // The reported gradients are the unclipped ones; the first moment m = (1 − β1)·g_clipped.
        let grads: HashMap<String, Tensor> = opt.last_grads().into_iter().collect();
        close(grads["a"].double_value(&[0]), 3.0, 1e-6);
        let st: HashMap<String, Tensor> = opt.state_tensors().into_iter().collect();
        close(st["m/a"].double_value(&[0]), 0.1 * 0.6, 1e-6);
        close(st["m/b"].double_value(&[0]), 0.1 * 0.8, 1e-6);
        assert!(!a.grad().defined() || a.grad().abs().sum(Kind::Float).double_value(&[]) == 0.0);
    }

    /// The per-parameter AdamW loop this crate used before the flat optimiser (clipping by the
    /// global norm computed in f64, then p ← p·(1 − lr·wd) − lr·m̂/(√v̂ + ε)); the flat one must
    /// follow it up to float rounding.
    fn reference_steps(
        params: &[Tensor],
        grads_of: &dyn Fn(&[Tensor]) -> Vec<Tensor>,
        cfg: OptimConfig,
        steps: usize,
    ) -> Vec<Tensor> {
        let p: Vec<Tensor> = params.iter().map(|t| t.detach().copy()).collect();
        let mut m: Vec<Tensor> = p.iter().map(|t| t.zeros_like()).collect();
        let mut v: Vec<Tensor> = p.iter().map(|t| t.zeros_like()).collect();
        for step in 1..=steps {
            let mut g = grads_of(&p);
            let norm = g
                .iter()
                .map(|g| g.square().sum(Kind::Double).double_value(&[]))
                .sum::<f64>()
                .sqrt();
            if let Some(c) = cfg.clip {
                let coef = c / (norm + 1e-6);
                if coef < 1.0 {
                    g = g.iter().map(|g| g * coef).collect();
                }
            }
            let bc1 = 1.0 - cfg.beta1.powi(step as i32);
            let bc2 = 1.0 - cfg.beta2.powi(step as i32);
            for i in 0..p.len() {
                let mut pi = p[i].shallow_clone();
                let _ = pi.g_mul_scalar_(1.0 - cfg.lr * cfg.weight_decay);
                m[i] = &m[i] * cfg.beta1 + &g[i] * (1.0 - cfg.beta1);
                v[i] = &v[i] * cfg.beta2 + g[i].square() * (1.0 - cfg.beta2);
                let update = (&m[i] / bc1) / ((&v[i] / bc2).sqrt() + cfg.eps) * cfg.lr;
                let _ = pi.g_sub_(&update);
            }
        }
        p
    }

    #[test]
    fn flat_optimiser_matches_the_per_parameter_reference() {
        // Three parameters of different shapes, a quadratic loss with random curvature, five
        // steps, clipping active on the first steps.
        let shapes: [&[i64]; 3] = [&[4, 3], &[7], &[2, 2, 2]];
        let init: Vec<Tensor> = shapes
            .iter()
            .map(|s| Tensor::randn(*s, (Kind::Float, Device::Cpu)))
            .collect();
        let curv: Vec<Tensor> = shapes
            .iter()
            .map(|s| Tensor::rand(*s, (Kind::Float, Device::Cpu)) * 20.0)
            .collect();
        let cfg = OptimConfig {
            lr: 0.01,
            weight_decay: 0.1,
            clip: Some(5.0),
            ..OptimConfig::default()
        };
        let loss_of = |p: &[Tensor]| -> Tensor {
            p.iter()
                .zip(&curv)
                .map(|(p, c)| (c * p.square()).sum(Kind::Float))
                .fold(Tensor::zeros([], (Kind::Float, Device::Cpu)), |a, b| a + b)
        };
        let grads_of = |p: &[Tensor]| -> Vec<Tensor> {
            p.iter().zip(&curv).map(|(p, c)| c * p * 2.0).collect()
        };
        let want = reference_steps(&init, &grads_of, cfg, 5);
        let vs = nn::VarStore::new(Device::Cpu);
        let vars: Vec<Tensor> = init
            .iter()
            .enumerate()
            .map(|(i, t)| vs.root().var_copy(&format!("p{i}"), t))
            .collect();
        let mut opt = AdamW::new(&vs, cfg);
        let mut first_norm = 0.0;
        for k in 0..5 {
            let s = opt.backward_step(&loss_of(&vars));
            if k == 0 {
                first_norm = s.grad_norm.double_value(&[]);
            }
        }
        assert!(first_norm > 5.0, "clipping must be exercised: {first_norm}");
        for (got, want) in vars.iter().zip(&want) {
            assert!(got.allclose(want, 1e-5, 1e-6, false), "{got:?} vs {want:?}");
        }
    }

    #[test]
    fn a_non_finite_step_changes_nothing() {
        let vs = nn::VarStore::new(Device::Cpu);
        let w = vs
            .root()
            .var_copy("w", &Tensor::from_slice(&[1.0f32, -2.0]));
        let mut opt = AdamW::new(&vs, OptimConfig::default());
        opt.backward_step(&w.square().sum(Kind::Float));
        let before: HashMap<String, Tensor> = opt
            .state_tensors()
            .into_iter()
            .map(|(k, t)| (k, t.copy()))
            .collect();
        let w_before = w.copy();
        // log of a negative number: NaN loss and NaN gradient.
        let stats = opt.backward_step(&(w.log().sum(Kind::Float)));
        assert!(!bool::try_from(&stats.finite).unwrap());
        assert!(w.equal(&w_before));
        // The step is counted until the caller, having read `finite`, takes it back.
        assert_eq!(opt.steps(), 2);
        opt.uncount_step();
        for (k, t) in opt.state_tensors() {
            assert!(t.equal(&before[&k]), "{k} changed");
        }
    }

    #[test]
    fn a_scaled_learning_rate_scales_the_step() {
        // Adam's first step is lr·sign(g): a parameter at 0.1× moves a tenth as far.
        let vs = nn::VarStore::new(Device::Cpu);
        let a = (vs.root() / "enc").var_copy("a", &Tensor::from_slice(&[1.0f32]));
        let b = (vs.root() / "enc").var_copy("b", &Tensor::from_slice(&[1.0f32]));
        let cfg = OptimConfig {
            lr: 0.01,
            weight_decay: 0.0,
            ..OptimConfig::default()
        };
        let mut opt = AdamW::new(&vs, cfg);
        assert_eq!(opt.scale_lr("enc.b", 0.1), 1);
        opt.backward_step(&(&a + &b).sum(Kind::Float));
        close(a.double_value(&[0]), 1.0 - 0.01, 1e-6);
        close(b.double_value(&[0]), 1.0 - 0.001, 1e-6);
        assert_eq!(opt.scale_lr("nothing", 2.0), 0);
    }

    #[test]
    fn parameters_without_a_gradient_are_left_alone() {
        let vs = nn::VarStore::new(Device::Cpu);
        let a = vs.root().var_copy("a", &Tensor::from_slice(&[1.0f32]));
        let b = vs.root().var_copy("b", &Tensor::from_slice(&[2.0f32]));
        let mut opt = AdamW::new(&vs, OptimConfig::default());
        opt.backward_step(&(&a * 3.0).sum(Kind::Float));
        assert_eq!(b.double_value(&[0]), 2.0, "no weight decay either");
        assert!(a.double_value(&[0]) < 1.0);
        let st: HashMap<String, Tensor> = opt.state_tensors().into_iter().collect();
        assert_eq!(st["m/b"].double_value(&[0]), 0.0);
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
            opt2.load_state(&Loaded::from_tensors(
                std::path::Path::new("t"),
                state.into_iter().collect(),
            ))
            .unwrap();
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
        let load = |st: Vec<(&str, Tensor)>| {
            let st = st.into_iter().map(|(k, t)| (k.to_string(), t)).collect();
            Loaded::from_tensors(std::path::Path::new("ck/tensors.safetensors"), st)
        };
        assert!(opt.load_state(&load(vec![])).is_err());
        let err = opt
            .load_state(&load(vec![
                ("m/w", Tensor::zeros([3], (Kind::Float, Device::Cpu))),
                ("v/w", Tensor::zeros([2], (Kind::Float, Device::Cpu))),
                ("step", Tensor::from_slice(&[1i64])),
            ]))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("m/w") && err.contains("ck/tensors.safetensors"),
            "{err}"
        );
        // A step counter of the wrong kind is an error, not an abort.
        let err = opt
            .load_state(&load(vec![
                ("m/w", Tensor::zeros([2], (Kind::Float, Device::Cpu))),
                ("v/w", Tensor::zeros([2], (Kind::Float, Device::Cpu))),
                ("step", Tensor::from_slice(&[1.5f32])),
            ]))
            .unwrap_err()
            .to_string();
        assert!(err.contains("`step`") && err.contains("Int64"), "{err}");
    }
}
