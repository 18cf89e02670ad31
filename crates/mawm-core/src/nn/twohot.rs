//! symlog / symexp and the 255-bin two-hot distribution used by the reward head and the critic
//! (spec §3.6, as DreamerV3 in PyTorch: bins uniform in symlog space).

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

/// symlog(x) = sign(x)·ln(1 + |x|).
pub fn symlog(x: &Tensor) -> Tensor {
    x.sign() * x.abs().log1p()
}

/// symexp(x) = sign(x)·(e^{|x|} − 1), the inverse of [`symlog`].
pub fn symexp(x: &Tensor) -> Tensor {
    x.sign() * x.abs().expm1()
}

/// Bins of the two-hot distribution (spec §3.6: 255 bins on [−20, 20] in symlog space).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TwoHotConfig {
    /// Number of bins.
    pub bins: i64,
    /// Lowest bin in symlog space.
    pub low: f64,
    /// Highest bin in symlog space.
    pub high: f64,
}

impl Default for TwoHotConfig {
    fn default() -> Self {
        Self {
            bins: 255,
            low: -20.0,
            high: 20.0,
        }
    }
}

/// A discrete distribution over fixed symlog-space bins, read as a scalar through
/// symexp(E\[bin\]).
#[derive(Debug)]
pub struct TwoHot {
    /// Bin centres b_i = low + (high − low)·i/(n − 1), shape (n,).
    bins: Tensor,
    n: i64,
}

impl TwoHot {
    /// The bins of `cfg` on `device`.
    pub fn new(cfg: TwoHotConfig, device: Device) -> Self {
        // Computed in f64 so that the centre bin is exactly 0.
        let step = (cfg.high - cfg.low) / (cfg.bins - 1) as f64;
        let bins = (Tensor::arange(cfg.bins, (Kind::Double, device)) * step + cfg.low)
            .to_kind(Kind::Float);
        Self { bins, n: cfg.bins }
    }

    /// Bin centres, shape (n,).
    pub fn bins(&self) -> &Tensor {
        &self.bins
    }

    /// The two bins around symlog(y) and their weights, for raw scalars `y` (any shape S):
    /// (below, above) indices (S) and (w_below, w_above) (S), w_below + w_above = 1, with the
    /// mass split in proportion to closeness; outside the range (or exactly on the last bin)
    /// both indices are the edge bin and w_below = 1.
    fn neighbours(&self, y: &Tensor) -> (Tensor, Tensor, Tensor, Tensor) {
        let y = symlog(&y.to_kind(Kind::Float));
        let bins = self.bins.to_device(y.device());
        // #{i : b_i ≤ y} by binary search over the sorted centres (the count of a comparison
        // against every bin, without the (S, n) comparison): below = count − 1, above = count.
        // A NaN compares false with every bin: count 0 below (→ bin 0), n above (→ bin n − 1),
        // so its weights are NaN and so is its loss (caught as a non-finite update).
        let count = y.searchsorted(&bins, false, true, "right", None::<Tensor>);
        let nan = y.isnan();
        let below = (&count - 1).clamp(0, self.n - 1).masked_fill(&nan, 0);
        let above = count.clamp(0, self.n - 1).masked_fill(&nan, self.n - 1);
        let d_below = (bins.index_select(0, &below.flatten(0, -1)).view_as(&y) - &y).abs();
        let d_above = (bins.index_select(0, &above.flatten(0, -1)).view_as(&y) - &y).abs();
        let differ = below.ne_tensor(&above);
        let total = &d_below + &d_above;
        // Where both neighbours coincide all the mass goes there; guard the 0/0 of the formula.
        let w_below =
            d_above.where_scalarother(&differ, 1.0) / total.where_scalarother(&differ, 1.0);
        let w_above = Tensor::ones_like(&w_below) - &w_below;
        (below, above, w_below, w_above)
    }

    /// Two-hot target of raw scalars `y` (any shape S) → (S, n): the mass of symlog(y) split
    /// between its two neighbouring bins in proportion to closeness; all on the edge bin outside
    /// the range.
    pub fn encode(&self, y: &Tensor) -> Tensor {
        let (below, above, w_below, w_above) = self.neighbours(y);
        below.one_hot(self.n).to_kind(Kind::Float) * w_below.unsqueeze(-1)
            + above.one_hot(self.n).to_kind(Kind::Float) * w_above.unsqueeze(-1)
    }

