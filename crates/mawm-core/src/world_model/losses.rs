//! World-model losses (eqs. 3–8; spec §4): KL balancing with free bits, the focal motion loss
//! gated by AMAS, the motion-aware video loss, and the named set of terms that eq. 2 combines.

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use crate::nn::dist::{kl_latent, OneHotCategorical};

impl Terms<f64> {
    /// Table 8's β: video 1.0, motion 0.5, reward 1.0, cont 1.0, dyn 0.5, rep 0.1.
    pub fn paper_scales() -> Self {
        Terms {
            video: 1.0,
            motion: 0.5,
            reward: 1.0,
            cont: 1.0,
            dyn_: 0.5,
            rep: 0.1,
        }
    }
}

/// Which direction the AMAS indicator of eq. 5 takes (spec §4.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AmasRule {
    /// 1[n ≤ r_dizzy·h·w]: motion focus on while the moving area is small (default).
    AtMost,
    /// 1[n > r_dizzy·h·w], as eq. 5 is printed.
    Above,
}

/// Eq. 4 (the standard two-sided focal loss, spec §4.3), per pixel:
/// FL = −α_t·(1 − p_t)^γ·ln p_t with p = σ(logit), p_t = p, α_t = α on foreground (m = 1) and
/// p_t = 1 − p, α_t = 1 − α on background. `target` is a {0, 1} mask.
/// `logits`, `target` of the same shape → same shape.
///
/// For a {0, 1} target, −ln p_t is exactly the binary cross-entropy of the logit, so the loss
/// is computed as α_t·(1 − e^{−bce})^γ·bce with PyTorch's fused, numerically stable
/// `binary_cross_entropy_with_logits` (one pass forward and backward instead of the eight
/// element-wise ops of the textbook form; the test checks both agree).
pub fn focal_loss(logits: &Tensor, target: &Tensor, alpha: f64, gamma: f64) -> Tensor {
    let m = target.to_kind(Kind::Float);
    let bce =
        logits.binary_cross_entropy_with_logits::<&Tensor>(&m, None, None, tch::Reduction::None);
    // α_t = α on foreground, 1 − α on background.
    let alpha_t = &m * (2.0 * alpha - 1.0) + (1.0 - alpha);
    let one_minus_p_t = -(-&bce).exp() + 1.0;
    alpha_t * one_minus_p_t.pow_tensor_scalar(gamma) * bce
}

/// Eq. 5, AMAS: with n = Σ_ij m_ij and θ = r_dizzy·h·w, 1[n ≤ θ] (`AtMost`, default) or
/// 1\[n > θ\] (`Above`, as printed). `mask` (…, H, W) in {0, 1} → (…) in {0, 1}.
pub fn amas(mask: &Tensor, r_dizzy: f64, rule: AmasRule) -> Tensor {
    let size = mask.size();
    let (h, w) = (size[size.len() - 2], size[size.len() - 1]);
    let theta = r_dizzy * (h * w) as f64;
    let n = mask
        .to_kind(Kind::Float)
        .sum_dim_intlist([-2i64, -1].as_slice(), false, Kind::Float);
    match rule {
        AmasRule::AtMost => n.le(theta),
        AmasRule::Above => n.gt(theta),
    }
    .to_kind(Kind::Float)
}

/// Eq. 6: L_m = AMAS(m_t)·Σ_ij FL_ij. `logits`, `mask` (B, T, H, W), `gate` (B, T) → (B, T).
/// On a CPU the world model's loss uses `fused::motion_loss`, the same function in one pass.
pub fn motion_loss(
    logits: &Tensor,
    mask: &Tensor,
    gate: &Tensor,
    alpha: f64,
    gamma: f64,
) -> Tensor {
    focal_loss(logits, mask, alpha, gamma).sum_dim_intlist(
        [-2i64, -1].as_slice(),
        false,
        Kind::Float,
    ) * gate
}

