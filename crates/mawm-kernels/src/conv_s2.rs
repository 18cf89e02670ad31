//! The encoder's 4×4, stride-2, padding-1 convolutions for inference (`csrc/conv_s2.cpp`):
//! acting and evaluation on a few frames, where no gradient is taken. At one frame each of
//! these convolutions is a small product, and ATen's call around it (primitive descriptor,
//! weight and layout reorders, allocation) costs several times the product itself. The kernel reads the weight packed in
//! blocks of 16 output channels, (ky, kx, C_in, 16) each, which [`PackedWeight`] keeps and
//! repacks only when the weight changed (an optimiser step or a checkpoint load bumps the
//! tensor's version counter).
//!
//! It applies only with autograd off (`tch::no_grad`), to at most [`MAX_BATCH`] frames (larger
//! batches keep oneDNN, which uses the CPU better), C_out a multiple of 8 and W/2 a multiple of
//! 4 — every preset's encoder. Values equal the plain convolution's up to float rounding (the
//! sums run in another order).

#[cfg(mawm_kernels)]
use std::ffi::c_char;
use std::sync::Mutex;

use tch::{Device, Kind, Tensor};
#[cfg(mawm_kernels)]
use torch_sys::C_tensor;

#[cfg(mawm_kernels)]
use super::call_kernel;
use super::cpu_supported;

/// The most frames the kernel takes in one call.
pub const MAX_BATCH: i64 = 8;

#[cfg(mawm_kernels)]
extern "C" {
    fn mawm_conv_s2(
        x: *const C_tensor,
        wp: *const C_tensor,
        out: *mut *mut C_tensor,
    ) -> *mut c_char;
    fn mawm_grad_enabled() -> bool;
    fn mawm_tensor_version(t: *const C_tensor) -> i64;
}

/// Whether autograd records operations on this thread (false inside `tch::no_grad`).
fn grad_enabled() -> bool {
    #[cfg(mawm_kernels)]
    {
        // SAFETY: reads a thread-local flag of libtorch.
        unsafe { mawm_grad_enabled() }
    }
    #[cfg(not(mawm_kernels))]
    {
        true
    }
}

/// Whether [`PackedWeight::conv`] takes its inputs: autograd off, float CPU tensors on a CPU
/// with AVX2 and FMA, `x` (N, C, H, W) with 1 ≤ N ≤ [`MAX_BATCH`], even H and W/2 a multiple of
/// 4, `w` (C_out, C, 4, 4) with C_out a multiple of 8.
pub fn conv_s2_applies(x: &Tensor, w: &Tensor) -> bool {
    let (xs, ws) = (x.size(), w.size());
    let cpu_float = |t: &Tensor| t.device() == Device::Cpu && t.kind() == Kind::Float;
    // Autograd first: the training forward (grad on) passes here on every stride-2 convolution.
    !grad_enabled()
        && cpu_supported()
        && cpu_float(x)
        && cpu_float(w)
        && xs.len() == 4
        && (1..=MAX_BATCH).contains(&xs[0])
        && xs[2] > 0
        && xs[2] % 2 == 0
        && xs[3] > 0
        && (xs[3] / 2) % 4 == 0
        && xs[3] % 2 == 0
        && ws.len() == 4
        && ws[1] == xs[1]
        && ws[2..] == [4, 4]
        && ws[0] % 8 == 0
}

/// A weight's packed copy for the kernel, with the version of the weight it was made from.
#[derive(Debug)]
struct Packed {
    version: i64,
    data_ptr: usize,
    packed: Tensor,
}

/// The packed copy of one convolution's weight (blocks of 16 output channels, see `pack`),
/// made on first use and again whenever the weight has changed since.
#[derive(Debug, Default)]
pub struct PackedWeight {
    cache: Mutex<Option<Packed>>,
}

impl PackedWeight {
    /// `x.conv2d(w, None, stride 2, padding 1)` for a 4×4 kernel (see `conv_s2_applies`);
    /// `None` where it does not apply. Output channels-last.
    pub fn conv(&self, x: &Tensor, w: &Tensor) -> Option<Tensor> {
        if !conv_s2_applies(x, w) {
            return None;
        }
        #[cfg(mawm_kernels)]
        {
            // SAFETY: `w` is a live tch tensor; the call only reads its version counter.
            let version = unsafe { mawm_tensor_version(w.as_ptr()) };
            let data_ptr = w.data_ptr() as usize;
            // A poisoned lock only means another thread panicked mid-repack: repack.
            let mut cache = self.cache.lock().unwrap_or_else(|e| e.into_inner());
            let fresh =
                matches!(&*cache, Some(p) if p.version == version && p.data_ptr == data_ptr);
            if !fresh {
                let packed = pack(&w.detach());
                *cache = Some(Packed {
                    version,
                    data_ptr,
                    packed,
                });
            }
            // A handle of its own, so that other threads acting with the same weights need
            // not wait for this call.
            let packed = cache.as_ref()?.packed.shallow_clone();
            drop(cache);
            // SAFETY: both handles are live tch tensors for the whole call; the kernel only
            // reads them and hands over a new handle or an error message.
            unsafe {
                call_kernel("conv_s2", |out| {
                    mawm_conv_s2(x.as_ptr(), packed.as_ptr(), out)
                })
            }
        }
        #[cfg(not(mawm_kernels))]
        {
            None
        }
    }
}

