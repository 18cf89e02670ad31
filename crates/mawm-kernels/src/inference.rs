//! libtorch's inference mode (`c10::InferenceMode`) for the acting step and the actor-critic's
//! REINFORCE imagination: like `tch::no_grad` no graph is recorded, and the dispatcher also skips
//! its autograd and in-place/view-tracking layers, which at one frame (and in the imagination's
//! small per-step ops) are a measurable share of each op. The same kernels compute the same
//! values. Tensors made inside are "inference tensors": they can be read and used by any op
//! afterwards, but not changed in place or saved for a gradient outside inference mode — the
//! acting outputs (actions, the carried state) never are; the imagined states and actions are
//! copied before a graph reads them.
//! Builds without the C++ glue (see `build.rs`) fall back to `tch::no_grad`.

#[cfg(mawm_kernels)]
use std::ffi::c_void;

#[cfg(mawm_kernels)]
extern "C" {
    fn mawm_inference_mode_enter() -> *mut c_void;
    fn mawm_inference_mode_exit(guard: *mut c_void);
    fn mawm_inference_mode_enabled() -> bool;
}

/// Whether the calling thread is in libtorch's inference mode (always `false` in builds
/// without the C++ glue, which have no inference mode).
pub fn is_enabled() -> bool {
    #[cfg(mawm_kernels)]
    {
        // SAFETY: reads a thread-local flag of libtorch; no other effect.
        unsafe { mawm_inference_mode_enabled() }
    }
    #[cfg(not(mawm_kernels))]
    {
        false
    }
}

/// Runs `f` in inference mode on this thread and restores the previous mode afterwards (also
/// when `f` panics).
pub fn inference_mode<T>(f: impl FnOnce() -> T) -> T {
    #[cfg(mawm_kernels)]
    {
        /// Drops libtorch's guard, on the thread that made it, after `f`.
        struct Guard(*mut c_void);
        impl Drop for Guard {
            fn drop(&mut self) {
                // SAFETY: the pointer came from `mawm_inference_mode_enter` on this thread
                // (the guard is neither Send nor Sync) and is dropped exactly once, innermost
                // guard first, as the C++ RAII object requires.
                unsafe { mawm_inference_mode_exit(self.0) }
            }
        }
        // SAFETY: allocates a c10::InferenceMode for this thread; no other effect.
        let _guard = Guard(unsafe { mawm_inference_mode_enter() });
        f()
    }
    #[cfg(not(mawm_kernels))]
    {
        tch::no_grad(f)
    }
}

#[cfg(test)]
mod tests {
    use tch::{Device, Kind, Tensor};

    use super::inference_mode;

    #[test]
    fn records_no_graph_gives_the_same_values_and_restores_grad_mode() {
        let w = Tensor::randn([16, 8], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let x = Tensor::randn([3, 8], (Kind::Float, Device::Cpu));
        let step = || {
            x.matmul(&w.tr())
                .layer_norm([16], None::<Tensor>, None::<Tensor>, 1e-3, false)
                .silu()
        };
        let plain = tch::no_grad(step);
        let fast = inference_mode(step);
        assert!(!fast.requires_grad());
        assert!(
            fast.equal(&plain),
            "the same kernels must give the same values"
        );
        // Outside again: graphs are recorded, and the output can be read by a graph.
        let y = (&fast.sum(Kind::Float) + x.matmul(&w.tr()).sum(Kind::Float)).requires_grad();
        assert!(y, "grad mode must be back on after inference_mode");
        // A panic inside restores the mode too.
        let r = std::panic::catch_unwind(|| inference_mode(|| panic!("inside")));
        assert!(r.is_err());
        assert!(
            x.matmul(&w.tr()).requires_grad(),
            "grad mode must be back on after a panic"
        );
    }
}
