//! The motion predictor's focal loss (eqs. 4 and 6) fused (`csrc/focal_loss*.cpp`): as ATen ops
//! it is the mask's α_t, the binary cross-entropy, e^{−bce}, 1 − p_t, (1 − p_t)^γ (an expensive
//! `pow` pass), two products, the sum
//! over every frame and the gate, most of them again backward. One pass forward, one backward.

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
    fn mawm_focal_loss(
        logits: *const C_tensor,
        mask: *const C_tensor,
        gate: *const C_tensor,
        alpha: f64,
        gamma: f64,
        out: *mut *mut C_tensor,
    ) -> *mut c_char;
}

/// Whether [`motion_loss`] takes its inputs: on a CPU with AVX2 and FMA, float `logits` and
/// `mask` (B, T, H, W), a float `gate` (B, T), γ ≥ 0, and no gradient needed but the logits'.
pub fn motion_loss_applies(logits: &Tensor, mask: &Tensor, gate: &Tensor, gamma: f64) -> bool {
    let s = logits.size();
    let cpu = |t: &Tensor| t.device() == Device::Cpu && t.kind() == Kind::Float;
    cpu_supported()
        && cpu(logits)
        && cpu(mask)
        && cpu(gate)
        && s.len() == 4
        && mask.size() == s
        && gate.size() == s[..2]
        && gamma >= 0.0
        && !mask.requires_grad()
        && !gate.requires_grad()
}

/// mawm-core's `motion_loss` per frame (B, T); `None` where it does not apply (see
/// `motion_loss_applies`).
pub fn motion_loss(
    logits: &Tensor,
    mask: &Tensor,
    gate: &Tensor,
    alpha: f64,
    gamma: f64,
) -> Option<Tensor> {
    if !motion_loss_applies(logits, mask, gate, gamma) {
        return None;
    }
    #[cfg(mawm_kernels)]
    {
        // SAFETY: the three handles are live tch tensors for the whole call; the kernel only
        // reads them and hands over a new handle or an error message.
        unsafe {
            call_kernel("focal_loss", |out| {
                let (l, m, g) = (logits.as_ptr(), mask.as_ptr(), gate.as_ptr());
                mawm_focal_loss(l, m, g, alpha, gamma, out)
            })
        }
    }
    #[cfg(not(mawm_kernels))]
    {
        let _ = alpha;
        None
    }
}
