//! The decoders' last layer fused (`csrc/deconv_out*.cpp`): a 4×4 stride-2 transposed
//! convolution with bias to the 3 image channels (video predictor) or 1 (motion predictor).
//! oneDNN runs this shape — few output channels at full resolution — at a few GFLOP/s.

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
    fn mawm_deconv_out(
        x: *const C_tensor,
        w: *const C_tensor,
        b: *const C_tensor,
        out: *mut *mut C_tensor,
    ) -> *mut c_char;
}

/// The most output channels [`deconv_out`] takes (beyond a few, oneDNN is the faster one).
pub const MAX_OUT_CHANNELS: i64 = 4;

/// Whether [`deconv_out`] takes its inputs: float CPU tensors on a CPU with AVX2 and FMA, `x`
/// (N, C_in, H, W), `w` (C_in, C_out, 4, 4) with C_out ≤ [`MAX_OUT_CHANNELS`], `b` (C_out).
pub fn deconv_out_applies(x: &Tensor, w: &Tensor, b: &Tensor) -> bool {
    let (xs, ws) = (x.size(), w.size());
    let cpu_float = |t: &Tensor| t.device() == Device::Cpu && t.kind() == Kind::Float;
    cpu_supported()
        && cpu_float(x)
        && cpu_float(w)
        && cpu_float(b)
        && xs.len() == 4
        && xs[0] > 0
        && ws.len() == 4
        && ws[0] == xs[1]
        && ws[2..] == [4, 4]
        && (1..=MAX_OUT_CHANNELS).contains(&ws[1])
        && b.size() == [ws[1]]
}

/// `x.conv_transpose2d(w, b, stride 2, padding 1)` for a 4×4 kernel (see
/// `deconv_out_applies`); `None` where it does not apply. Output (N, C_out, 2H, 2W),
/// contiguous; gradients flow to `x`, `w` and `b`.
pub fn deconv_out(x: &Tensor, w: &Tensor, b: &Tensor) -> Option<Tensor> {
    if !deconv_out_applies(x, w, b) {
        return None;
    }
    #[cfg(mawm_kernels)]
    {
        // SAFETY: the three handles are live tch tensors for the whole call; the kernel only
        // reads them and hands over a new handle or an error message.
        unsafe {
            call_kernel("deconv_out", |out| {
                mawm_deconv_out(x.as_ptr(), w.as_ptr(), b.as_ptr(), out)
            })
        }
    }
    #[cfg(not(mawm_kernels))]
    {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layers::channels_last;

    #[test]
    fn fused_deconv_equals_conv_transpose2d_with_gradients() {
        if crate::fused::kernels_missing() {
            return;
        }
        let opts = (Kind::Float, Device::Cpu);
        // (N, C_in, C_out, H, W): the tiny and small decoders' last layers (32-pixel rows, the
        // specialised loops; the backward's vector loops for 8 and 16 input channels), those
        // channel counts at widths that leave a remainder, other sizes (the general loops), one
        // image.
        let cases = [
            (3, 8, 3, 32, 32),
            (2, 8, 1, 32, 32),
            (2, 16, 3, 8, 32),
            (2, 8, 2, 5, 7),
            (1, 16, 4, 3, 5),
            (1, 3, 2, 5, 7),
            (4, 5, 4, 3, 1),
        ];
        for (n, cin, cout, h, w) in cases {
            let x0 = channels_last(&Tensor::randn([n, cin, h, w], opts));
            let w0 = Tensor::randn([cin, cout, 4, 4], opts) * 0.3;
            let b0 = Tensor::randn([cout], opts);
            let up = Tensor::randn([n, cout, 2 * h, 2 * w], opts);
            // Autograd may hand the kernel a channels-last gradient too.
            let up = if n % 2 == 0 { channels_last(&up) } else { up };
            let run = |op: &dyn Fn(&Tensor, &Tensor, &Tensor) -> Tensor| {
                let (x, wt, b) = (
                    x0.detach().set_requires_grad(true),
                    w0.detach().set_requires_grad(true),
                    b0.detach().set_requires_grad(true),
                );
                let y = op(&x, &wt, &b);
                let grads = Tensor::run_backward(
                    &[(&y * &up).sum(Kind::Float)],
                    &[&x, &wt, &b],
                    false,
                    false,
                );
                (y.detach().contiguous(), grads)
            };
            let (ya, ga) = run(&|x, w, b| deconv_out(x, w, b).expect("kernel applies"));
            let (yb, gb) =
                run(&|x, w, b| x.conv_transpose2d(w, Some(b), [2, 2], [1, 1], [0, 0], 1, [1, 1]));
            let what = format!("N {n}, {cin} → {cout}, {h}×{w}");
            assert_eq!(ya.size(), yb.size(), "{what}");
            assert!(ya.allclose(&yb, 1e-5, 1e-5, false), "value, {what}");
            let pairs = [
                ("x", &ga[0], &gb[0]),
                ("w", &ga[1], &gb[1]),
                ("b", &ga[2], &gb[2]),
            ];
            for (name, a, b) in pairs {
                let err = (a - b).abs().max().double_value(&[]);
                let scale = b.abs().max().double_value(&[]);
                assert!(
                    err <= 1e-4 * (1.0 + scale),
                    "gradient of {name}, {what}: off by {err} (scale {scale})"
                );
            }
        }
    }

    #[test]
    fn deconv_out_refuses_what_it_does_not_compute() {
        let opts = (Kind::Float, Device::Cpu);
        let x = Tensor::randn([2, 8, 4, 4], opts);
        let (w, b) = (Tensor::randn([8, 3, 4, 4], opts), Tensor::randn([3], opts));
        assert_eq!(deconv_out_applies(&x, &w, &b), cpu_supported());
        let wide = Tensor::randn([8, 5, 4, 4], opts);
        assert!(
            deconv_out(&x, &wide, &Tensor::randn([5], opts)).is_none(),
            "5 outputs"
        );
        assert!(
            deconv_out(&x, &w.narrow(2, 0, 3).narrow(3, 0, 3), &b).is_none(),
            "3×3"
        );
        assert!(
            deconv_out(&x, &w, &b.narrow(0, 0, 2)).is_none(),
            "bias size"
        );
        assert!(deconv_out(&x.to_kind(Kind::Double), &w, &b).is_none());
    }
}
