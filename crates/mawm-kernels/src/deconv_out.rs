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
    use crate::reference::channels_last;
    use crate::reference::{assert_equal, Floats};

    #[test]
    fn fused_deconv_equals_conv_transpose2d_with_gradients() {
        if crate::kernels_missing(module_path!()) {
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

    /// The forward's float operations written out in their order: per output, the bias, then
    /// for each input channel and each of the phase's two kernel rows one multiply, one fused
    /// multiply-add and one add (`acc + fma(w_a, x_a, w_b·x_b)`).
    fn forward_reference(x: &Tensor, w: &Tensor, b: &Tensor) -> Tensor {
        let (xs, ws) = (x.size(), w.size());
        let (n, cin, h, wd, cout) = (xs[0], xs[1], xs[2], xs[3], ws[1]);
        let (xf, wf) = (Floats::of(x), Floats::of(w));
        let bv: Vec<f32> = Vec::try_from(b).expect("floats");
        // (kernel row, input row offset) of the two taps of row phase 0 and 1.
        let taps = [[(1, 0), (3, -1)], [(0, 1), (2, 0)]];
        let mut y = vec![0f32; (n * cout * 4 * h * wd) as usize];
        for n_ in 0..n {
            for co in 0..cout {
                for a in 0..2 {
                    for m in 0..h {
                        for l in 0..wd {
                            let (mut acc0, mut acc1) = (bv[co as usize], bv[co as usize]);
                            for ci in 0..cin {
                                for (ky, off) in taps[a as usize] {
                                    let r = |j: i64| xf.at(n_, ci, m + off, j);
                                    let wt = |kx: i64| wf.at(ci, co, ky, kx);
                                    acc0 += wt(1).mul_add(r(l), wt(3) * r(l - 1));
                                    acc1 += wt(0).mul_add(r(l + 1), wt(2) * r(l));
                                }
                            }
                            let row = ((n_ * cout + co) * 2 * h + 2 * m + a) * 2 * wd;
                            y[(row + 2 * l) as usize] = acc0;
                            y[(row + 2 * l + 1) as usize] = acc1;
                        }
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
        // The presets' shapes (32-pixel rows; 8, 16 and 32 input channels, 3 and 1 outputs),
        // a width in 8-column pieces beyond 32 and widths with a remainder.
        for (n, cin, cout, h, w) in [
            (2, 8, 3, 32, 32),
            (2, 16, 1, 32, 32),
            (1, 32, 3, 4, 32),
            (1, 8, 1, 3, 56),
            (2, 8, 2, 5, 7),
            (1, 3, 4, 3, 13),
        ] {
            let x = channels_last(&Tensor::randn([n, cin, h, w], opts));
            let wt = Tensor::randn([cin, cout, 4, 4], opts) * 0.3;
            let b = Tensor::randn([cout], opts);
            let got = deconv_out(&x, &wt, &b).expect("kernel applies");
            let want = forward_reference(&x, &wt, &b);
            assert_equal(&got, &want, &format!("N {n}, {cin} → {cout}, {h}×{w}"));
        }
    }

    /// The backward's float operations for 8 or 16 input channels written out in their order,
    /// on one thread: dx as one fused multiply-add per (output channel, kernel row, kernel
    /// column) in that order; each image's dw as a float sum over its pixels in row-major order
    /// (fused multiply-adds), the images' sums added in double.
    fn backward_reference(x: &Tensor, w: &Tensor, dy: &Tensor) -> (Tensor, Tensor) {
        let (xs, ws) = (x.size(), w.size());
        let (n, cin, h, wd, cout) = (xs[0], xs[1], xs[2], xs[3], ws[1]);
        let (xf, wf, df) = (Floats::of(x), Floats::of(w), Floats::of(dy));
        // dy at output pixel (2i − 1 + ky, 2j − 1 + kx), zero outside the image.
        let d = |n: i64, co: i64, i: i64, j: i64, ky: i64, kx: i64| {
            df.at(n, co, 2 * i - 1 + ky, 2 * j - 1 + kx)
        };
        let mut dx = vec![0f32; (n * cin * h * wd) as usize];
        let mut dw = vec![0f64; (cin * cout * 16) as usize];
        for n_ in 0..n {
            for ci in 0..cin {
                for i in 0..h {
                    for j in 0..wd {
                        let mut acc = 0f32;
                        for co in 0..cout {
                            for ky in 0..4 {
                                for kx in 0..4 {
                                    acc =
                                        d(n_, co, i, j, ky, kx).mul_add(wf.at(ci, co, ky, kx), acc);
                                }
                            }
                        }
                        dx[(((n_ * cin + ci) * h + i) * wd + j) as usize] = acc;
                    }
                }
                for co in 0..cout {
                    for ky in 0..4 {
                        for kx in 0..4 {
                            let mut acc = 0f32;
                            for i in 0..h {
                                for j in 0..wd {
                                    acc = d(n_, co, i, j, ky, kx).mul_add(xf.at(n_, ci, i, j), acc);
                                }
                            }
                            dw[(((ci * cout + co) * 4 + ky) * 4 + kx) as usize] += f64::from(acc);
                        }
                    }
                }
            }
        }
        let dw: Vec<f32> = dw.into_iter().map(|v| v as f32).collect();
        (
            Tensor::from_slice(&dx).view([n, cin, h, wd]),
            Tensor::from_slice(&dw).view([cin, cout, 4, 4]),
        )
    }

    #[test]
    fn the_backward_is_its_float_operations_in_their_order() {
        if crate::kernels_missing(module_path!()) {
            return;
        }
        // One thread: the images' dw sums are then added in image order.
        tch::set_num_threads(1);
        let opts = (Kind::Float, Device::Cpu);
        // The presets' shapes and an odd width (the single-pixel tail of the weight gradient).
        for (n, cin, cout, h, w) in [
            (2, 8, 3, 32, 32),
            (2, 16, 1, 32, 32),
            (1, 8, 2, 4, 7),
            (2, 16, 3, 3, 5),
        ] {
            let x = channels_last(&Tensor::randn([n, cin, h, w], opts)).set_requires_grad(true);
            let wt = (Tensor::randn([cin, cout, 4, 4], opts) * 0.3).set_requires_grad(true);
            let b = Tensor::randn([cout], opts).set_requires_grad(true);
            let up = Tensor::randn([n, cout, 2 * h, 2 * w], opts);
            let y = deconv_out(&x, &wt, &b).expect("kernel applies");
            let g = Tensor::run_backward(&[(&y * &up).sum(Kind::Float)], &[&x, &wt], false, false);
            let (dx, dw) = backward_reference(&x.detach(), &wt.detach(), &up);
            let what = format!("N {n}, {cin} → {cout}, {h}×{w}");
            assert_equal(&g[0], &dx, &format!("dx, {what}"));
            assert_equal(&g[1], &dw, &format!("dw, {what}"));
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
