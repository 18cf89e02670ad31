//! libtorch's inference mode for the acting step and REINFORCE's imagination (no graph, and
//! the dispatcher skips its autograd and view-tracking layers; the same values). With the
//! `cpu-kernels` feature and its speed path on it is `mawm_kernels::inference`; otherwise
//! `tch::no_grad`.

#[cfg(feature = "cpu-kernels")]
pub(crate) use mawm_kernels::inference::is_enabled;

/// Runs `f` in inference mode where this build has it and its speed path is on, else without
/// recording a graph.
pub(crate) fn inference_mode<T>(f: impl FnOnce() -> T) -> T {
    #[cfg(feature = "cpu-kernels")]
    if crate::runtime::speed_paths::is_on(crate::runtime::SpeedPath::InferenceMode) {
        return mawm_kernels::inference::inference_mode(f);
    }
    tch::no_grad(f)
}

/// Always `false`: this build has no inference mode.
#[cfg(not(feature = "cpu-kernels"))]
#[allow(dead_code)]
pub(crate) fn is_enabled() -> bool {
    false
}
