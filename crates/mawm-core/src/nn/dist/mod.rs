//! Distributions of the world model and the actor (spec §3.2, §3.6, §5.5):
//! one-hot categoricals with unimix and straight-through samples, the bounded Normal of the
//! continuous actor, and the Bernoulli of the continue head.

use std::cell::OnceCell;

use tch::{Kind, Tensor};

#[cfg(test)]
use crate::rng::Rng;

mod draw;

/// Independent categoricals over the last dimension, with `unimix` of a uniform mixed in:
/// p = (1 − u)·softmax(logits) + u/K. Leading dimensions index the variables (for the latent
/// state, (…, 64, 32) is 64 categoricals of 32 classes).
#[derive(Debug)]
pub struct OneHotCategorical {
    /// ln p after unimix, (…, K); computed on first use (acting never needs it).
    log_probs: OnceCell<Tensor>,
    /// p after unimix, (…, K).
    probs: Tensor,
    /// The raw logits when unimix = 0: ln p is then their log-softmax, finite where p
    /// underflows to 0 (ln 0 = −∞ would make 0·ln 0 in the entropy and KL a NaN).
    logits: Option<Tensor>,
}

impl OneHotCategorical {
    /// Builds p = (1 − unimix)·softmax(logits) + unimix/K from raw logits (…, K).
    pub fn new(logits: &Tensor, unimix: f64) -> Self {
        let k = *logits
            .size()
            .last()
            .expect("categorical logits need a class dimension") as f64;
        let mut probs = logits.softmax(-1, Kind::Float);
        if unimix > 0.0 {
            probs = probs * (1.0 - unimix) + unimix / k;
        }
        Self {
            log_probs: OnceCell::new(),
            probs,
            logits: (unimix <= 0.0).then(|| logits.shallow_clone()),
        }
    }

    /// Probabilities after unimix, (…, K).
    pub fn probs(&self) -> &Tensor {
        &self.probs
    }

    /// ln p after unimix, (…, K): the distribution's own logits.
    pub fn log_probs(&self) -> &Tensor {
        self.log_probs.get_or_init(|| match &self.logits {
            Some(l) => l.log_softmax(-1, Kind::Float),
            None => self.probs.log(),
        })
    }

    #[cfg(test)]
    /// One-hot sample with straight-through gradient: onehot + p − sg(p), (…, K).
    /// Inverse-CDF draw: the class is the number of cumulative probabilities below u ~ U(0, 1).
    pub fn sample(&self, rng: &mut Rng) -> Tensor {
        let size = self.probs.size();
        self.sample_with(&rng.noise(&size[..size.len() - 1], self.probs.device()))
    }

    #[cfg(test)]
    /// Number of uniforms one [`OneHotCategorical::sample`] consumes (one per categorical).
    pub fn noise_len(&self) -> i64 {
        let size = self.probs.size();
        size[..size.len() - 1].iter().product()
    }

    /// [`OneHotCategorical::sample`] with given uniforms `u` (the shape without the class
    /// dimension), e.g. from a [`crate::rng::Noise`] tape.
    ///
    /// The class is the number of partial sums of p below u (at most K − 1); on the CPU one
    /// pass computes it ([`draw::one_hot_draw`], the same numbers).
    pub fn sample_with(&self, u: &Tensor) -> Tensor {
        self.straight_through(draw::one_hot_draw(&self.probs.detach(), u))
    }

    /// One-hot of the most likely class with straight-through gradient, (…, K).
    pub fn mode(&self) -> Tensor {
        let k = *self.probs.size().last().unwrap_or(&1);
        let idx = self.probs.argmax(-1, false);
        self.straight_through(idx.one_hot(k).to_kind(Kind::Float))
    }

    /// The one-hot `onehot` with p's gradient (straight-through).
    fn straight_through(&self, onehot: Tensor) -> Tensor {
        if !self.probs.requires_grad() {
            // No graph (acting, no_grad): the straight-through term would add exactly 0.
            return onehot;
        }
        // p − sg(p) is exactly 0 in the forward pass, so the value stays exactly one-hot.
        onehot + (&self.probs - self.probs.detach())
    }

    /// ln p of the class that a one-hot `x` selects (its argmax; no gradient through `x`),
    /// per categorical: (…, K) → (…).
    pub fn log_prob(&self, x: &Tensor) -> Tensor {
        let idx = x.detach().argmax(-1, true);
        self.log_probs().gather(-1, &idx, false).squeeze_dim(-1)
    }

