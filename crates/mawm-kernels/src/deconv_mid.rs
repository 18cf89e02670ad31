//! The decoders' middle resampling layers (`csrc/deconv_mid*.cpp`): [`deconv_mid`], a 4×4
//! stride-2 transposed convolution without bias to 8 or 16 channels, register-blocked over
//! output pixels and channels (oneDNN runs these few-channel shapes far below its rate for the
//! encoder's convolutions); the backward is ATen's.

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
    fn mawm_deconv_mid(
        x: *const C_tensor,
        w: *const C_tensor,
        out: *mut *mut C_tensor,
    ) -> *mut c_char;
}

/// The most output channels of the transposed convolution the kernel takes: from 32 on oneDNN
/// is as fast.
pub const MAX_OUT_CHANNELS: i64 = 16;

/// Float CPU tensors on a CPU with AVX2 and FMA, `x` a non-empty (N, C, H, W), `w` 4×4 with
/// `w_in` input channels (the size `x` must have), and 8 or 16 (`out`) output channels of the
/// transposed convolution.
fn applies(x: &Tensor, w: &Tensor, w_in: usize, out: i64) -> bool {
    let (xs, ws) = (x.size(), w.size());
    let cpu_float = |t: &Tensor| t.device() == Device::Cpu && t.kind() == Kind::Float;
    cpu_supported()
        && cpu_float(x)
        && cpu_float(w)
        && xs.len() == 4
        && xs[1..].iter().all(|&d| d > 0)
        && xs[0] > 0
        && ws.len() == 4
        && ws[w_in] == xs[1]
        && ws[2..] == [4, 4]
        && out > 0
        && out % 8 == 0
        && out <= MAX_OUT_CHANNELS
}

/// Whether [`deconv_mid`] takes its inputs: `x` (N, C_in, H, W), `w` (C_in, C_out, 4, 4) with
/// C_out 8 or 16.
pub fn deconv_mid_applies(x: &Tensor, w: &Tensor) -> bool {
    w.dim() == 4 && applies(x, w, 0, w.size()[1])
}

