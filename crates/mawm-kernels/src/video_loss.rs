//! The motion-aware video loss (eq. 8) fused (`csrc/video_loss*.cpp`): as ATen ops it turns
//! the u8 frames into targets (two passes), then difference, square, pixel weight, product and
//! sum over every frame, and most of those again backward. One pass forward, one backward.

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
    fn mawm_video_loss(
        pred: *const C_tensor,
        frames: *const C_tensor,
        mask: *const C_tensor,
        gate: *const C_tensor,
        omega: f64,
        out: *mut *mut C_tensor,
    ) -> *mut c_char;
}

/// Whether [`video_loss`] takes its inputs: on a CPU with AVX2 and FMA, `pred` float
/// (B, T, C, H, W), `frames` u8 of the same shape, `mask` float (B, T, H, W), `gate` float
/// (B, T), and no gradient needed but `pred`'s.
pub fn video_loss_applies(pred: &Tensor, frames: &Tensor, mask: &Tensor, gate: &Tensor) -> bool {
    let s = pred.size();
    let cpu = |t: &Tensor, k: Kind| t.device() == Device::Cpu && t.kind() == k;
    cpu_supported()
        && cpu(pred, Kind::Float)
        && cpu(frames, Kind::Uint8)
        && cpu(mask, Kind::Float)
        && cpu(gate, Kind::Float)
        && s.len() == 5
        && frames.size() == s
        && mask.size() == [s[0], s[1], s[3], s[4]]
        && gate.size() == s[..2]
        && !frames.requires_grad()
        && !mask.requires_grad()
        && !gate.requires_grad()
}

/// mawm-core's `video_loss` of `pred` against the u8 `frames` (targets frame / 255), per
/// frame (B, T); `None` where it does not apply (see `video_loss_applies`).
pub fn video_loss(
    pred: &Tensor,
    frames: &Tensor,
    mask: &Tensor,
    gate: &Tensor,
    omega: f64,
) -> Option<Tensor> {
    if !video_loss_applies(pred, frames, mask, gate) {
        return None;
    }
    #[cfg(mawm_kernels)]
    {
        // SAFETY: the four handles are live tch tensors for the whole call; the kernel only
        // reads them and hands over a new handle or an error message.
        unsafe {
            call_kernel("video_loss", |out| {
                let (p, f) = (pred.as_ptr(), frames.as_ptr());
                mawm_video_loss(p, f, mask.as_ptr(), gate.as_ptr(), omega, out)
            })
        }
    }
    #[cfg(not(mawm_kernels))]
    {
        let _ = omega;
        None
    }
}