    /// Scalar prediction symexp(Σ softmax(logits)·b), logits (S, n) → (S).
    pub fn decode(&self, logits: &Tensor) -> Tensor {
        let p = logits.softmax(-1, Kind::Float);
        let bins = self.bins.to_device(logits.device());
        symexp(&(p * bins).sum_dim_intlist(-1, false, Kind::Float))
    }

    /// Negative log-likelihood of raw scalar targets: −Σ_i twohot(y)_i·log_softmax(logits)_i,
    /// logits (S, n), targets (S) → (S). Targets carry no gradient.
    ///
    /// Only the two bins around each target carry mass, so the sum is read at those two bins
    /// (a gather) instead of over an (S, n) two-hot target: the same two products and one
    /// addition, so the same values and gradients bit for bit (test), without building the
    /// (S, n) target and its product in the forward and backward passes.
    pub fn nll(&self, logits: &Tensor, target: &Tensor) -> Tensor {
        let (below, above, w_below, w_above) = self.neighbours(&target.detach());
        let index = Tensor::stack(&[below, above], -1);
        let weight = Tensor::stack(&[w_below, w_above], -1);
        let logp = logits
            .log_softmax(-1, Kind::Float)
            .gather(-1, &index, false);
        -(logp * weight).sum_dim_intlist(-1, false, Kind::Float)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() < tol, "{a} vs {b}");
    }

    #[test]
    fn symlog_values_by_hand() {
        // ln 2, −ln 6, ln 101 (spec §11.4).
        let x = Tensor::from_slice(&[1.0f32, -5.0, 100.0, 0.0]);
        let y: Vec<f32> = Vec::try_from(symlog(&x)).unwrap();
        close(y[0] as f64, std::f64::consts::LN_2, 1e-6);
        close(y[1] as f64, -1.791759, 1e-6);
        close(y[2] as f64, 4.615121, 1e-5);
        close(y[3] as f64, 0.0, 0.0 + 1e-12);
        let back: Vec<f32> = Vec::try_from(symexp(&symlog(&x))).unwrap();
        for (a, b) in back.iter().zip([1.0, -5.0, 100.0, 0.0]) {
            close(*a as f64, b, 1e-4);
        }
    }

    #[test]
    fn two_hot_matches_hand_computed_bins() {
        let th = TwoHot::new(TwoHotConfig::default(), Device::Cpu);
        let bins: Vec<f32> = Vec::try_from(th.bins()).unwrap();
        close(bins[127] as f64, 0.0, 1e-6);
        close(bins[131] as f64, 0.629921, 1e-6); // 4·40/254
                                                 // (target, lower bin, upper bin, lower weight) — spec §11.4, worked from
                                                 // w = |b_{k+1} − symlog(y)| / spacing with spacing 40/254.
        let cases = [
            (1.0f32, 131, 132, 0.598515),
            (-5.0, 115, 116, 0.377673),
            (100.0, 156, 157, 0.693985),
        ];
        for (y, lo, hi, w) in cases {
            let t: Vec<f32> =
                Vec::try_from(th.encode(&Tensor::from_slice(&[y])).squeeze()).unwrap();
            close(t[lo] as f64, w, 1e-5);
            close(t[hi] as f64, 1.0 - w, 1e-5);
            close(t.iter().sum::<f32>() as f64, 1.0, 1e-5);
            assert_eq!(t.iter().filter(|v| **v != 0.0).count(), 2);
        }
        let t: Vec<f32> =
            Vec::try_from(th.encode(&Tensor::from_slice(&[0.0f32])).squeeze()).unwrap();
        assert_eq!(t[127], 1.0);
        assert_eq!(t.iter().sum::<f32>(), 1.0);
        // Outside the range, and exactly on the last bin: everything on the edge bin.
        let t = th.encode(&Tensor::from_slice(&[1e30f32, -1e30, f32::exp(20.0) - 1.0]));
        let t: Vec<Vec<f32>> = Vec::try_from(t).unwrap();
        assert_eq!(t[0][254], 1.0);
        assert_eq!(t[1][0], 1.0);
        close(t[2][254] as f64, 1.0, 1e-5);
        assert!(t[2].iter().all(|v| v.is_finite()));
    }

    /// Targets that exercise every branch: random raw scalars over many magnitudes, values that
    /// symlog onto a bin centre exactly, zero, both edges, beyond them and infinities.
    fn awkward_targets(th: &TwoHot) -> Tensor {
        let random = Tensor::randn([4000], (Kind::Float, Device::Cpu))
            * Tensor::randn([4000], (Kind::Float, Device::Cpu)).exp2()
            * 4.0;
        let on_bins = symexp(th.bins());
        let special = Tensor::from_slice(&[
            0.0f32,
            -0.0,
            1e30,
            -1e30,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::exp(20.0) - 1.0,
            -(f32::exp(20.0) - 1.0),
        ]);
        Tensor::cat(&[random, on_bins, special], 0)
    }

    /// The bins `neighbours` finds by binary search are those of counting comparisons against
    /// every bin (the formula it replaced): below = #{b ≤ y} − 1, above = n − #{b > y}, clamped.
    #[test]
    fn neighbours_equal_the_counting_formula() {
        tch::manual_seed(3);
        let th = TwoHot::new(TwoHotConfig::default(), Device::Cpu);
        let y = awkward_targets(&th);
        let y = Tensor::cat(&[y, Tensor::from_slice(&[f32::NAN, -f32::NAN])], 0);
        let (below, above, _, _) = th.neighbours(&y);
        let s = symlog(&y).unsqueeze(-1);
        let n = th.n;
        let want_below = (th
            .bins
            .le_tensor(&s)
            .sum_dim_intlist(-1, false, Kind::Int64)
            - 1)
        .clamp(0, n - 1);
        let want_above = (-th
            .bins
            .gt_tensor(&s)
            .sum_dim_intlist(-1, false, Kind::Int64)
            + n)
            .clamp(0, n - 1);
        assert!(below.equal(&want_below));
        assert!(above.equal(&want_above));
    }

    /// `nll` (two gathered bins) equals the formula over the whole two-hot target,
    /// −Σ twohot(y)·log_softmax(logits), bit for bit in value and in the logits' gradient.
    #[test]
    fn nll_equals_the_full_two_hot_cross_entropy_with_gradients() {
        tch::manual_seed(4);
        let th = TwoHot::new(TwoHotConfig::default(), Device::Cpu);
        let y = awkward_targets(&th);
        let s = y.size()[0];
        let logits =
            (Tensor::randn([s, 255], (Kind::Float, Device::Cpu)) * 3.0).set_requires_grad(true);
        let up = Tensor::rand([s], (Kind::Float, Device::Cpu));
        let run = |loss: Tensor| {
            let g =
                Tensor::run_backward(&[(&loss * &up).sum(Kind::Float)], &[&logits], false, false);
            (loss.detach(), g[0].shallow_clone())
        };
        let (new, g_new) = run(th.nll(&logits, &y));
        let full = -(th.encode(&y) * logits.log_softmax(-1, Kind::Float)).sum_dim_intlist(
            -1,
            false,
            Kind::Float,
        );
        let (old, g_old) = run(full);
        assert!(new.isfinite().all().int64_value(&[]) == 1);
        assert!(
            new.equal(&old),
            "values differ by {}",
            (&new - &old).abs().max()
        );
        assert!(
            g_new.equal(&g_old),
            "gradients differ by {}",
            (&g_new - &g_old).abs().max()
        );
    }

    #[test]
    fn decode_inverts_encode_and_zero_logits_give_zero() {
        let th = TwoHot::new(TwoHotConfig::default(), Device::Cpu);
        let y = Tensor::from_slice(&[1.0f32, -5.0, 100.0, 0.3]);
        // log of the two-hot target as logits: softmax gives back the target exactly.
        let logits = th.encode(&y).clamp_min(1e-30).log();
        let back: Vec<f32> = Vec::try_from(th.decode(&logits)).unwrap();
        for (a, b) in back.iter().zip([1.0, -5.0, 100.0, 0.3]) {
            close(*a as f64, b, 2e-3 * b.abs().max(1.0));
        }
        // Uniform softmax: prediction 0, cross-entropy ln 255 = 5.541264 for any target.
        let zero = Tensor::zeros([3, 255], (Kind::Float, Device::Cpu));
        let pred: Vec<f32> = Vec::try_from(th.decode(&zero)).unwrap();
        pred.iter().for_each(|p| close(*p as f64, 0.0, 1e-5));
        let nll: Vec<f32> =
            Vec::try_from(th.nll(&zero, &Tensor::from_slice(&[1.0f32, -7.0, 0.0]))).unwrap();
        nll.iter().for_each(|v| close(*v as f64, 5.541264, 1e-5));
    }
}
