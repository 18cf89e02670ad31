//! AdamW's in-place CPU step in one pass (`csrc/adamw*.cpp`): `mawm_core`'s `AdamW::apply_in_place`'s
//! ATen ops pass over the flat buffers ~27 times a step and allocate two temporaries of the
//! parameters' size; the kernel reads the gradient, the moments and each parameter once and
//! writes them once, with the same float operations in the same order — ATen's own square
//! root included — so the same values bit for bit (the tests compare it with the ATen ops).
//! It pays at `paper`, where the optimiser's passes over the parameters are a visible share of
//! the world-model step (`docs/speed.md`).
//!

#[cfg(mawm_kernels)]
use std::ffi::c_char;

use tch::{Device, Kind, Tensor};
#[cfg(mawm_kernels)]
use torch_sys::C_tensor;

#[cfg(mawm_kernels)]
extern "C" {
    fn mawm_adamw_step(
        m: *const C_tensor,
        v: *const C_tensor,
        g: *const C_tensor,
        params: *const *const C_tensor,
        scale: *const f32,
        decay: *const f32,
        count: i64,
        lerp_weight: f32,
        beta2: f32,
        one_minus_beta2: f32,
        bc2: f32,
        eps: f32,
        lr_bc1: f32,
    ) -> *mut c_char;
}

/// The scalars of one step, each as the float that the ATen op it stands for uses (ATen
/// converts a double scalar to the tensor's float).
#[derive(Debug, Clone, Copy)]
#[cfg_attr(not(mawm_kernels), allow(dead_code))]
pub struct Factors {
    /// `lerp_`'s weight, 1 − β1.
    pub lerp_weight: f64,
    pub beta2: f64,
    pub bc2: f64,
    pub eps: f64,
    /// lr over the first moment's bias correction.
    pub lr_bc1: f64,
}

/// Applies the step to `params` (each with its learning-rate multiplier `scale` and decay
/// factor `decay`) and the flat moments `m`, `v` from the flat gradient `g`, and returns true;
/// false (nothing changed) where the kernel does not apply: no kernels in this build or on
/// this CPU, or a tensor that is not a contiguous float CPU tensor of the right size.
pub fn step(
    m: &Tensor,
    v: &Tensor,
    g: &Tensor,
    params: &[&Tensor],
    scale: &[f32],
    decay: &[f32],
    f: Factors,
) -> bool {
    let fits =
        |t: &Tensor| t.device() == Device::Cpu && t.kind() == Kind::Float && t.is_contiguous();
    if !crate::cpu_supported()
        || scale.len() != params.len()
        || decay.len() != params.len()
        || ![m, v, g]
            .into_iter()
            .chain(params.iter().copied())
            .all(fits)
    {
        return false;
    }
    #[cfg(mawm_kernels)]
    {
        let ptrs: Vec<*const C_tensor> = params.iter().map(|p| p.as_ptr()).collect();
        // SAFETY: every handle is a live tensor for the call; the kernel checks the sizes and
        // writes only m, v and the parameters' storage (in place, as the ATen ops would).
        let err = unsafe {
            mawm_adamw_step(
                m.as_ptr(),
                v.as_ptr(),
                g.as_ptr(),
                ptrs.as_ptr(),
                scale.as_ptr(),
                decay.as_ptr(),
                params.len() as i64,
                f.lerp_weight as f32,
                f.beta2 as f32,
                (1.0 - f.beta2) as f32,
                f.bc2 as f32,
                f.eps as f32,
                f.lr_bc1 as f32,
            )
        };
        // SAFETY: `err` is the kernel's result, read once.
        unsafe { crate::kernel_succeeded("the AdamW kernel", err) }
    }
    #[cfg(not(mawm_kernels))]
    {
        let _ = f;
        false
    }
}
