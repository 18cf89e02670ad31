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
use crate::runtime::speed_paths::{is_on, SpeedPath};

/// Optimiser settings. `Default` is the world model's (Table 8: AdamW, lr 1e-4, ε 1e-8,
/// betas (0.9, 0.999), clipping 1000; weight decay 0.01 as spec §4.7 resolves).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimConfig {
    /// Learning rate.
    pub lr: f64,
    /// Adam's ε.
    pub eps: f64,
    /// Adam's β1.
    pub beta1: f64,
    /// Adam's β2.
    pub beta2: f64,
    /// Decoupled weight decay.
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
    /// AdamW's decay factor 1 − lr·f·wd of a parameter with learning-rate multiplier f.
    fn decay(&self, f: f64) -> f64 {
        1.0 - self.lr * f * self.weight_decay
    }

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

/// How [`AdamW::step_with`] applies a step on the CPU.
enum InPlace {
    /// Not finite: nothing changes.
    Skip,
    /// Finite; `clipped`: the clipping factor is below 1.
    Step { clipped: bool },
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
    /// Whether a CPU step may run in place ([`AdamW::apply_in_place`]); tests turn it off to
    /// compare with the guarded path.
    pub(crate) in_place: bool,
    /// Parameters the next step leaves exactly as they are, moments included, where their
    /// bool scalar holds ([`AdamW::hold_next`]).
    holds: Vec<(usize, Tensor)>,
    /// Whether a CPU step reads the holds' conditions (else they stay tensors, as on a GPU);
    /// tests turn it off to check the device path on the CPU.
    pub(crate) read_holds: bool,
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
            in_place: true,
            holds: Vec::new(),
            read_holds: true,
        }
    }

    /// Makes the next step leave `param` (one of this optimiser's parameters), its moments
    /// and its weight decay exactly as they are where the bool scalar `when` holds, as for a
    /// parameter without a gradient. Returns false (and holds nothing) for a tensor that is
    /// not one of its parameters.
    pub(crate) fn hold_next(&mut self, param: &Tensor, when: &Tensor) -> bool {
        let ptr = param.data_ptr();
        match self.slots.iter().position(|s| s.param.data_ptr() == ptr) {
            Some(i) => {
                self.holds.push((i, when.shallow_clone()));
                true
            }
            None => false,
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

    /// The parameters with their names, in the optimiser's order.
    pub(crate) fn named_params(&self) -> impl Iterator<Item = (&str, &Tensor)> {
        self.slots.iter().map(|s| (s.name.as_str(), &s.param))
    }

    /// Gradients of `loss` for this optimiser's parameters, concatenated, and which
    /// parameters `loss` depends on at all (the others get zeros here and are left untouched
    /// by [`AdamW::step_with`], as PyTorch skips parameters without a gradient).
    pub fn flat_grad(&self, loss: &Tensor) -> FlatGrad {
        let grads = Tensor::run_backward(&[loss], &self.params(), false, false);
        self.flat_from(&grads)
    }

    /// [`AdamW::flat_grad`] from one gradient per parameter in the optimiser's order
    /// (undefined where the loss does not depend on it).
    pub(crate) fn flat_from(&self, grads: &[Tensor]) -> FlatGrad {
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
        let FlatGrad {
            flat: grad,
            mut used,
        } = grad;
        // Held parameters: on the CPU the condition is read (it costs nothing) and a held one
        // is treated as unused; on a GPU the condition stays on the device (the guarded path).
        let mut holds = std::mem::take(&mut self.holds);
        if self.read_holds && self.m.device() == tch::Device::Cpu {
            for (i, when) in holds.drain(..) {
                if bool::try_from(&when).unwrap_or(false) {
                    used[i] = false;
                }
            }
        }
        // Squares summed in f64: a float `norm()` over ~10⁶ entries drifts by ~1e-4 relative.
        let norm = grad.square().sum(Kind::Double).sqrt();
        let ok = finite.logical_and(&norm.isfinite());
        // coef = min(1, c / (norm + 1e-6)); g·1 is g exactly when no clipping is due.
        let coef = self.cfg.clip.map(|c| {
            ((&norm + 1e-6).reciprocal() * c)
                .clamp_max(1.0)
                .to_kind(Kind::Float)
        });
        self.step += 1;
        let plan = if holds.is_empty() {
            self.in_place_plan(&used, &ok, coef.as_ref())
        } else {
            None
        };
        // The clipped gradient; the in-place path leaves out the product where the factor is 1.
        let clipped = |needed: bool| match &coef {
            Some(coef) if needed => &grad * coef,
            _ => grad.shallow_clone(),
        };
        tch::no_grad(|| match plan {
            Some(InPlace::Skip) => {}
            Some(InPlace::Step { clipped: c }) => self.apply_in_place(&clipped(c), &used, &ok),
            None => self.apply_guarded(&clipped(true), &used, &ok, &holds),
        });
        self.last_grad = Some(grad);
        StepStats {
            grad_norm: norm,
            finite: ok,
        }
    }

    /// Whether this step can run in place (see [`AdamW::apply_in_place`]): on the CPU, where
    /// reading the guard and the clipping factor costs nothing, with every parameter in the
    /// loss. `None`: take the guarded path (a GPU, where nothing is read back; or some
    /// parameter without a gradient).
    fn in_place_plan(&self, used: &[bool], ok: &Tensor, coef: Option<&Tensor>) -> Option<InPlace> {
        let on = self.in_place && is_on(SpeedPath::AdamwInPlace);
        if !on || self.m.device() != tch::Device::Cpu || !used.iter().all(|u| *u) {
            return None;
        }
        if !bool::try_from(ok).ok()? {
            // A non-finite step leaves parameters and moments as they were.
            return Some(InPlace::Skip);
        }
        let clipped = match coef {
            Some(c) => c.f_double_value(&[]).ok()? != 1.0,
            None => false,
        };
        Some(InPlace::Step { clipped })
    }

    /// The learning rate over bias correction (lr / bc1), bc2, and the decay factor
    /// 1 − lr·f·wd of a parameter with learning-rate multiplier f, where `ok` (else 1), as a
    /// float scalar.
    fn step_factors(&self, ok: &Tensor) -> (f64, f64, impl Fn(f64) -> Tensor) {
        let OptimConfig {
            lr, beta1, beta2, ..
        } = self.cfg;
        let bc1 = 1.0 - beta1.powi(self.step as i32);
        let bc2 = 1.0 - beta2.powi(self.step as i32);
        let one = Tensor::ones([], (Kind::Float, self.m.device()));
        let ok = ok.shallow_clone();
        let cfg = self.cfg;
        let decay_of = move |f: f64| one.full_like(cfg.decay(f)).where_self(&ok, &one);
        (lr / bc1, bc2, decay_of)
    }

    /// Applies the update `u` (flat) to every parameter the loss uses, after its weight decay
    /// (factor 1 where a hold holds: `u` is zero there).
    fn apply_update(
        &self,
        update: &Tensor,
        used: &[bool],
        decay_of: impl Fn(f64) -> Tensor,
        holds: &[(usize, Tensor)],
    ) {
        let decay = decay_of(1.0);
        for (i, (s, u)) in self.slots.iter().zip(self.unflatten(update)).enumerate() {
            if !used[i] {
                continue;
            }
            let mut p = s.param.shallow_clone();
            if self.cfg.weight_decay != 0.0 {
                let d = match &self.lr_scale {
                    Some((per, _)) if per[i] != 1.0 => decay_of(per[i]),
                    _ => decay.shallow_clone(),
                };
                let d = holds
                    .iter()
                    .filter(|(h, _)| *h == i)
                    .fold(d, |d, (_, when)| d.ones_like().where_self(when, &d));
                let _ = p.g_mul_(&d);
            }
            let _ = p.g_sub_(&u);
        }
    }

    /// One AdamW update with the (clipped) gradient `g` where `ok` holds and only for the
    /// parameters in `used`, without reading anything back: the moments and the update go
    /// through `where` against `ok` and the used-parameter mask.
    fn apply_guarded(&mut self, g: &Tensor, used: &[bool], ok: &Tensor, holds: &[(usize, Tensor)]) {
        let (lr_bc1, bc2, decay_of) = self.step_factors(ok);
        let OptimConfig {
            eps, beta1, beta2, ..
        } = self.cfg;
        let m = self.m.lerp(g, 1.0 - beta1);
        let v = (&self.v * beta2).addcmul(&(g * (1.0 - beta2)), g);
        // Moments of parameters the loss does not touch stay as they were (PyTorch skips
        // parameters without a gradient); so do all moments of a non-finite step.
        let keep = self.keep_mask(used, ok, holds);
        self.m.copy_(&m.where_self(&keep, &self.m));
        self.v.copy_(&v.where_self(&keep, &self.v));
        // lr·(m/bc1)/(√(v/bc2) + ε), the same quantity PyTorch's AdamW computes.
        let denom = (&self.v / bc2).sqrt() + eps;
        let mut update = (&self.m / denom) * lr_bc1;
        if let Some((_, scale)) = &self.lr_scale {
            update *= scale;
        }
        // A non-finite step: decay factor 1 and a zero update (where, not ·0: NaN·0 = NaN).
        let update = update.where_self(&keep, &update.zeros_like());
        self.apply_update(&update, used, decay_of, holds);
    }

    /// [`AdamW::apply_guarded`] for a finite step that uses every parameter, with the same
    /// element-wise operations in the same order, in place: each element gets the same float
    /// result (the `where`s are identities here) in 27 passes over the flat buffers instead of
    /// 41 and with fewer temporaries of their size (a lower peak memory at `paper`); the
    /// clipping product runs only where it clips.
    fn apply_in_place(&mut self, g: &Tensor, used: &[bool], ok: &Tensor) {
        let (lr_bc1, bc2, decay_of) = self.step_factors(ok);
        let OptimConfig {
            eps, beta1, beta2, ..
        } = self.cfg;
        let _ = self.m.lerp_(g, 1.0 - beta1);
        let _ = self.v.g_mul_scalar_(beta2);
        let _ = self.v.addcmul_(&(g * (1.0 - beta2)), g);
        let mut update = &self.v / bc2;
        let _ = update.sqrt_();
        let _ = update.g_add_scalar_(eps);
        let mut update = &self.m / &update;
        let _ = update.g_mul_scalar_(lr_bc1);
        if let Some((_, scale)) = &self.lr_scale {
            update *= scale;
        }
        self.apply_update(&update, used, decay_of, &[]);
    }

    /// Flat bool mask: true where a parameter received a gradient, is not held and the step
    /// is finite.
    fn keep_mask(&self, used: &[bool], ok: &Tensor, holds: &[(usize, Tensor)]) -> Tensor {
        let device = self.m.device();
        if used.iter().all(|u| *u) && holds.is_empty() {
            return ok.shallow_clone();
        }
        let parts: Vec<Tensor> = used
            .iter()
            .zip(&self.sizes)
            .enumerate()
            .map(|(i, (u, n))| {
                let part = if *u {
                    Tensor::ones([*n], (Kind::Bool, device))
                } else {
                    Tensor::zeros([*n], (Kind::Bool, device))
                };
                holds
                    .iter()
                    .filter(|(h, _)| *h == i)
                    .fold(part, |p, (_, when)| p.logical_and(&when.logical_not()))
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
mod tests;
