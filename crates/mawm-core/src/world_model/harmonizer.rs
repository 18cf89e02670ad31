//! Learnable loss harmonizers (eq. 2 in HarmonyDream's form; spec §4.6, §6):
//! L_WM = Σ_x β_x·(L̄_x·e^{−s_x} + ln(1 + e^{s_x})), σ_x = e^{s_x}, s_x initialised to 0.

use tch::{nn, Tensor};

use crate::world_model::config::{HarmonizerSet, LossConfig};
use crate::world_model::losses::Terms;

/// The harmonizer logits s_x; `None` where a term keeps its fixed scale.
#[derive(Debug)]
pub struct Harmonizers {
    enabled: bool,
    set: HarmonizerSet,
    s: Terms<Option<Tensor>>,
    /// The dyn + rep harmonizer of the HarmonyDream set.
    kl: Option<Tensor>,
}

/// β·(L·e^{−s} + ln(1 + e^{s})), with ln(1 + e^s) = softplus(s).
pub fn harmonize(loss: &Tensor, s: &Tensor, beta: f64) -> Tensor {
    (loss * (-s).exp() + s.softplus()) * beta
}

impl Harmonizers {
    /// Variables `p/{o,m,r,c,dyn,rep}` (the paper's six) or `p/{o,r,kl}` (HarmonyDream's);
    /// none when harmonizers are off. `motion` says whether the motion term exists.
    pub fn new(p: &nn::Path, cfg: &LossConfig, motion: bool) -> Self {
        let var = |name: &str| Some(p.zeros(name, &[]));
        let none = Terms {
            video: None,
            motion: None,
            reward: None,
            cont: None,
            dyn_: None,
            rep: None,
        };
        let (s, kl) = match (cfg.harmonizers, cfg.harmonizer_set) {
            (false, _) => (none, None),
            (true, HarmonizerSet::Mawm6) => (
                Terms {
                    video: var("o"),
                    motion: if motion { var("m") } else { None },
                    reward: var("r"),
                    cont: var("c"),
                    dyn_: var("dyn"),
                    rep: var("rep"),
                },
                None,
            ),
            (true, HarmonizerSet::Harmonydream3) => (
                Terms {
                    video: var("o"),
                    reward: var("r"),
                    ..none
                },
                var("kl"),
            ),
        };
        Self {
            enabled: cfg.harmonizers,
            set: cfg.harmonizer_set,
            s,
            kl,
        }
    }

    /// Eq. 2 on batch-averaged terms (scalars). Without harmonizers: Σ_x β_x·L̄_x.
    ///
    /// `motion_share` is `Some(ρ)` under `wm.loss.motion_guard`: the share of valid frames on
    /// which AMAS left the motion term on (a scalar). L̄_m averages over every valid frame, so
    /// it is ρ times the on-frames' mean; weighting the regulariser by ρ too keeps the optimum
    /// σ_m = the on-frames' mean loss whatever ρ, and at ρ = 0 the term is zero. `None`: eq. 2
    /// as printed.
    pub fn total(
        &self,
        l: &Terms<Tensor>,
        beta: &Terms<f64>,
        motion_share: Option<&Tensor>,
    ) -> Tensor {
        let term = |loss: &Tensor, s: &Option<Tensor>, b: f64| match s {
            Some(s) => harmonize(loss, s, b),
            None => loss * b,
        };
        let motion = match (&self.s.motion, motion_share) {
            (Some(s), Some(rho)) => (&l.motion * (-s).exp() + s.softplus() * rho) * beta.motion,
            (Some(s), None) => harmonize(&l.motion, s, beta.motion),
            (None, _) => &l.motion * beta.motion,
        };
        let mut total = term(&l.video, &self.s.video, beta.video)
            + motion
            + term(&l.reward, &self.s.reward, beta.reward)
            + term(&l.cont, &self.s.cont, beta.cont);
        match (
            &self.kl,
            self.enabled && self.set == HarmonizerSet::Harmonydream3,
        ) {
            (Some(s), true) => {
                // HarmonyDream on DreamerV3: one harmonizer for the KL pair, weights
                // β_dyn/(β_dyn + β_rep) and β_rep/(β_dyn + β_rep), regulariser once with the first.
                let sum = beta.dyn_ + beta.rep;
                let (wd, wr) = (beta.dyn_ / sum, beta.rep / sum);
                total = total + (&l.dyn_ * wd + &l.rep * wr) * (-s).exp() + s.softplus() * wd;
            }
            _ => {
                total = total
                    + term(&l.dyn_, &self.s.dyn_, beta.dyn_)
                    + term(&l.rep, &self.s.rep, beta.rep);
            }
        }
        total
    }

