// The encoder's 4×4, stride 2, padding 1 convolutions (no bias) for inference only — acting and
// evaluation, where no gradient is taken — on float CPU tensors (see src/fused/conv_s2.rs for
// why). Input channels-last (N, Cin, H, W), the weight pre-packed by the caller (once per weight
// version) in blocks of 16 output channels, (ky, kx, Cin, 16) each, the whole held as a
// (Cout, 16·Cin) tensor, output channels-last (N, Cout, H/2, W/2). No autograd
// node: the entry point refuses inputs that would need one. The arithmetic is in
// conv_s2_kernels.cpp. Compiled as part of kernels_glue.cpp.

#include "glue.h"

#include <algorithm>

extern "C" void mawm_conv_s2_forward(const float* x, const float* wp, float* y, int64_t begin,
                                     int64_t end, int64_t cin, int64_t cout, int64_t h,
                                     int64_t w);

// C entry point for Rust (tensor handles are tch's `at::Tensor*`; see mawm_glue::guarded).
extern "C" char* mawm_conv_s2(const at::Tensor* x_in, const at::Tensor* wp, at::Tensor** out) {
  return mawm_glue::guarded(out, [&] {
    TORCH_CHECK(!at::GradMode::is_enabled() || !(x_in->requires_grad() || wp->requires_grad()),
                "conv_s2: inference only (no gradient flows through it)");
    TORCH_CHECK(x_in->dim() == 4 && x_in->size(0) > 0 && x_in->size(2) % 2 == 0 &&
                    (x_in->size(3) / 2) % 4 == 0 && x_in->size(3) > 0,
                "conv_s2: x must be a non-empty (N, C, H, W) with even H and W/2 a multiple of 4");
    TORCH_CHECK(x_in->scalar_type() == at::kFloat && x_in->device().is_cpu() &&
                    wp->scalar_type() == at::kFloat && wp->device().is_cpu(),
                "conv_s2: float CPU tensors only");
    TORCH_CHECK(wp->dim() == 2 && wp->size(0) % 8 == 0 && wp->size(0) > 0 &&
                    wp->size(1) == 16 * x_in->size(1) && wp->is_contiguous(),
                "conv_s2: the packed weight must be a contiguous (C_out, 16·C_in), C_out a "
                "multiple of 8");
    const at::Tensor x = x_in->contiguous(at::MemoryFormat::ChannelsLast);
    const int64_t n = x.size(0), cin = x.size(1), h = x.size(2), w = x.size(3);
    const int64_t cout = wp->size(0);
    at::Tensor y = at::empty({n, cout, h / 2, w / 2}, x.options().memory_format(
                                                          at::MemoryFormat::ChannelsLast));
    const float* xp = x.const_data_ptr<float>();
    const float* wpp = wp->const_data_ptr<float>();
    float* yp = y.data_ptr<float>();
    // Rows of at least ~64k multiply-adds per thread: below that, waking the second thread
    // costs more than it saves.
    const int64_t row_macs = (w / 2) * cout * 16 * cin;
    const int64_t grain = std::max<int64_t>(1, 65536 / std::max<int64_t>(1, row_macs));
    at::parallel_for(0, n * (h / 2), grain, [&](int64_t begin, int64_t end) {
      mawm_conv_s2_forward(xp, wpp, yp, begin, end, cin, cout, h, w);
    });
    return y;
  });
}

// Whether autograd records operations on this thread now (false inside `tch::no_grad`).
extern "C" bool mawm_grad_enabled() { return at::GradMode::is_enabled(); }

// A tensor's version counter: every in-place change of its data (an optimiser step, a copy
// from a checkpoint) increments it.
extern "C" int64_t mawm_tensor_version(const at::Tensor* t) { return t->_version(); }