    /// Entropy −Σ p ln p per categorical, (…).
    pub fn entropy(&self) -> Tensor {
        -(&self.probs * self.log_probs()).sum_dim_intlist(-1, false, Kind::Float)
    }

    /// KL(self ‖ other) = Σ_k q_k (ln q_k − ln p_k) per categorical, (…). Sum over the variable
    /// dimension for the KL between two vectors of categoricals (see [`kl_latent`]).
    pub fn kl(&self, other: &OneHotCategorical) -> Tensor {
        (&self.probs * (self.log_probs() - other.log_probs())).sum_dim_intlist(
            -1,
            false,
            Kind::Float,
        )
    }

    /// The same distribution with gradients stopped (the sg(·) of KL balancing, eq. 3).
    pub fn detach(&self) -> Self {
        let log_probs = OnceCell::new();
        if let Some(l) = self.log_probs.get() {
            let _ = log_probs.set(l.detach());
        }
        Self {
            log_probs,
            probs: self.probs.detach(),
            logits: self.logits.as_ref().map(Tensor::detach),
        }
    }
}

/// KL between two vectors of categoricals, summed over the variables: (…, V, K) → (…).
pub fn kl_latent(q: &OneHotCategorical, p: &OneHotCategorical) -> Tensor {
    q.kl(p).sum_dim_intlist(-1, false, Kind::Float)
}

/// Settings of the continuous actor's Normal (spec §5.5): std in [min_std, max_std].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundedNormalConfig {
    pub min_std: f64,
    pub max_std: f64,
}

impl Default for BoundedNormalConfig {
    fn default() -> Self {
        Self {
            min_std: 0.1,
            max_std: 1.0,
        }
    }
}

/// The continuous action distribution (spec §5.5): μ = tanh(mean head), σ = (max − min)·σ(std head
/// \+ 2) + min, independent per dimension; samples are reparameterised and then soft-clipped to
/// \[−1, 1\] with a ← a · sg(1 / max(1, |a|)).
#[derive(Debug)]
pub struct BoundedNormal {
    mean: Tensor,
    std: Tensor,
}

impl BoundedNormal {
    /// From the raw outputs of the mean and std layers, both (…, A).
    pub fn new(mean_raw: &Tensor, std_raw: &Tensor, cfg: BoundedNormalConfig) -> Self {
        let mean = mean_raw.tanh();
        let std = (std_raw + 2.0).sigmoid() * (cfg.max_std - cfg.min_std) + cfg.min_std;
        Self { mean, std }
    }

    pub fn mean(&self) -> &Tensor {
        &self.mean
    }

    #[cfg(test)]
    pub fn std(&self) -> &Tensor {
        &self.std
    }

    #[cfg(test)]
    /// Reparameterised sample, soft-clipped into [−1, 1], (…, A).
    pub fn sample(&self, rng: &mut Rng) -> Tensor {
        let (size, dev) = (self.mean.size(), self.mean.device());
        let (u1, u2) = (rng.noise(&size, dev), rng.noise(&size, dev));
        self.sample_with(&crate::rng::box_muller(&u1, &u2))
    }

    /// [`BoundedNormal::sample`] with given standard normals `eps`, (…, A).
    pub fn sample_with(&self, eps: &Tensor) -> Tensor {
        soft_clip(&(&self.mean + &self.std * eps))
    }

    /// The mode (μ), (…, A).
    pub fn mode(&self) -> Tensor {
        self.mean.shallow_clone()
    }

    /// Σ_dims ln N(a; μ, σ), (…, A) → (…).
    pub fn log_prob(&self, a: &Tensor) -> Tensor {
        let z = (a - &self.mean) / &self.std;
        let per = z.square() * -0.5 - self.std.log() - 0.5 * (2.0 * std::f64::consts::PI).ln();
        per.sum_dim_intlist(-1, false, Kind::Float)
    }

    /// Σ_dims ½ ln(2πe σ²), (…).
    pub fn entropy(&self) -> Tensor {
        let c = 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln();
        (self.std.log() + c).sum_dim_intlist(-1, false, Kind::Float)
    }
}