    /// The motion harmonizer's logit s_m, where there is one.
    pub fn motion_logit(&self) -> Option<&Tensor> {
        self.s.motion.as_ref()
    }

    /// σ_x = e^{s_x} for logging (1 where a term has no harmonizer; the shared KL σ for both
    /// dyn and rep in the HarmonyDream set), as scalar tensors on `device`.
    pub fn sigmas(&self, device: tch::Device) -> Terms<Tensor> {
        let value = |s: &Option<Tensor>| match s {
            Some(s) => s.detach().exp(),
            None => Tensor::ones([], (tch::Kind::Float, device)),
        };
        let mut out = self.s.map(value);
        if let Some(kl) = &self.kl {
            out.dyn_ = kl.detach().exp();
            out.rep = out.dyn_.shallow_clone();
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn scalar(v: f64) -> Tensor {
        Tensor::from(v as f32).set_requires_grad(true)
    }

    fn motion_terms(m: f64) -> Terms<Tensor> {
        Terms {
            video: scalar(1.0),
            motion: scalar(m),
            reward: scalar(1.0),
            cont: scalar(1.0),
            dyn_: scalar(1.0),
            rep: scalar(1.0),
        }
    }

    #[test]
    fn the_guard_weights_the_motion_regulariser_by_the_share_of_motion() {
        let vs = nn::VarStore::new(Device::Cpu);
        let h = Harmonizers::new(&vs.root(), &LossConfig::default(), true);
        let beta = Terms::paper_scales();
        let s_m = || vs.variables()["m"].shallow_clone();
        let grad_at = |m: f64, share: Option<f32>| {
            let share = share.map(Tensor::from);
            let _ = s_m().grad().defined().then(|| s_m().grad().zero_());
            h.total(&motion_terms(m), &beta, share.as_ref()).backward();
            s_m().grad().double_value(&[])
        };
        // AMAS off on every frame (L_m = 0): eq. 2 as printed keeps the regulariser, whose
        // gradient β_m·σ(s_m) pushes s_m down; the guard's ρ = 0 leaves no gradient at all.
        assert!((grad_at(0.0, None) - 0.5 * 0.5).abs() < 1e-6);
        assert_eq!(grad_at(0.0, Some(0.0)), 0.0);
        // ρ = 1 is eq. 2 exactly.
        assert_eq!(grad_at(0.3, Some(1.0)), grad_at(0.3, None));
        // Continuous in ρ: at s = 0, ∂/∂s = β·(−L̄ + ρ/2).
        for rho in [0.001f32, 0.25, 0.5] {
            let want = 0.5 * (-0.2 + f64::from(rho) / 2.0);
            assert!((grad_at(0.2, Some(rho)) - want).abs() < 1e-6, "ρ = {rho}");
        }
    }

    #[test]
    fn over_1000_motionless_batches_sigma_m_drifts_under_eq_2_only() {
        // The world model's AdamW (Table 8: lr 1e-4) on the harmonizers alone, 1,000 batches
        // whose motion term AMAS switched off everywhere (L_m = 0).
        let run = |share: Option<f32>| {
            let vs = nn::VarStore::new(Device::Cpu);
            let h = Harmonizers::new(&vs.root(), &LossConfig::default(), true);
            let mut opt = crate::optim::AdamW::new(&vs, crate::optim::OptimConfig::default());
            let share = share.map(Tensor::from);
            for _ in 0..1000 {
                let loss = h.total(&motion_terms(0.0), &Terms::paper_scales(), share.as_ref());
                opt.backward_step(&loss);
            }
            vs.variables()["m"].double_value(&[]).exp()
        };
        let printed = run(None);
        let guarded = run(Some(0.0));
        assert!(
            printed < 0.95,
            "with the regulariser alone σ_m falls: {printed}"
        );
        assert_eq!(guarded, 1.0, "σ_m must not move without a motion term");
    }

    #[test]
    fn initial_value_and_equilibria() {
        // s = 0: coefficient 1, regulariser ln 2.
        let l = scalar(3.0);
        let s = Tensor::from(0.0f32);
        assert!((harmonize(&l, &s, 1.0).double_value(&[]) - (3.0 + 2f64.ln())).abs() < 1e-6);
        // Stationary point in s: L·e^{−s} = σ(s), i.e. L = σ²/(1 + σ), σ = (L + sqrt(L² + 4L))/2.
        // Spec §11.4: L = 1 → σ = 1.618034; L = 10 → 10.916080; L = 0.01 → 0.105125.
        for (loss, sigma) in [
            (1.0, 1.618034),
            (10.0, 10.916080),
            (0.01, 0.105125),
            (100.0, 100.990195),
        ] {
            let s = Tensor::from(f64::ln(sigma) as f32).set_requires_grad(true);
            harmonize(&Tensor::from(loss as f32), &s, 1.0).backward();
            assert!(s.grad().double_value(&[]).abs() < 1e-5, "L = {loss}");
        }
    }

    #[test]
    fn gradients_of_a_harmonized_term() {
        // ∂/∂L = β·e^{−s}; ∂/∂s = β·(−L·e^{−s} + σ(s)). At L = 2, s = ln 2, β = 0.5:
        // ∂/∂L = 0.25; ∂/∂s = 0.5·(−1 + 2/3) = −0.166667.
        let l = scalar(2.0);
        let s = Tensor::from(2f32.ln()).set_requires_grad(true);
        harmonize(&l, &s, 0.5).backward();
        assert!((l.grad().double_value(&[]) - 0.25).abs() < 1e-6);
        assert!((s.grad().double_value(&[]) + 1.0 / 6.0).abs() < 1e-6);
    }

    #[test]
    fn sets_and_switch() {
        let terms = Terms {
            video: scalar(1.0),
            motion: scalar(2.0),
            reward: scalar(3.0),
            cont: scalar(4.0),
            dyn_: scalar(5.0),
            rep: scalar(6.0),
        };
        let beta = Terms::paper_scales();
        let ln2 = 2f64.ln();
        let plain = 1.0 + 0.5 * 2.0 + 3.0 + 4.0 + 0.5 * 5.0 + 0.1 * 6.0;

        let vs = nn::VarStore::new(Device::Cpu);
        let off = Harmonizers::new(
            &(vs.root() / "off"),
            &LossConfig {
                harmonizers: false,
                ..LossConfig::default()
            },
            true,
        );
        assert!((off.total(&terms, &beta, None).double_value(&[]) - plain).abs() < 1e-5);
        assert_eq!(vs.variables().len(), 0);

        let six = Harmonizers::new(&(vs.root() / "six"), &LossConfig::default(), true);
        // At s = 0 every term adds β·ln 2: Σβ = 4.1.
        assert!(
            (six.total(&terms, &beta, None).double_value(&[]) - (plain + 4.1 * ln2)).abs() < 1e-5
        );
        assert_eq!(vs.variables().len(), 6);
        assert_eq!(
            six.sigmas(Device::Cpu).map(|t| t.double_value(&[])),
            Terms {
                video: 1.0,
                motion: 1.0,
                reward: 1.0,
                cont: 1.0,
                dyn_: 1.0,
                rep: 1.0
            }
        );

        let vs = nn::VarStore::new(Device::Cpu);
        let no_motion = Harmonizers::new(&vs.root(), &LossConfig::default(), false);
        assert_eq!(vs.variables().len(), 5);
        let _ = no_motion;

        let vs = nn::VarStore::new(Device::Cpu);
        let hd = Harmonizers::new(
            &vs.root(),
            &LossConfig {
                harmonizer_set: HarmonizerSet::Harmonydream3,
                ..LossConfig::default()
            },
            true,
        );
        assert_eq!(vs.variables().len(), 3);
        // o and r harmonized (β = 1 each: +2 ln 2), m and c plain, KL pair (5/6·5 + 1/6·6) + 5/6·ln 2.
        let want = (1.0 + ln2)
            + 0.5 * 2.0
            + (3.0 + ln2)
            + 4.0
            + (5.0 * 5.0 / 6.0 + 6.0 / 6.0)
            + 5.0 / 6.0 * ln2;
        assert!((hd.total(&terms, &beta, None).double_value(&[]) - want).abs() < 1e-5);
        let _ = Kind::Float;
    }
}