/// (C_out, C_in, 4, 4) → blocks of 16 output channels (the last one 8 wide where C_out is 8
/// more than a multiple of 16), each laid out (ky, kx, C_in, 16), held as (C_out, 16·C_in).
#[cfg(mawm_kernels)]
fn pack(w: &Tensor) -> Tensor {
    let s = w.size();
    let (cout, cin) = (s[0], s[1]);
    let whole = cout / 16 * 16;
    let mut parts = Vec::new();
    if whole > 0 {
        let blocks = w.narrow(0, 0, whole).view([whole / 16, 16, cin, 4, 4]);
        parts.push(blocks.permute([0, 3, 4, 2, 1]).contiguous().view([-1]));
    }
    if whole < cout {
        let rest = w.narrow(0, whole, cout - whole);
        parts.push(rest.permute([2, 3, 1, 0]).contiguous().view([-1]));
    }
    Tensor::cat(&parts, 0).view([cout, 16 * cin])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::channels_last;

    fn plain(x: &Tensor, w: &Tensor) -> Tensor {
        x.conv2d::<&Tensor>(w, None, [2, 2], [1, 1], [1, 1], 1)
    }

    /// Every preset's encoder shapes at one and a few frames, plus odd channel counts: the
    /// same values as the plain convolution up to float rounding, in channels-last order.
    #[test]
    fn conv_s2_equals_conv2d() {
        if crate::kernels_missing(module_path!()) {
            return;
        }
        let opts = (Kind::Float, Device::Cpu);
        let cases = [
            (1, 3, 8, 64, 64),
            (1, 8, 16, 32, 32),
            (1, 16, 32, 16, 16),
            (1, 32, 64, 8, 8),
            (1, 3, 16, 64, 64),
            (2, 64, 128, 8, 8),
            (1, 128, 256, 8, 8),
            (8, 5, 24, 16, 8),
            (3, 1, 8, 10, 24),
        ];
        for (n, cin, cout, h, wd) in cases {
            let x = channels_last(&Tensor::randn([n, cin, h, wd], opts));
            let w = Tensor::randn([cout, cin, 4, 4], opts) * 0.3;
            let packed = PackedWeight::default();
            let (a, b) = tch::no_grad(|| (packed.conv(&x, &w), plain(&x, &w)));
            let a = a.unwrap_or_else(|| panic!("applies to N {n}, {cin} → {cout}, {h}×{wd}"));
            assert_eq!(a.size(), b.size());
            assert_eq!(
                a.stride(),
                channels_last(&b).stride(),
                "channels-last output"
            );
            let err = (&a - &b).abs().max().double_value(&[]);
            let scale = b.abs().max().double_value(&[]);
            assert!(
                err <= 1e-5 * (1.0 + scale),
                "N {n}, {cin} → {cout}, {h}×{wd}: off by {err} (scale {scale})"
            );
            // A planar input gives the same values.
            let c = tch::no_grad(|| packed.conv(&x.contiguous(), &w)).expect("applies");
            assert!(c.equal(&a));
        }
    }

    /// A weight changed in place (as an optimiser step or a checkpoint load changes it) is
    /// repacked before the next call.
    #[test]
    fn conv_s2_repacks_a_changed_weight() {
        if crate::kernels_missing(module_path!()) {
            return;
        }
        let opts = (Kind::Float, Device::Cpu);
        let x = Tensor::randn([1, 8, 16, 16], opts);
        let w = Tensor::randn([16, 8, 4, 4], opts).set_requires_grad(true);
        let packed = PackedWeight::default();
        tch::no_grad(|| {
            let first = packed.conv(&x, &w).expect("applies");
            let _ = w.shallow_clone().g_mul_scalar_(-2.0);
            let second = packed.conv(&x, &w).expect("applies");
            let want = plain(&x, &w);
            let err = (&second - &want).abs().max().double_value(&[]);
            assert!(err <= 1e-4, "stale packed weight: off by {err}");
            let flipped = (&first * -2.0 - &second).abs().max().double_value(&[]);
            assert!(flipped <= 1e-4, "{flipped}");
        });
    }

    #[test]
    fn conv_s2_refuses_what_it_does_not_compute() {
        let opts = (Kind::Float, Device::Cpu);
        let x = Tensor::randn([1, 8, 16, 16], opts);
        let w = Tensor::randn([16, 8, 4, 4], opts);
        let packed = PackedWeight::default();
        // Autograd on: the training forward keeps ATen's convolution (and its backward).
        assert!(packed.conv(&x, &w).is_none());
        tch::no_grad(|| {
            assert_eq!(packed.conv(&x, &w).is_some(), cpu_supported());
            let big = Tensor::randn([MAX_BATCH + 1, 8, 16, 16], opts);
            assert!(packed.conv(&big, &w).is_none(), "large batch");
            assert!(packed.conv(&x, &w.narrow(0, 0, 12)).is_none(), "C_out 12");
            assert!(packed.conv(&x.narrow(3, 0, 12), &w).is_none(), "W/2 = 6");
            assert!(
                packed
                    .conv(&x, &w.narrow(2, 0, 3).narrow(3, 0, 3))
                    .is_none(),
                "3×3 kernel"
            );
            assert!(packed
                .conv(&x.to_kind(Kind::Double), &w.to_kind(Kind::Double))
                .is_none());
        });
    }
}