/// a · sg(1 / max(1, |a|)): bounds to [−1, 1] while keeping the gradient direction.
pub fn soft_clip(a: &Tensor) -> Tensor {
    a * (a.abs().clamp_min(1.0).reciprocal()).detach()
}

/// Bernoulli log-likelihood from a logit ℓ: c·(−softplus(−ℓ)) + (1 − c)·(−softplus(ℓ)).
pub fn bernoulli_log_prob(logit: &Tensor, target: &Tensor) -> Tensor {
    let pos = -(-logit).softplus();
    let neg = -logit.softplus();
    target * pos + (-target + 1.0) * neg
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() < tol, "{a} vs {b}");
    }

    fn f(t: &Tensor) -> f64 {
        t.double_value(&[])
    }

    #[test]
    fn without_unimix_entropy_and_kl_stay_finite_where_probabilities_underflow() {
        // Logits 200 apart: softmax gives exact zeros in f32.
        let l = Tensor::from_slice(&[200.0f32, 0.0, 0.0, -50.0]).view([1, 4]);
        let other = Tensor::from_slice(&[0.0f32, 200.0, 0.0, 0.0]).view([1, 4]);
        let (p, q) = (
            OneHotCategorical::new(&l, 0.0),
            OneHotCategorical::new(&other, 0.0),
        );
        assert_eq!(p.probs().double_value(&[0, 1]), 0.0, "the case under test");
        let h = p.entropy().double_value(&[0]);
        assert!(h.is_finite() && h.abs() < 1e-6, "entropy {h}");
        let kl = p.kl(&q).double_value(&[0]);
        assert!(kl.is_finite() && (kl - 200.0).abs() < 1e-3, "KL {kl}");
        assert!(p.detach().kl(&q.detach()).double_value(&[0]).is_finite());
        // Gradients are finite too.
        let lg = l.set_requires_grad(true);
        let d = OneHotCategorical::new(&lg, 0.0);
        (d.entropy().sum(Kind::Float) + d.kl(&q).sum(Kind::Float)).backward();
        let g: Vec<f32> = Vec::try_from(lg.grad().view([-1])).unwrap();
        assert!(g.iter().all(|x| x.is_finite()), "{g:?}");
    }

    #[test]
    fn unimix_floor_and_entropy() {
        // Very peaked logits: the smallest class keeps 0.01/32 = 0.0003125 (spec §11.4).
        let mut logits = vec![-1e4f32; 32];
        logits[5] = 1e4;
        let d = OneHotCategorical::new(&Tensor::from_slice(&logits), 0.01);
        let p: Vec<f32> = Vec::try_from(d.probs()).unwrap();
        close(p[0] as f64, 0.0003125, 1e-9);
        close(p[5] as f64, 0.99 + 0.0003125, 1e-6);
        // Uniform logits: entropy ln 32 whatever the unimix.
        let u = OneHotCategorical::new(&Tensor::zeros([4, 32], (Kind::Float, Device::Cpu)), 0.01);
        let e: Vec<f32> = Vec::try_from(u.entropy()).unwrap();
        e.iter().for_each(|v| close(*v as f64, (32f64).ln(), 1e-5));
    }

    #[test]
    fn kl_by_hand() {
        // Two classes, no unimix: q = (0.5, 0.5), p = softmax(0, ln 3) = (0.25, 0.75).
        // KL = 0.5 ln 2 + 0.5 ln(2/3) = 0.5 ln(4/3) = 0.143841.
        let q = OneHotCategorical::new(&Tensor::from_slice(&[0.0f32, 0.0]), 0.0);
        let p = OneHotCategorical::new(&Tensor::from_slice(&[0.0f32, 3f32.ln()]), 0.0);
        close(f(&q.kl(&p)), 0.143841, 1e-6);
        // A vector of 3 such variables sums: 3 × 0.143841.
        let qv = OneHotCategorical::new(&Tensor::zeros([3, 2], (Kind::Float, Device::Cpu)), 0.0);
        let pv = OneHotCategorical::new(
            &Tensor::from_slice(&[0.0f32, 3f32.ln()]).repeat([3, 1]),
            0.0,
        );
        close(f(&kl_latent(&qv, &pv)), 3.0 * 0.143841, 1e-5);
        // Identical distributions: 0.
        close(f(&kl_latent(&pv, &pv)), 0.0, 1e-7);
    }

    #[test]
    fn straight_through_sample_and_log_prob() {
        let logits = Tensor::from_slice(&[0.0f32, 1.0, 2.0, 3.0])
            .repeat([500, 1])
            .set_requires_grad(true);
        let d = OneHotCategorical::new(&logits, 0.0);
        let s = d.sample(&mut Rng::new(0));
        // Forward value is exactly one-hot.
        let sums: Vec<f32> = Vec::try_from(s.sum_dim_intlist(-1, false, Kind::Float)).unwrap();
        sums.iter().for_each(|v| close(*v as f64, 1.0, 1e-6));
        let maxes: Vec<f32> = Vec::try_from(s.max_dim(-1, false).0).unwrap();
        maxes.iter().for_each(|v| close(*v as f64, 1.0, 1e-6));
        // Empirical frequencies follow softmax (p_3 = e³/Σ = 0.643914).
        let freq = f(&s.detach().select(-1, 3).mean(Kind::Float));
        close(freq, 0.643914, 0.07);
        // Gradient reaches the logits through p (straight-through).
        (s * Tensor::from_slice(&[0.0f32, 0.0, 0.0, 1.0]))
            .sum(Kind::Float)
            .backward();
        assert!(f(&logits.grad().abs().sum(Kind::Float)) > 0.0);
        // log_prob picks the sampled index: for class 1 it is ln softmax_1 = 1 − ln Σe^k.
        let one = Tensor::from_slice(&[0.0f32, 1.0, 0.0, 0.0]);
        let d1 = OneHotCategorical::new(&Tensor::from_slice(&[0.0f32, 1.0, 2.0, 3.0]), 0.0);
        let lse = (1f64 + 1f64.exp() + 2f64.exp() + 3f64.exp()).ln();
        close(f(&d1.log_prob(&one)), 1.0 - lse, 1e-6);
        // Mode = argmax.
        let m: Vec<f32> = Vec::try_from(d1.mode()).unwrap();
        assert_eq!(m, vec![0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn bounded_normal_by_hand() {
        let z = Tensor::zeros([2, 3], (Kind::Float, Device::Cpu));
        let d = BoundedNormal::new(&z, &z, BoundedNormalConfig::default());
        // 0.9·σ(2) + 0.1 = 0.892717 (spec §11.4).
        close(f(&d.std().get(0).get(0)), 0.892717, 1e-6);
        close(f(&d.mode().abs().sum(Kind::Float)), 0.0, 1e-7);
        // Entropy: 3 × (ln σ + ½ ln 2πe).
        let expect = 3.0
            * (0.892717f64.ln() + 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln());
        close(f(&d.entropy().get(0)), expect, 1e-5);
        // log N(0; 0, σ) per dim = −ln σ − ½ ln 2π.
        let lp = 3.0 * (-(0.892717f64.ln()) - 0.5 * (2.0 * std::f64::consts::PI).ln());
        close(f(&d.log_prob(&z).get(1)), lp, 1e-5);
        // Soft clip: 3 → 1 forward, gradient 1/3 (the detached factor).
        let a = Tensor::from_slice(&[3.0f32, -0.5]).set_requires_grad(true);
        let c = soft_clip(&a);
        let v: Vec<f32> = Vec::try_from(&c).unwrap();
        assert_eq!(v, vec![1.0, -0.5]);
        c.sum(Kind::Float).backward();
        let g: Vec<f32> = Vec::try_from(a.grad()).unwrap();
        close(g[0] as f64, 1.0 / 3.0, 1e-6);
        close(g[1] as f64, 1.0, 1e-6);
        let s = d.sample(&mut Rng::new(1));
        assert!(f(&s.abs().max()) <= 1.0);
    }

    #[test]
    fn bernoulli_by_hand() {
        // ℓ = 0: ln ½ either way; ℓ = 2, c = 1: ln σ(2) = −0.126928; c = 0: ln(1 − σ(2)) = −2.126928.
        let l = Tensor::from_slice(&[0.0f32, 2.0, 2.0]);
        let c = Tensor::from_slice(&[1.0f32, 1.0, 0.0]);
        let v: Vec<f32> = Vec::try_from(bernoulli_log_prob(&l, &c)).unwrap();
        close(v[0] as f64, -(2f64.ln()), 1e-6);
        close(v[1] as f64, -0.126928, 1e-6);
        close(v[2] as f64, -2.126928, 1e-6);
    }
}
