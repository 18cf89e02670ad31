//! λ-returns over imagined trajectories and the percentile return normaliser
//! (spec §5.3–5.4; DreamerV3 in PyTorch).

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

/// λ-returns of H imagined states (spec §5.3).
///
/// Inputs are indexed by imagined state k = 0…H−1, each of shape (H, …): `reward[k]` is the
/// reward predicted at state k, `value[k]` the critic's value, `discount[k]` = γ·ĉ_k (the
/// continuation flag, predicted or given, times γ). Returns (H − 1, …) with
/// R_{H−2} bootstrapped from R_{H−1} := v_{H−1} and
/// R_k = r_{k+1} + d_{k+1}·((1 − λ)·v_{k+1} + λ·R_{k+1}).
pub fn lambda_returns(reward: &Tensor, value: &Tensor, discount: &Tensor, lambda: f64) -> Tensor {
    let h = reward.size()[0];
    assert!(
        h >= 2,
        "λ-returns need at least two imagined states, got {h}"
    );
    let mut next = value.get(h - 1);
    let mut out = Vec::with_capacity((h - 1) as usize);
    for k in (0..h - 1).rev() {
        let r = reward.get(k + 1);
        let d = discount.get(k + 1);
        let v = value.get(k + 1);
        next = r + d * (v * (1.0 - lambda) + next * lambda);
        out.push(next.shallow_clone());
    }
    out.reverse();
    Tensor::stack(&out, 0)
}

/// Settings of the return normaliser (spec §5.4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReturnNormConfig {
    /// Lower percentile, as a fraction (0.05).
    pub low: f64,
    /// Upper percentile, as a fraction (0.95).
    pub high: f64,
    /// EMA rate: new = rate·batch + (1 − rate)·old (0.01).
    pub rate: f64,
    /// The scale is max(limit, hi − lo) (1.0).
    pub limit: f64,
}

impl Default for ReturnNormConfig {
    fn default() -> Self {
        Self {
            low: 0.05,
            high: 0.95,
            rate: 0.01,
            limit: 1.0,
        }
    }
}

/// One normaliser step still on the device: the new EMA percentiles (f64 scalars) and the
/// scale S = max(limit, hi − lo) they give (a float scalar, used in this update's actor loss).
#[derive(Debug)]
pub struct NormStep {
    pub lo: Tensor,
    pub hi: Tensor,
    pub scale: Tensor,
}

/// EMA of the 5th and 95th return percentiles, starting at (0, 0) without bias correction;
/// the advantage scale is S = max(1, hi − lo).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReturnNormalizer {
    pub cfg: ReturnNormConfig,
    pub lo: f64,
    pub hi: f64,
}

impl ReturnNormalizer {
    pub fn new(cfg: ReturnNormConfig) -> Self {
        Self {
            cfg,
            lo: 0.0,
            hi: 0.0,
        }
    }

    #[cfg(test)]
    /// Folds a batch of returns (any shape) into the EMA and returns (offset, scale) = (lo, S).
    pub fn update(&mut self, returns: &Tensor) -> (f64, f64) {
        let step = self.update_on_device(returns);
        let v = crate::runtime::readback::read_scalars(&[&step.lo, &step.hi])
            .unwrap_or_else(|_| vec![f64::NAN, f64::NAN]);
        self.commit(v[0], v[1]);
        (self.lo, self.scale())
    }

    /// The EMA step computed where `returns` live, without changing `self` or waiting for the
    /// device; [`ReturnNormalizer::commit`] stores the new percentiles once they are read back.
    /// Same arithmetic as [`ReturnNormalizer::update`] (the EMA in f64).
    pub fn update_on_device(&self, returns: &Tensor) -> NormStep {
        let flat = returns.detach().to_kind(Kind::Float).flatten(0, -1);
        let pct = |q: f64| {
            flat.quantile_scalar(q, None::<i64>, false, "linear")
                .to_kind(Kind::Double)
        };
        let r = self.cfg.rate;
        let lo = pct(self.cfg.low) * r + (1.0 - r) * self.lo;
        let hi = pct(self.cfg.high) * r + (1.0 - r) * self.hi;
        let scale = (&hi - &lo).clamp_min(self.cfg.limit).to_kind(Kind::Float);
        NormStep { lo, hi, scale }
    }

