//! The per-pixel channel LayerNorm + affine + SiLU of every conv stage, fused
//! (`csrc/channel_norm_silu*.cpp`): as separate ATen ops (permute, LayerNorm, multiply, add,
//! SiLU and their backwards) it cost a dozen passes, about a fifth of a `tiny` world-model step.

#[cfg(mawm_kernels)]
use std::ffi::c_char;

use tch::{Device, Kind, Tensor};
#[cfg(mawm_kernels)]
use torch_sys::C_tensor;

#[cfg(mawm_kernels)]
use super::call_kernel;
use super::cpu_supported;

#[cfg(mawm_kernels)]
extern "C" {
    fn mawm_channel_norm_silu(
        x: *const C_tensor,
        w: *const C_tensor,
        b: *const C_tensor,
        eps: f64,
        out: *mut *mut C_tensor,
    ) -> *mut c_char;
}

/// Whether [`channel_norm_silu`] takes `x`: a 4-D float CPU tensor in channels-last order, on
/// a CPU with AVX2 and FMA.
pub fn applies(x: &Tensor) -> bool {
    cpu_supported()
        && x.device() == Device::Cpu
        && x.kind() == Kind::Float
        && x.dim() == 4
        && x.permute([0, 2, 3, 1]).is_contiguous()
}

/// SiLU(LayerNorm_C(x)·w + b) per pixel, for `x` (N, C, H, W) channels-last (see `applies`);
/// `None` if the kernel refused (the caller then composes the ops). Output channels-last.
pub fn channel_norm_silu(x: &Tensor, w: &Tensor, b: &Tensor, eps: f64) -> Option<Tensor> {
    if !applies(x) {
        return None;
    }
    #[cfg(mawm_kernels)]
    {
        // SAFETY: the three handles are live tch tensors (`at::Tensor*`) for the whole call; the
        // kernel only reads them and, on success, hands over a new handle in `out`, which
        // `Tensor::from_ptr` takes ownership of. On failure it returns a message we free.
        unsafe {
            call_kernel("channel_norm_silu", |out| {
                mawm_channel_norm_silu(x.as_ptr(), w.as_ptr(), b.as_ptr(), eps, out)
            })
        }
    }
    #[cfg(not(mawm_kernels))]
    {
        let _ = (w, b, eps);
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::channels_last;
    /// The conv stages' LayerNorm ε (mawm-core's `LN_EPS`).
    const LN_EPS: f64 = 1e-3;

    /// The composition the kernel replaces: permute, LayerNorm with affine, permute, SiLU.
    fn composed(x: &Tensor, w: &Tensor, b: &Tensor) -> Tensor {
        let c = x.size()[1];
        x.permute([0, 2, 3, 1])
            .layer_norm([c], Some(w), Some(b), LN_EPS, true)
            .permute([0, 3, 1, 2])
            .silu()
    }

    #[test]
    fn fused_norm_silu_equals_the_composition_with_gradients() {
        if crate::kernels_missing(module_path!()) {
            return;
        }
        for (n, c, side) in [(3, 8, 5), (2, 16, 7), (4, 3, 4), (2, 64, 3), (5, 32, 16)] {
            let x0 = channels_last(
                &(Tensor::randn([n, c, side, side], (Kind::Float, Device::Cpu)) * 1.5 + 0.3),
            );
            compare_on(&x0, &format!("C = {c}"));
        }
    }

    /// Values and the three gradients of the kernel and of the composition on `x0` (with a
    /// non-channels-last upstream gradient, as autograd may deliver); NaN where either has NaN
    /// must be NaN in both.
    fn compare_on(x0: &Tensor, what: &str) {
        compare_within(x0, what, 1e-4)
    }

    /// [`compare_on`] with gradient tolerance `tol` (relative and absolute; a tenth of it for
    /// the values).
    fn compare_within(x0: &Tensor, what: &str, tol: f64) {
        let c = x0.size()[1];
        let w0 = Tensor::randn([c], (Kind::Float, Device::Cpu));
        let b0 = Tensor::randn([c], (Kind::Float, Device::Cpu));
        let up = Tensor::randn(x0.size(), (Kind::Float, Device::Cpu));
        let run = |f: &dyn Fn(&Tensor, &Tensor, &Tensor) -> Tensor| {
            let (x, w, b) = (
                x0.detach().set_requires_grad(true),
                w0.detach().set_requires_grad(true),
                b0.detach().set_requires_grad(true),
            );
            let y = f(&x, &w, &b);
            let g =
                Tensor::run_backward(&[(&y * &up).sum(Kind::Float)], &[&x, &w, &b], false, false);
            (y.detach().contiguous(), g)
        };
        let (ya, ga) = run(&|x, w, b| channel_norm_silu(x, w, b, LN_EPS).expect("kernel applies"));
        let (yb, gb) = run(&composed);
        assert!(
            ya.allclose(&yb, tol / 10.0, tol / 10.0, true),
            "value, {what}: {ya:?} vs {yb:?}"
        );
        for (k, (a, b)) in ga.iter().zip(&gb).enumerate() {
            assert!(
                a.allclose(b, tol, tol, true),
                "gradient {k}, {what}: {a:?} vs {b:?}"
            );
        }
    }

    #[test]
    fn fused_norm_silu_on_zero_variance_and_non_finite_pixels() {
        if crate::kernels_missing(module_path!()) {
            return;
        }
        for c in [3, 8, 16] {
            // Every pixel's channels equal (variance 0: the normalised value is 0, y = SiLU(b)),
            // and a map with some constant pixels among ordinary ones.
            let flat = Tensor::randn([2, 1, 5, 5], (Kind::Float, Device::Cpu)).repeat([1, c, 1, 1]);
            // There x − μ is 0 only up to rounding, which the gradient multiplies by 1/√ε: the
            // two summation orders may differ by that much more.
            compare_within(
                &channels_last(&flat),
                &format!("all pixels constant, C = {c}"),
                1e-4 / LN_EPS.sqrt(),
            );
            let mixed = Tensor::randn([2, c, 5, 5], (Kind::Float, Device::Cpu));
            mixed.narrow(2, 1, 2).copy_(&Tensor::full(
                [2, c, 2, 5],
                0.75,
                (Kind::Float, Device::Cpu),
            ));
            compare_on(
                &channels_last(&mixed),
                &format!("constant rows among others, C = {c}"),
            );
            // +inf, −inf and NaN in single channels of three pixels.
            for bad in [f64::INFINITY, f64::NEG_INFINITY, f64::NAN] {
                let x = Tensor::randn([2, c, 4, 4], (Kind::Float, Device::Cpu));
                let _ = x.get(0).get(c - 1).get(1).get(2).fill_(bad);
                let _ = x.get(1).get(0).get(3).get(0).fill_(bad);
                compare_on(&channels_last(&x), &format!("{bad} in two pixels, C = {c}"));
            }
        }
    }

    #[test]
    fn falls_back_where_it_does_not_apply() {
        let x = Tensor::randn([2, 4, 3, 3], (Kind::Float, Device::Cpu));
        let w = Tensor::ones([4], (Kind::Float, Device::Cpu));
        assert!(!applies(&x), "NCHW-contiguous");
        assert!(channel_norm_silu(&x, &w, &w, LN_EPS).is_none());
        assert!(!applies(&channels_last(&x).to_kind(Kind::Double)));
        // A 1-channel map is both layouts at once; the kernel takes it where it exists.
        let one = Tensor::randn([2, 1, 3, 3], (Kind::Float, Device::Cpu));
        assert_eq!(applies(&one), cpu_supported());
    }
}