/// Eq. 8, the motion-aware video loss: Σ_cij e_cij·(1 − ω·AMAS·(1 − m_ij)) with
/// e = (o_t/255 − ô_t)²; equal to the plain summed squared error when AMAS = 0 or m ≡ 1.
/// `pred`, `target` (B, T, C, H, W) floats, `mask` (B, T, H, W), `gate` (B, T) → (B, T).
pub fn video_loss(
    pred: &Tensor,
    target: &Tensor,
    mask: &Tensor,
    gate: &Tensor,
    omega: f64,
) -> Tensor {
    let err = (pred - target).square();
    let bg = -mask.to_kind(Kind::Float) + 1.0;
    let weight = -(bg * gate.unsqueeze(-1).unsqueeze(-1) * omega) + 1.0;
    (err * weight.unsqueeze(2)).sum_dim_intlist([-3i64, -2, -1].as_slice(), false, Kind::Float)
}

/// Eq. 3 per step, with free bits on the KL summed over the latents.
#[derive(Debug)]
pub struct KlTerms {
    /// L_dyn = max(free, KL[sg(q) ‖ p]), trains the prior; (B, T).
    pub dyn_: Tensor,
    /// L_rep = max(free, KL[q ‖ sg(p)]), trains the posterior; (B, T).
    pub rep: Tensor,
    /// The unclipped KL[q ‖ p] (no gradient), for logging; (B, T).
    pub kl: Tensor,
}

/// KL balancing (eq. 3). `post`, `prior`: the latent distributions (…, Z_num, Z_class).
pub fn kl_balance(post: &OneHotCategorical, prior: &OneHotCategorical, free_bits: f64) -> KlTerms {
    let dyn_raw = kl_latent(&post.detach(), prior);
    let rep_raw = kl_latent(post, &prior.detach());
    KlTerms {
        kl: dyn_raw.detach(),
        dyn_: dyn_raw.clamp_min(free_bits),
        rep: rep_raw.clamp_min(free_bits),
    }
}

/// Σ x·w / max(Σ w, 1): the mean of x over the steps where w = 1. `x`, `w` (B, T) → scalar.
pub fn masked_mean(x: &Tensor, w: &Tensor) -> Tensor {
    (x * w).sum(Kind::Float) / w.sum(Kind::Float).clamp_min(1.0)
}

/// One value per term of eq. 2 — the losses, their harmonizers' σ and their scales β (the
/// config's `wm.loss.scales`) all share it, so every term has each. `T` is a scalar tensor
/// while training and `f64` in reports and the configuration. The paper's subscripts o, m, r, c
/// are accepted as names when reading (old config files and checkpoints).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Terms<T> {
    /// Video prediction L_o (eq. 8).
    #[serde(alias = "o")]
    pub video: T,
    /// Motion prediction L_m (eq. 6); 0 without the motion predictor.
    #[serde(alias = "m")]
    pub motion: T,
    /// Reward NLL L_r.
    #[serde(alias = "r")]
    pub reward: T,
    /// Continuation NLL L_c.
    #[serde(alias = "c")]
    pub cont: T,
    /// Dynamics L_dyn (eq. 3).
    #[serde(rename = "dyn")]
    pub dyn_: T,
    /// Representation L_rep (eq. 3).
    pub rep: T,
}

/// The paper's subscripts of the terms and the names used everywhere else.
pub const TERM_ALIASES: [(&str, &str); 4] = [
    ("o", "video"),
    ("m", "motion"),
    ("r", "reward"),
    ("c", "cont"),
];

impl<T> Terms<T> {
    /// Applies `f` to every term, keeping the names.
    pub fn map<'a, U>(&'a self, mut f: impl FnMut(&'a T) -> U) -> Terms<U> {
        Terms {
            video: f(&self.video),
            motion: f(&self.motion),
            reward: f(&self.reward),
            cont: f(&self.cont),
            dyn_: f(&self.dyn_),
            rep: f(&self.rep),
        }
    }
}

