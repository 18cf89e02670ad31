//! The encoder's first convolution with a fused input gradient (`csrc/conv_in.cpp`): 4×4,
//! stride 2, padding 1, no bias, from the 1–4 image channels. The forward and the weight
//! gradient are ATen's (the same values as the plain convolution); the input gradient — a
//! transposed convolution back to the few image channels at full size, a shape oneDNN runs
//! slowly — is the decoders'
//! [`super::deconv_out`] forward loop. It only matters when the input needs a gradient (CBAM-in
//! before it), so it applies only then.

#[cfg(mawm_kernels)]
use std::ffi::c_char;

use tch::{Device, Kind, Tensor};
#[cfg(mawm_kernels)]
use torch_sys::C_tensor;

#[cfg(mawm_kernels)]
use super::call_kernel;
use super::cpu_supported;
use super::deconv_out::MAX_OUT_CHANNELS;

#[cfg(mawm_kernels)]
extern "C" {
    fn mawm_conv_in(x: *const C_tensor, w: *const C_tensor, out: *mut *mut C_tensor)
        -> *mut c_char;
}

/// Whether [`conv_in`] takes its inputs: float CPU tensors on a CPU with AVX2 and FMA, `x`
/// (N, C, H, W) with even H and W that needs a gradient, `w` (C_out, C, 4, 4) with C ≤ 4.
pub fn conv_in_applies(x: &Tensor, w: &Tensor) -> bool {
    let (xs, ws) = (x.size(), w.size());
    let cpu_float = |t: &Tensor| t.device() == Device::Cpu && t.kind() == Kind::Float;
    cpu_supported()
        && x.requires_grad()
        && cpu_float(x)
        && cpu_float(w)
        && xs.len() == 4
        && xs[0] > 0
        && xs[2] % 2 == 0
        && xs[3] % 2 == 0
        && ws.len() == 4
        && ws[1] == xs[1]
        && ws[2..] == [4, 4]
        && (1..=MAX_OUT_CHANNELS).contains(&ws[1])
}

/// `x.conv2d(w, None, stride 2, padding 1)` for a 4×4 kernel (see `conv_in_applies`); `None`
/// where it does not apply. Output channels-last (as the plain call gives for a channels-last
/// input); gradients flow to `x` and `w`.
pub fn conv_in(x: &Tensor, w: &Tensor) -> Option<Tensor> {
    if !conv_in_applies(x, w) {
        return None;
    }
    #[cfg(mawm_kernels)]
    {
        // SAFETY: both handles are live tch tensors for the whole call; the kernel only reads
        // them and hands over a new handle or an error message.
        unsafe { call_kernel("conv_in", |out| mawm_conv_in(x.as_ptr(), w.as_ptr(), out)) }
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

    /// Values and the weight gradient equal the plain convolution's bit for bit; the input
    /// gradient up to float rounding.
    #[test]
    fn fused_conv_in_equals_conv2d_with_gradients() {
        if crate::kernels_missing(module_path!()) {
            return;
        }
        let opts = (Kind::Float, Device::Cpu);
        // (N, C_in, C_out, H, W) of the input image: the tiny and small encoders' first layer
        // (64×64, the 32-pixel specialised loop), other sizes (the general loop).
        let cases = [
            (3, 3, 8, 64, 64),
            (2, 3, 16, 64, 64),
            (2, 1, 4, 10, 14),
            (1, 4, 5, 6, 2),
        ];
        for (n, cin, cout, h, w) in cases {
            let x0 = Tensor::randn([n, cin, h, w], opts);
            let w0 = Tensor::randn([cout, cin, 4, 4], opts) * 0.3;
            let up = channels_last(&Tensor::randn([n, cout, h / 2, w / 2], opts));
            let run = |op: &dyn Fn(&Tensor, &Tensor) -> Tensor| {
                let (x, wt) = (
                    x0.detach().set_requires_grad(true),
                    w0.detach().set_requires_grad(true),
                );
                let y = op(&x, &wt);
                let grads =
                    Tensor::run_backward(&[(&y * &up).sum(Kind::Float)], &[&x, &wt], false, false);
                (y.detach(), grads)
            };
            let (ya, ga) = run(&|x, w| conv_in(x, w).expect("kernel applies"));
            let (yb, gb) =
                run(&|x, w| channels_last(x).conv2d::<&Tensor>(w, None, [2, 2], [1, 1], [1, 1], 1));
            let what = format!("N {n}, {cin} → {cout}, {h}×{w}");
            assert_eq!(ya.size(), yb.size(), "{what}");
            assert!(ya.equal(&yb), "value, {what}");
            assert!(ga[1].equal(&gb[1]), "weight gradient, {what}");
            let err = (&ga[0] - &gb[0]).abs().max().double_value(&[]);
            let scale = gb[0].abs().max().double_value(&[]);
            assert!(
                err <= 1e-5 * (1.0 + scale),
                "input gradient, {what}: off by {err} (scale {scale})"
            );
        }
    }

    #[test]
    fn conv_in_refuses_what_it_does_not_compute() {
        let opts = (Kind::Float, Device::Cpu);
        let x = Tensor::randn([2, 3, 8, 8], opts).set_requires_grad(true);
        let w = Tensor::randn([8, 3, 4, 4], opts);
        assert_eq!(conv_in_applies(&x, &w), cpu_supported());
        assert!(conv_in(&x.detach(), &w).is_none(), "no input gradient");
        let wide = Tensor::randn([8, 5, 4, 4], opts);
        let x5 = Tensor::randn([2, 5, 8, 8], opts).set_requires_grad(true);
        assert!(conv_in(&x5, &wide).is_none(), "5 input channels");
        assert!(
            conv_in(&x, &w.narrow(2, 0, 3).narrow(3, 0, 3)).is_none(),
            "3×3"
        );
        let odd = Tensor::randn([2, 3, 7, 8], opts).set_requires_grad(true);
        assert!(conv_in(&odd, &w).is_none(), "odd height");
        assert!(conv_in(&x.to_kind(Kind::Double), &w).is_none());
    }
}
