// libtorch's inference mode for Rust (src/inference.rs): an RAII c10::InferenceMode made and
// dropped through two C calls, since tch offers only no_grad. Inside it every op skips the
// autograd and view/version-tracking layers of the dispatcher that no_grad still passes
// through (the same kernels compute the same values). Compiled as part of kernels_glue.cpp.

#include "glue.h"

#include <c10/core/InferenceMode.h>

// Enters inference mode on this thread; returns the guard that `mawm_inference_mode_exit`
// (on the same thread, innermost first) drops to restore the previous mode.
extern "C" void* mawm_inference_mode_enter() { return new c10::InferenceMode(true); }

extern "C" void mawm_inference_mode_exit(void* guard) {
  delete static_cast<c10::InferenceMode*>(guard);
}

// Whether this thread is in inference mode (src/inference.rs: `is_enabled`).
extern "C" bool mawm_inference_mode_enabled() { return c10::InferenceMode::is_enabled(); }
