//! An affine map of a few rows, in inference, on two cores (the acting step). At one frame the
//! RSSM's and the actor's large layers are matrix–vector products: reading the weight from
//! memory bounds them, one core reads it (MKL's gemv runs on one thread at these sizes) and
//! the other waits. Here each core computes half of the output features, with the same
//! libtorch kernel on its half of the weight's rows — the same dot product for every output
//! as before, so the result is equal bit for bit (`tests`), and which core computes which half
//! is fixed. Two cores read memory faster than one.

use tch::{Device, Tensor};

use crate::runtime::inference::{self, inference_mode};
use crate::runtime::two_cores;

/// At most this many rows (acting reads one frame per environment).
const MAX_ROWS: i64 = 4;
/// Weights of at least this many entries (2 MiB): below it handing half to the second core
/// costs about what it saves.
const MIN_WEIGHT: usize = 1 << 19;
/// The split point is a multiple of this many output features (so that each half's rows are
/// blocked as the whole weight's are).
const ALIGN: i64 = 16;

/// x·Wᵀ + b with the output features split over two cores, where that pays: a CPU tensor of
/// at most [`MAX_ROWS`] rows, a weight of at least [`MIN_WEIGHT`] entries, two intra-op
/// threads and this thread in inference mode. `None` elsewhere (the caller runs `linear`).
pub(crate) fn linear(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> Option<Tensor> {
    // Every `Linear::forward` asks, training included: the tests that rule out most calls
    // first (a small weight: all of `tiny`; no inference mode: every training step).
    let worth = w.numel() >= MIN_WEIGHT
        && inference::is_enabled()
        && x.dim() == 2
        && x.size()[0] <= MAX_ROWS
        && w.size()[0] >= 2 * ALIGN
        && x.device() == Device::Cpu
        && two_cores::available()
        && crate::runtime::speed_paths::is_on(crate::runtime::SpeedPath::SplitLinear);
    worth.then(|| halves(x, w, b))
}

/// The two halves of x·Wᵀ + b, one per core, side by side.
fn halves(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> Tensor {
    let n = w.size()[0];
    let h = n / 2 / ALIGN * ALIGN;
    let part = |start: i64, len: i64| {
        let bias = b.map(|b| b.narrow(0, start, len));
        x.linear(&w.narrow(0, start, len), bias.as_ref())
    };
    // SAFETY: both pieces only read `x`, `w` and `b` and make their own outputs. The second
    // runs on another thread, which enters inference mode itself (it is per thread).
    let (lo, hi) = unsafe { two_cores::join(|| part(0, h), || inference_mode(|| part(h, n - h))) };
    Tensor::cat(&[lo, hi], 1)
}

#[cfg(test)]
mod tests {
    use tch::{Device, Kind, Tensor};

    use super::*;

    #[test]
    fn the_split_product_equals_the_whole_bit_for_bit() {
        // Two intra-op threads (this test thread's own setting), so that the halves do run on
        // two cores where the build has the glue.
        crate::runtime::set_threads(2);
        assert_eq!(two_cores::available(), crate::nn::kernels::BUILT);
        let opts = (Kind::Float, Device::Cpu);
        // The acting step's layers at `paper` (RSSM input, GRU, posterior, its logits, the
        // actor's first layer) and two shapes with remainders.
        for (rows, k, n, bias) in [
            (1, 2054, 512, false),
            (1, 1024, 1536, false),
            (1, 4608, 512, false),
            (1, 512, 2048, true),
            (1, 2560, 512, false),
            (3, 1031, 1000, true),
            (4, 700, 1112, true),
        ] {
            let x = Tensor::randn([rows, k], opts);
            let w = Tensor::randn([n, k], opts).set_requires_grad(true);
            let b = bias.then(|| Tensor::randn([n], opts).set_requires_grad(true));
            let whole = tch::no_grad(|| x.linear(&w, b.as_ref()));
            let split = inference_mode(|| linear(&x, &w, b.as_ref()));
            assert_eq!(
                split.is_some(),
                crate::nn::kernels::BUILT,
                "{rows}×{k}·{n}: taken"
            );
            // The halves themselves, also where the build runs them in turn.
            let halves = inference_mode(|| halves(&x, &w, b.as_ref()));
            for got in split.iter().chain([&halves]) {
                assert_eq!(got.size(), [rows, n]);
                assert!(got.equal(&whole), "{rows}×{k}·{n}: differs");
            }
        }
    }

    #[test]
    fn only_small_batches_in_inference_mode_are_split() {
        crate::runtime::set_threads(2);
        let opts = (Kind::Float, Device::Cpu);
        let w = Tensor::randn([512, 2048], opts);
        let one = Tensor::randn([1, 2048], opts);
        assert!(tch::no_grad(|| linear(&one, &w, None)).is_none(), "no_grad");
        let many = Tensor::randn([MAX_ROWS + 1, 2048], opts);
        assert!(inference_mode(|| linear(&many, &w, None)).is_none(), "rows");
        let small = Tensor::randn([64, 2048], opts);
        assert!(
            inference_mode(|| linear(&one, &small, None)).is_none(),
            "weight"
        );
        crate::runtime::set_threads(1);
        assert!(
            inference_mode(|| linear(&one, &w, None)).is_none(),
            "one thread"
        );
    }
}
