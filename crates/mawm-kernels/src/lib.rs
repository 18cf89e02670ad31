//! # mawm-kernels
//!
//! Fused CPU kernels for mawm (C++ in `csrc/`, compiled by the build script against the libtorch
//! that `torch-sys` links), and the C++ glue for libtorch's inference mode and for running two
//! closures on two cores. `mawm-core` uses them behind its default `cpu-kernels` feature;
//! without it everything runs on ATen.
//!
//! A `tiny`/`small` update is bound by memory passes over full-resolution maps, not by
//! arithmetic. Each kernel here does in one pass forward and one backward, as a libtorch
//! autograd function, what a dozen ATen ops and their backwards do, and computes the same
//! function (tests compare values and gradients with the composition); where it does not apply
//! (GPU tensors, other dtypes or layouts) the caller uses the composition.
//! - [`channel_norm_silu`]: the per-pixel channel LayerNorm + affine + SiLU of every conv stage.
//! - [`cbam_gate`]: CBAM's channel scaling and spatial gate (eq. 10) on the encoder's input image.
//! - [`deconv_out`]: the decoders' last transposed convolution, to 1–4 channels at full size.
//! - [`conv_in`]: the encoder's first convolution, whose input gradient is that same transposed
//!   convolution (forward and weight gradient stay ATen's).
//! - [`deconv_mid`]: the decoders' middle transposed convolutions (to a multiple of 8 channels).
//! - [`PackedWeight::conv`]: the encoder's stride-2 convolutions when acting and evaluating (no
//!   gradient, a few frames), without ATen's per-call overhead.
//! - [`video_loss`]: the motion-aware video loss of eq. 8 against the u8 frames.
//! - [`motion_loss`]: the motion predictor's focal loss (eqs. 4 and 6), per frame.

#[cfg(mawm_kernels)]
use std::ffi::{c_char, CStr};

#[cfg(mawm_kernels)]
use tch::Tensor;
#[cfg(mawm_kernels)]
use torch_sys::C_tensor;

mod cbam_gate;
mod channel_norm;
mod conv_in;
mod conv_s2;
mod deconv_mid;
mod deconv_out;
mod focal_loss;
pub mod inference;
#[doc(hidden)]
pub mod reference;
pub mod two_cores;
mod video_loss;

pub use cbam_gate::cbam_gate;
pub use channel_norm::channel_norm_silu;
pub use conv_in::conv_in;
pub use conv_s2::PackedWeight;
pub use deconv_mid::deconv_mid;
pub use deconv_out::deconv_out;
pub use focal_loss::{motion_loss, motion_loss_applies};
pub use video_loss::{video_loss, video_loss_applies};

#[cfg(mawm_kernels)]
extern "C" {
    fn mawm_free_error(e: *mut c_char);
}

/// Whether this build compiled the C++ (the build script found libtorch's headers).
pub const BUILT: bool = cfg!(mawm_kernels);

/// Whether this build has the kernels and this CPU runs them (they are compiled for AVX2 +
/// FMA).
pub fn cpu_supported() -> bool {
    #[cfg(all(mawm_kernels, target_arch = "x86_64"))]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(all(mawm_kernels, target_arch = "x86_64")))]
    {
        false
    }
}

/// The variable that makes a missing kernel fail its tests (and the build) instead of
/// skipping them; `make test` sets it.
const REQUIRE_KERNELS: &str = "MAWM_REQUIRE_KERNELS";

/// For the kernels' tests: true where this build or CPU has no kernels, so there is nothing
/// to compare, after one line on the process's stderr (written past the test harness's
/// capture, so that a skip is seen). Panics instead, naming `what`, where
/// [`REQUIRE_KERNELS`] is set.
#[doc(hidden)]
pub fn kernels_missing(what: &str) -> bool {
    use std::io::Write;
    if cpu_supported() {
        return false;
    }
    let why = if cfg!(mawm_kernels) {
        "this CPU lacks AVX2 + FMA"
    } else {
        "this build has no fused kernels (the build script found no libtorch)"
    };
    if std::env::var_os(REQUIRE_KERNELS).is_some() {
        panic!("the fused kernel tested by {what} is missing: {why}; {REQUIRE_KERNELS} is set");
    }
    let _ = writeln!(
        std::io::stderr().lock(),
        "SKIPPED {what}: {why} (set {REQUIRE_KERNELS}=1 to fail instead)"
    );
    true
}

/// Calls a kernel's C entry point through `entry` (given where to write the new tensor handle)
/// and takes ownership of its result: the new tensor, or `None` for an error message (freed
/// here; debug builds stop on it, since the `*_applies` checks should have kept it out).
///
/// # Safety
/// `entry` calls one of the `csrc/` entry points with live tensor handles; it returns null
/// after writing a handle it created, or a message it allocated.
#[cfg(mawm_kernels)]
unsafe fn call_kernel(
    what: &str,
    entry: impl FnOnce(*mut *mut C_tensor) -> *mut c_char,
) -> Option<Tensor> {
    let mut out: *mut C_tensor = std::ptr::null_mut();
    let err = entry(&mut out);
    kernel_succeeded(what, err).then(|| Tensor::from_ptr(out))
}

/// Whether a `csrc/` entry point's result `err` says success (null); otherwise frees its
/// message (debug builds stop on it: the callers' checks should have kept such input out).
///
/// # Safety
/// `err` is null or a message allocated by a `csrc/` entry point, not freed yet.
#[cfg(mawm_kernels)]
unsafe fn kernel_succeeded(what: &str, err: *mut c_char) -> bool {
    if err.is_null() {
        return true;
    }
    let msg = CStr::from_ptr(err).to_string_lossy().into_owned();
    mawm_free_error(err);
    debug_assert!(false, "{what} refused its input: {msg}");
    false
}