/// `x.conv_transpose2d(w, None, stride 2, padding 1)` (see `deconv_mid_applies`); `None`
/// where it does not apply. Output channels-last; gradients flow to `x` and `w`.
pub fn deconv_mid(x: &Tensor, w: &Tensor) -> Option<Tensor> {
    if !deconv_mid_applies(x, w) {
        return None;
    }
    #[cfg(mawm_kernels)]
    {
        // SAFETY: both handles are live tch tensors for the whole call; the kernel only reads
        // them and hands over a new handle or an error message.
        unsafe {
            call_kernel("deconv_mid", |out| {
                mawm_deconv_mid(x.as_ptr(), w.as_ptr(), out)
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
    use crate::reference::channels_last;
    use crate::reference::{assert_equal, Floats};

    fn check_close(a: &Tensor, b: &Tensor, tol: f64, what: &str) {
        let err = (a - b).abs().max().double_value(&[]);
        let scale = b.abs().max().double_value(&[]);
        assert!(
            err <= tol * (1.0 + scale),
            "{what}: off by {err} (scale {scale})"
        );
    }

    /// `op`'s value on fresh leaves copied from `x0`, `w0` and its gradients for the upstream `up`.
    fn value_and_grads(
        op: &dyn Fn(&Tensor, &Tensor) -> Tensor,
        x0: &Tensor,
        w0: &Tensor,
        up: &Tensor,
    ) -> (Tensor, Vec<Tensor>) {
        let (x, w) = (
            x0.detach().set_requires_grad(true),
            w0.detach().set_requires_grad(true),
        );
        let y = op(&x, &w);
        let g = Tensor::run_backward(&[(&y * up).sum(Kind::Float)], &[&x, &w], false, false);
        (y.detach(), g)
    }

    /// (N, C_in, C_out, H, W): the tiny and small decoders' stages (8 and 16 output channels:
    /// both register blockings), widths that leave a remainder, one image.
    const CASES: [(i64, i64, i64, i64, i64); 6] = [
        (3, 16, 8, 16, 16),
        (2, 32, 16, 8, 8),
        (2, 32, 16, 16, 16),
        (2, 64, 16, 4, 6),
        (1, 5, 8, 3, 7),
        (2, 8, 16, 5, 1),
    ];

    #[test]
    fn fused_deconv_equals_conv_transpose2d_with_gradients() {
        if crate::kernels_missing(module_path!()) {
            return;
        }
        let opts = (Kind::Float, Device::Cpu);
        for (n, cin, cout, h, w) in CASES {
            let x0 = channels_last(&Tensor::randn([n, cin, h, w], opts));
            let w0 = Tensor::randn([cin, cout, 4, 4], opts) * 0.3;
            let up = channels_last(&Tensor::randn([n, cout, 2 * h, 2 * w], opts));
            let run = |op: &dyn Fn(&Tensor, &Tensor) -> Tensor| value_and_grads(op, &x0, &w0, &up);
            let (ya, ga) = run(&|x, w| deconv_mid(x, w).expect("kernel applies"));
            let (yb, gb) = run(&|x, w| {
                x.conv_transpose2d::<&Tensor>(w, None, [2, 2], [1, 1], [0, 0], 1, [1, 1])
            });
            let what = format!("N {n}, {cin} → {cout}, {h}×{w}");
            assert_eq!(ya.size(), yb.size(), "{what}");
            check_close(&ya, &yb, 1e-5, &format!("value, {what}"));
            check_close(&ga[0], &gb[0], 1e-5, &format!("input gradient, {what}"));
            check_close(&ga[1], &gb[1], 1e-5, &format!("weight gradient, {what}"));
        }
    }

    /// The kernel's float operations written out in their order: per output, from zero, one
    /// fused multiply-add per tap of its phase (row-major over the 2 × 2) and input channel
    /// (ascending within a tap).
    fn forward_reference(x: &Tensor, w: &Tensor) -> Tensor {
        let (xs, ws) = (x.size(), w.size());
        let (n, cin, h, wd, cout) = (xs[0], xs[1], xs[2], xs[3], ws[1]);
        let (xf, wf) = (Floats::of(x), Floats::of(w));
        // (kernel index, input offset) of the two taps of phase 0 or 1, per axis.
        let taps = [[(1, 0), (3, -1)], [(0, 1), (2, 0)]];
        let mut y = vec![0f32; (n * cout * 4 * h * wd) as usize];
        for n_ in 0..n {
            for co in 0..cout {
                for oy in 0..2 * h {
                    for ox in 0..2 * wd {
                        let (m, a, l, b) = (oy / 2, (oy % 2) as usize, ox / 2, (ox % 2) as usize);
                        let mut acc = 0f32;
                        for (ky, dy) in taps[a] {
                            for (kx, dx) in taps[b] {
                                for ci in 0..cin {
                                    let x = xf.at(n_, ci, m + dy, l + dx);
                                    acc = x.mul_add(wf.at(ci, co, ky, kx), acc);
                                }
                            }
                        }
                        y[(((n_ * cout + co) * 2 * h + oy) * 2 * wd + ox) as usize] = acc;
                    }
                }
            }
        }
        Tensor::from_slice(&y).view([n, cout, 2 * h, 2 * wd])
    }

    #[test]
    fn the_forward_is_its_float_operations_in_their_order() {
        if crate::kernels_missing(module_path!()) {
            return;
        }
        let opts = (Kind::Float, Device::Cpu);
        for (n, cin, cout, h, w) in CASES {
            let x = channels_last(&Tensor::randn([n, cin, h, w], opts));
            let wt = Tensor::randn([cin, cout, 4, 4], opts) * 0.3;
            let got = deconv_mid(&x, &wt).expect("kernel applies").contiguous();
            let want = forward_reference(&x, &wt);
            assert_equal(&got, &want, &format!("N {n}, {cin} → {cout}, {h}×{w}"));
        }
    }

    #[test]
    fn they_refuse_what_they_do_not_compute() {
        let opts = (Kind::Float, Device::Cpu);
        let x = Tensor::randn([2, 16, 4, 4], opts);
        let w = Tensor::randn([16, 8, 4, 4], opts);
        assert_eq!(deconv_mid_applies(&x, &w), cpu_supported());
        assert!(
            deconv_mid(&x, &Tensor::randn([16, 12, 4, 4], opts)).is_none(),
            "12 outputs"
        );
        assert!(
            deconv_mid(&x, &Tensor::randn([16, 32, 4, 4], opts)).is_none(),
            "32 outputs"
        );
        assert!(
            deconv_mid(&x, &w.narrow(2, 0, 3).narrow(3, 0, 3)).is_none(),
            "3×3"
        );
        assert!(
            deconv_mid(&x.narrow(1, 0, 8), &w).is_none(),
            "channel mismatch"
        );
        assert!(deconv_mid(&x.to_kind(Kind::Double), &w).is_none(), "double");
    }
}
