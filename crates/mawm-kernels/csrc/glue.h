// What the autograd glue files (channel_norm_silu.cpp, cbam_gate.cpp, deconv_out.cpp,
// conv_in.cpp, video_loss.cpp) share. They are compiled as one translation unit
// (kernels_glue.cpp), so the libtorch headers are parsed once per build instead of once per
// kernel.

#pragma once

#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/csrc/autograd/custom_function.h>

#include <cstdlib>
#include <cstring>
#include <exception>
#include <vector>

namespace mawm_glue {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

// Per-thread partial sums of `width` values (a backward's weight gradients): each thread of an
// `at::parallel_for` adds into its own slot, `reduce` sums the slots in thread order (so at a
// given thread count every call rounds the same way).
template <typename Acc>
class PerThreadSums {
 public:
  explicit PerThreadSums(int64_t width)
      : width_(width),
        threads_(at::get_num_threads()),
        sums_(static_cast<size_t>(threads_) * width, Acc(0)) {}

  // The calling thread's slot.
  Acc* mine() { return sums_.data() + static_cast<size_t>(at::get_thread_num()) * width_; }

  // out[i] = Σ_threads slot[i], in Acc, rounded to float.
  void reduce(float* out) const {
    for (int64_t i = 0; i < width_; ++i) {
      Acc sum = 0;
      for (int t = 0; t < threads_; ++t) sum += sums_[static_cast<size_t>(t) * width_ + i];
      out[i] = static_cast<float>(sum);
    }
  }

 private:
  int64_t width_;
  int threads_;
  std::vector<Acc> sums_;
};

// A C entry point's body: runs `make` (which checks its inputs with TORCH_CHECK and applies an
// autograd function), writes the new tensor handle to `out` and returns null; on failure
// returns a malloc'ed message, which the Rust caller frees with `mawm_free_error`.
template <typename F>
char* guarded(at::Tensor** out, F&& make) {
  try {
    *out = new at::Tensor(make());
    return nullptr;
  } catch (const std::exception& e) {
    return strdup(e.what());
  }
}

}  // namespace mawm_glue