/// A training step's losses, for logging: every batch-averaged term, each harmonizer's σ
/// (1 for terms without one), and diagnostics. `T` is `f64` in reports; inside an update it
/// is a scalar tensor still on the device (see [`crate::agent::Agent::update`], which reads
/// every value of an update back at once).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LossReport<T = f64> {
    /// L_WM of eq. 2.
    pub total: T,
    /// The batch-averaged terms L̄_x.
    pub terms: Terms<T>,
    /// σ_x = e^{s_x} of each harmonizer.
    pub sigma: Terms<T>,
    /// Mean unclipped KL[q ‖ p] over the batch.
    pub kl: T,
    /// Mean entropy of the prior's latent categoricals (summed over latents).
    pub prior_entropy: T,
    /// Mean entropy of the posterior's latent categoricals (summed over latents).
    pub post_entropy: T,
    /// Fraction of (b, t) where AMAS was 1.
    pub amas_on: T,
}

impl<T> LossReport<T> {
    /// Applies `f` to every value, in a fixed order (the fields in declaration order).
    pub fn map<'a, U>(&'a self, mut f: impl FnMut(&'a T) -> U) -> LossReport<U> {
        LossReport {
            total: f(&self.total),
            terms: self.terms.map(&mut f),
            sigma: self.sigma.map(&mut f),
            kl: f(&self.kl),
            prior_entropy: f(&self.prior_entropy),
            post_entropy: f(&self.post_entropy),
            amas_on: f(&self.amas_on),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn close(a: f64, b: f64, tol: f64) {
        assert!(
            (a - b).abs() < tol * b.abs().max(1e-12) || (a - b).abs() < 1e-12,
            "{a} vs {b}"
        );
    }

    fn logit(p: f64) -> f64 {
        (p / (1.0 - p)).ln()
    }

    #[test]
    fn focal_loss_by_hand() {
        // Spec §11.4 (α 0.15, γ 4): fg p = 0.9: 0.15·0.1⁴·ln(1/0.9) = 1.580408e-6;
        // bg p = 0.9: 0.85·0.9⁴·ln 10 = 1.284117; bg p = 0.1: 0.85·0.1⁴·ln(1/0.9) = 8.955644e-6;
        // p = 0.5: 0.15·0.5⁴·ln 2 = 0.006498 (fg), 0.85·0.5⁴·ln 2 = 0.036823 (bg).
        let l = Tensor::from_slice(&[logit(0.9), logit(0.9), logit(0.1), 0.0, 0.0])
            .to_kind(Kind::Float);
        let m = Tensor::from_slice(&[1.0f32, 0.0, 0.0, 1.0, 0.0]);
        let v: Vec<f32> = Vec::try_from(focal_loss(&l, &m, 0.15, 4.0)).unwrap();
        let want = [1.580408e-6, 1.284117, 8.955644e-6, 0.006498, 0.036823];
        for (a, b) in v.iter().zip(want) {
            close(*a as f64, b, 2e-4);
        }
    }

    /// The textbook form of eq. 4 (log-sigmoid of ±logit), as this crate first computed it.
    fn focal_loss_textbook(logits: &Tensor, target: &Tensor, alpha: f64, gamma: f64) -> Tensor {
        let m = target.to_kind(Kind::Float);
        let bg = -&m + 1.0;
        let p = logits.sigmoid();
        let p_t = &m * &p + &bg * (-&p + 1.0);
        let log_p_t = &m * logits.log_sigmoid() + &bg * (-logits).log_sigmoid();
        let alpha_t = &m * alpha + &bg * (1.0 - alpha);
        -(alpha_t * (-p_t + 1.0).pow_tensor_scalar(gamma) * log_p_t)
    }

    #[test]
    fn focal_loss_equals_the_textbook_form_with_gradients() {
        let logits = (Tensor::randn([4, 3, 16, 16], (Kind::Float, Device::Cpu)) * 4.0)
            .set_requires_grad(true);
        let mask = Tensor::rand([4, 3, 16, 16], (Kind::Float, Device::Cpu))
            .gt(0.8)
            .to_kind(Kind::Uint8);
        let up = Tensor::randn([4, 3, 16, 16], (Kind::Float, Device::Cpu));
        let grad = |f: &dyn Fn(&Tensor) -> Tensor| {
            let x = logits.detach().set_requires_grad(true);
            let y = f(&x);
            (&y * &up).sum(Kind::Float).backward();
            (y.detach(), x.grad())
        };
        for gamma in [0.0, 2.0, 4.0] {
            let (ya, ga) = grad(&|x| focal_loss(x, &mask, 0.15, gamma));
            let (yb, gb) = grad(&|x| focal_loss_textbook(x, &mask, 0.15, gamma));
            assert!(ya.allclose(&yb, 1e-5, 1e-6, false), "value, γ = {gamma}");
            assert!(ga.allclose(&gb, 1e-4, 1e-6, false), "gradient, γ = {gamma}");
        }
    }

    #[test]
    fn focal_loss_on_a_2x2_mask() {
        // Mask [[1, 0], [0, 0]], p = [[0.9, 0.9], [0.1, 0.5]]:
        // 1.580408e-6 + 1.284117 + 8.955644e-6 + 0.036823 = 1.320950.
        let l = Tensor::from_slice(&[logit(0.9), logit(0.9), logit(0.1), 0.0])
            .to_kind(Kind::Float)
            .view([1, 1, 2, 2]);
        let m = Tensor::from_slice(&[1.0f32, 0.0, 0.0, 0.0]).view([1, 1, 2, 2]);
        let one = Tensor::ones([1, 1], (Kind::Float, Device::Cpu));
        close(
            motion_loss(&l, &m, &one, 0.15, 4.0).double_value(&[0, 0]),
            1.320950,
            1e-5,
        );
        // AMAS = 0 switches it off entirely.
        assert_eq!(
            motion_loss(&l, &m, &one.zeros_like(), 0.15, 4.0).double_value(&[0, 0]),
            0.0
        );
        // A 64×64 all-background mask with p = 0.5: 4096 × 0.036823 = 150.8288.
        let l = Tensor::zeros([1, 1, 64, 64], (Kind::Float, Device::Cpu));
        close(
            motion_loss(&l, &l.zeros_like(), &one, 0.15, 4.0).double_value(&[0, 0]),
            150.8288,
            1e-5,
        );
    }

    #[test]
    fn amas_threshold_exactly_at_r_dizzy_hw() {
        // θ = 0.05·64·64 = 204.8: 204 foreground pixels → 1 under `AtMost` (0 as printed);
        // 205 → 0 (1 as printed).
        let mk = |n: i64| {
            let m = Tensor::zeros([64 * 64], (Kind::Float, Device::Cpu));
            let _ = m.narrow(0, 0, n).fill_(1.0);
            m.view([1, 64, 64])
        };
        for (n, at_most) in [(204, 1.0), (205, 0.0), (0, 1.0), (4096, 0.0)] {
            assert_eq!(
                amas(&mk(n), 0.05, AmasRule::AtMost).double_value(&[0]),
                at_most,
                "n = {n}"
            );
            assert_eq!(
                amas(&mk(n), 0.05, AmasRule::Above).double_value(&[0]),
                1.0 - at_most,
                "n = {n}"
            );
        }
    }

    #[test]
    fn video_loss_special_cases() {
        let pred = Tensor::rand([2, 3, 3, 4, 4], (Kind::Float, Device::Cpu));
        let target = Tensor::rand([2, 3, 3, 4, 4], (Kind::Float, Device::Cpu));
        let plain = (&pred - &target).square().sum_dim_intlist(
            [-3i64, -2, -1].as_slice(),
            false,
            Kind::Float,
        );
        let mask = Tensor::rand([2, 3, 4, 4], (Kind::Float, Device::Cpu))
            .gt(0.5)
            .to_kind(Kind::Float);
        let on = Tensor::ones([2, 3], (Kind::Float, Device::Cpu));
        // AMAS off → plain MSE sum; all-ones mask → plain MSE sum.
        assert!(video_loss(&pred, &target, &mask, &on.zeros_like(), 0.5)
            .allclose(&plain, 1e-6, 1e-6, false));
        assert!(video_loss(&pred, &target, &mask.ones_like(), &on, 0.5)
            .allclose(&plain, 1e-6, 1e-6, false));
        // One background pixel with error 0.2 in every channel counts 0.5 · 3 · 0.04 = 0.06;
        // a foreground one counts 0.12.
        let p = Tensor::zeros([1, 1, 3, 1, 2], (Kind::Float, Device::Cpu));
        let t = p.full_like(0.2);
        let m = Tensor::from_slice(&[0.0f32, 1.0]).view([1, 1, 1, 2]);
        let one = Tensor::ones([1, 1], (Kind::Float, Device::Cpu));
        close(
            video_loss(&p, &t, &m, &one, 0.5).double_value(&[0, 0]),
            0.06 + 0.12,
            1e-5,
        );
    }

    #[test]
    fn free_bits_clip_the_summed_kl() {
        // Identical prior and posterior: KL = 0 → both terms exactly 1 with zero gradient.
        let logits =
            Tensor::randn([2, 3, 4, 5], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let q = OneHotCategorical::new(&logits, 0.01);
        let p = OneHotCategorical::new(&logits, 0.01);
        let t = kl_balance(&q, &p, 1.0);
        assert!(t.dyn_.allclose(&t.dyn_.ones_like(), 0.0, 0.0, false));
        (t.dyn_.sum(Kind::Float) + t.rep.sum(Kind::Float)).backward();
        assert_eq!(logits.grad().abs().sum(Kind::Float).double_value(&[]), 0.0);
        // 4 variables each with KL 0.3 (sum 1.2 > 1) is not clipped; per-variable clipping
        // would have given 4.
        let two = |a: f32| Tensor::from_slice(&[0.0f32, a]);
        // KL(q ‖ p) for q = softmax(0, 0), p = softmax(0, a): ln((1 + e^a)/2) − a/2.
        let a = 1.5f32;
        let per = ((1.0 + (a as f64).exp()) / 2.0).ln() - a as f64 / 2.0;
        let q = OneHotCategorical::new(&two(0.0).repeat([4, 1]), 0.0);
        let p = OneHotCategorical::new(&two(a).repeat([4, 1]), 0.0);
        let t = kl_balance(&q, &p, 1.0);
        close(t.dyn_.double_value(&[]), (4.0 * per).max(1.0), 1e-5);
        let t = kl_balance(&q, &p, 10.0);
        assert_eq!(t.rep.double_value(&[]), 10.0);
    }

    #[test]
    fn kl_balancing_routes_gradients() {
        // dyn moves only the prior, rep only the posterior.
        let ql = Tensor::randn([3, 4, 6], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let pl = Tensor::randn([3, 4, 6], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let q = OneHotCategorical::new(&ql, 0.01);
        let p = OneHotCategorical::new(&pl, 0.01);
        let t = kl_balance(&q, &p, 0.0);
        t.dyn_.sum(Kind::Float).backward();
        assert!(!ql.grad().defined() || ql.grad().abs().sum(Kind::Float).double_value(&[]) == 0.0);
        assert!(pl.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0);
        let ql2 = ql.detach().set_requires_grad(true);
        let pl2 = pl.detach().set_requires_grad(true);
        let t = kl_balance(
            &OneHotCategorical::new(&ql2, 0.01),
            &OneHotCategorical::new(&pl2, 0.01),
            0.0,
        );
        t.rep.sum(Kind::Float).backward();
        assert!(ql2.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0);
        assert!(
            !pl2.grad().defined() || pl2.grad().abs().sum(Kind::Float).double_value(&[]) == 0.0
        );
    }

    #[test]
    fn masked_mean_skips_first_steps() {
        let x = Tensor::from_slice(&[10.0f32, 1.0, 2.0, 20.0, 3.0, 4.0]).view([2, 3]);
        let valid = Tensor::from_slice(&[0.0f32, 1.0, 1.0, 0.0, 1.0, 1.0]).view([2, 3]);
        close(masked_mean(&x, &valid).double_value(&[]), 2.5, 1e-6);
    }
}