    /// Stores percentiles computed by [`ReturnNormalizer::update_on_device`].
    pub fn commit(&mut self, lo: f64, hi: f64) {
        self.lo = lo;
        self.hi = hi;
    }

    #[cfg(test)]
    /// S = max(limit, hi − lo).
    pub fn scale(&self) -> f64 {
        (self.hi - self.lo).max(self.cfg.limit)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() < tol, "{a} vs {b}");
    }

    #[test]
    fn lambda_return_by_hand() {
        // Spec §11.4: 3 states, γ = 0.997, λ = 0.95, ĉ = 1, r̂ = (·, 1, 2), v = (·, 0.5, 1.0).
        // R_1 = 2 + 0.997·(0.05·1 + 0.95·1) = 2.997;
        // R_0 = 1 + 0.997·(0.05·0.5 + 0.95·2.997) = 3.863534.
        let r = Tensor::from_slice(&[0.0f32, 1.0, 2.0]).view([3, 1, 1]);
        let v = Tensor::from_slice(&[0.0f32, 0.5, 1.0]).view([3, 1, 1]);
        let d = Tensor::full([3, 1, 1], 0.997, (Kind::Float, tch::Device::Cpu));
        let ret = lambda_returns(&r, &v, &d, 0.95);
        assert_eq!(ret.size(), vec![2, 1, 1]);
        close(ret.double_value(&[1, 0, 0]), 2.997, 1e-5);
        close(ret.double_value(&[0, 0, 0]), 3.863534, 1e-5);
    }

    #[test]
    fn continuation_flag_cuts_the_return() {
        // A terminal at state 1 (ĉ_1 = 0): R_0 = r_1 exactly, whatever comes after.
        let r = Tensor::from_slice(&[0.0f32, 1.0, 5.0]).view([3, 1]);
        let v = Tensor::from_slice(&[0.0f32, 10.0, 10.0]).view([3, 1]);
        let d = Tensor::from_slice(&[0.997f32, 0.0, 0.997]).view([3, 1]);
        let ret = lambda_returns(&r, &v, &d, 0.95);
        close(ret.double_value(&[0, 0]), 1.0, 1e-6);
        // λ = 1 with γ = 1: plain sum of rewards plus the bootstrap.
        let one = Tensor::ones([3, 1], (Kind::Float, tch::Device::Cpu));
        let ret = lambda_returns(&r, &v, &one, 1.0);
        close(ret.double_value(&[0, 0]), 1.0 + 5.0 + 10.0, 1e-5);
    }

    #[test]
    fn normaliser_on_a_known_sequence() {
        // Returns 0, 1, …, 100: P5 = 5, P95 = 95 (linear interpolation on 101 points).
        let x = Tensor::arange(101, (Kind::Float, tch::Device::Cpu));
        let mut n = ReturnNormalizer::new(ReturnNormConfig::default());
        let (lo, s) = n.update(&x);
        close(lo, 0.05, 1e-6); // 0.01·5
        close(n.hi, 0.95, 1e-6); // 0.01·95
        close(s, 1.0, 1e-12); // max(1, 0.9)
        let (lo, s) = n.update(&x);
        close(lo, 0.01 * 5.0 + 0.99 * 0.05, 1e-6);
        close(n.hi, 0.01 * 95.0 + 0.99 * 0.95, 1e-6);
        // hi − lo = 1.8905 − 0.0995 = 1.791 > 1, so the scale leaves its floor.
        close(s, 1.791, 1e-5);
        // After many updates the EMA converges to (5, 95) and S to 90.
        for _ in 0..2000 {
            n.update(&x);
        }
        close(n.lo, 5.0, 1e-4);
        close(n.hi, 95.0, 1e-3);
        close(n.scale(), 90.0, 1e-3);
    }
}
