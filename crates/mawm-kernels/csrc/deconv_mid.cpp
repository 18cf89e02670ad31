// The decoders' middle resampling layers on float CPU tensors (see src/fused/deconv_mid.rs):
// - DeconvMid, a decoder's 4×4 stride-2 transposed convolution without bias to 8 or 16 channels:
//   the forward is deconv_mid_kernels.cpp's loop, the backward ATen's
//   (convolution_backward: oneDNN runs those shapes well).
// - deconv_mid_forward, that loop on its own.
// Channels-last in and out. Compiled as part of kernels_glue.cpp.

#include "glue.h"

extern "C" void mawm_deconv_mid_pack(const float* w, float* wp, int64_t cin, int64_t cout);
extern "C" void mawm_deconv_mid_forward(const float* x, const float* wp, float* y, int64_t begin,
                                        int64_t end, int64_t cin, int64_t cout, int64_t h,
                                        int64_t w);

namespace {

using mawm_glue::AutogradContext;
using mawm_glue::variable_list;

// conv_transpose2d(x, w, stride 2, padding 1) with x (N, Cin, H, W) and w (Cin, Cout, 4, 4):
// (N, Cout, 2H, 2W), channels-last.
at::Tensor deconv_mid_forward(const at::Tensor& x_in, const at::Tensor& w_in) {
  const at::Tensor x = x_in.contiguous(at::MemoryFormat::ChannelsLast);
  const at::Tensor w = w_in.contiguous();
  const int64_t n = x.size(0), cin = x.size(1), h = x.size(2), wd = x.size(3);
  const int64_t cout = w.size(1);
  at::Tensor wp = at::empty({16 * cin * cout}, w.options());
  mawm_deconv_mid_pack(w.const_data_ptr<float>(), wp.data_ptr<float>(), cin, cout);
  at::Tensor y = at::empty({n, cout, 2 * h, 2 * wd},
                           x.options().memory_format(at::MemoryFormat::ChannelsLast));
  const float* xp = x.const_data_ptr<float>();
  const float* wpp = wp.const_data_ptr<float>();
  float* yp = y.data_ptr<float>();
  at::parallel_for(0, n, 1, [&](int64_t begin, int64_t end) {
    mawm_deconv_mid_forward(xp, wpp, yp, begin, end, cin, cout, h, wd);
  });
  return y;
}

struct DeconvMid : public torch::autograd::Function<DeconvMid> {
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& x_in, const at::Tensor& w) {
    const at::Tensor x = x_in.contiguous(at::MemoryFormat::ChannelsLast);
    ctx->save_for_backward({x, w});
    return deconv_mid_forward(x, w);
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const at::Tensor dy = grads[0].contiguous(at::MemoryFormat::ChannelsLast);
    auto [dx, dw, db] = at::convolution_backward(
        dy, saved[0], saved[1], c10::nullopt, {2, 2}, {1, 1}, {1, 1}, true, {0, 0}, 1,
        {ctx->needs_input_grad(0), ctx->needs_input_grad(1), false});
    return {dx, dw};
  }
};

// deconv_mid's checks (`out_channels`: the transposed convolution's).
void check_mid(const at::Tensor& x, const at::Tensor& w, int64_t out_channels,
               const char* what) {
  TORCH_CHECK(x.dim() == 4 && x.size(0) > 0 && x.size(2) > 0 && x.size(3) > 0, what,
              ": x must be a non-empty (N, C, H, W)");
  TORCH_CHECK(x.scalar_type() == at::kFloat && x.device().is_cpu() &&
                  w.scalar_type() == at::kFloat && w.device().is_cpu(),
              what, ": float CPU tensors only");
  TORCH_CHECK(w.dim() == 4 && w.size(2) == 4 && w.size(3) == 4, what, ": w must be 4×4");
  TORCH_CHECK(out_channels == 8 || out_channels == 16, what,
              ": the transposed convolution's output channels must be 8 or 16");
}

}  // namespace

// C entry point for Rust (tensor handles are tch's `at::Tensor*`; see mawm_glue::guarded); the
// encoder's mawm_conv_mid is in conv_in.cpp.
extern "C" char* mawm_deconv_mid(const at::Tensor* x, const at::Tensor* w, at::Tensor** out) {
  return mawm_glue::guarded(out, [&] {
    check_mid(*x, *w, w->size(1), "deconv_mid");
    TORCH_CHECK(w->size(0) == x->size(1), "deconv_mid: w must be (C_in, C_out, 4, 4)");
    return DeconvMid::apply(*x, *w);
  });
}
