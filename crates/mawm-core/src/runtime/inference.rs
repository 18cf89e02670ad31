//! libtorch's inference mode for the acting step and REINFORCE's imagination (no graph, and
//! the dispatcher skips its autograd and view-tracking layers; the same values). With the
//! `cpu-kernels` feature it is `mawm_kernels::inference`; without it, `tch::no_grad`.

#[cfg(feature = "cpu-kernels")]
pub(crate) use mawm_kernels::inference::{inference_mode, is_enabled};

/// Runs `f` without recording a graph (this build has no inference-mode glue).
#[cfg(not(feature = "cpu-kernels"))]
pub(crate) fn inference_mode<T>(f: impl FnOnce() -> T) -> T {
    tch::no_grad(f)
}

/// Always `false`: this build has no inference mode.
#[cfg(not(feature = "cpu-kernels"))]
#[allow(dead_code)]
pub(crate) fn is_enabled() -> bool {
    false
}
