// The encoder's first convolution with a fused input gradient — 4×4, stride 2, padding 1,
// no bias — as one autograd function for float CPU tensors (see src/conv_in.rs). Its forward
// and weight gradient are ATen's own calls (oneDNN runs those well, and they stay bit for bit
// what the plain convolution computes); only the input gradient, a transposed convolution
// (dx = conv_transpose2d(dy, w)) back to the 1–4 image channels at full size, a shape oneDNN
// runs at a fraction of its speed elsewhere, is a kernel: the decoders' deconv_out forward
// loops. Compiled as part of kernels_glue.cpp, after deconv_out.cpp.

#include "glue.h"

namespace {

using mawm_glue::AutogradContext;
using mawm_glue::variable_list;

// The encoder's first layer: dx (N, C_img, 2H, 2W) of dy (N, C_enc, H, W) — deconv_out's
// forward with x := dy channels-last and weight (C_enc, C_img, 4, 4), the conv weight's own
// layout, and a zero bias.
at::Tensor image_dx(const at::Tensor& dy, const at::Tensor& w) {
  const at::Tensor wc = w.contiguous();
  const int64_t n = dy.size(0), cenc = dy.size(1), h = dy.size(2), wd = dy.size(3);
  const int64_t cimg = w.size(1);
  const at::Tensor zero = at::zeros({cimg}, w.options());
  at::Tensor dx = at::empty({n, cimg, 2 * h, 2 * wd}, dy.options());
  const float* dyp = dy.const_data_ptr<float>();
  const float* wp = wc.const_data_ptr<float>();
  const float* zp = zero.const_data_ptr<float>();
  float* dxp = dx.data_ptr<float>();
  at::parallel_for(0, n, 1, [&](int64_t begin, int64_t end) {
    mawm_deconv_out_forward(dyp, wp, zp, dxp, begin, end, cenc, cimg, h, wd);
  });
  return dx;
}

// conv2d(x, w, stride 2, padding 1) whose input gradient dx = conv_transpose2d(dy, w) is `Dx`.
template <at::Tensor (*Dx)(const at::Tensor& dy, const at::Tensor& w)>
struct ConvFusedDx : public torch::autograd::Function<ConvFusedDx<Dx>> {
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& x_in, const at::Tensor& w) {
    const at::Tensor x = x_in.contiguous(at::MemoryFormat::ChannelsLast);
    ctx->save_for_backward({x, w});
    return at::conv2d(x, w, {}, {2, 2}, {1, 1});
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const at::Tensor& x = saved[0];
    const at::Tensor& w = saved[1];
    const at::Tensor dy = grads[0].contiguous(at::MemoryFormat::ChannelsLast);
    at::Tensor dx, dw;
    if (ctx->needs_input_grad(0)) dx = Dx(dy, w);
    if (ctx->needs_input_grad(1)) {
      dw = std::get<1>(at::convolution_backward(dy, x, w, c10::nullopt, {2, 2}, {1, 1}, {1, 1},
                                                false, {0, 0}, 1, {false, true, false}));
    }
    return {dx, dw};
  }
};

}  // namespace

// C entry points for Rust (tensor handles are tch's `at::Tensor*`; see mawm_glue::guarded).
extern "C" char* mawm_conv_in(const at::Tensor* x, const at::Tensor* w, at::Tensor** out) {
  return mawm_glue::guarded(out, [&] {
    TORCH_CHECK(x->dim() == 4 && x->size(0) > 0 && x->size(2) % 2 == 0 && x->size(3) % 2 == 0,
                "conv_in: x must be a non-empty (N, C, H, W) with even H and W");
    TORCH_CHECK(x->scalar_type() == at::kFloat && x->device().is_cpu() &&
                    w->scalar_type() == at::kFloat && w->device().is_cpu(),
                "conv_in: float CPU tensors only");
    TORCH_CHECK(w->dim() == 4 && w->size(1) == x->size(1) && w->size(2) == 4 && w->size(3) == 4,
                "conv_in: w must be (C_out, C_in, 4, 4)");
    return ConvFusedDx<image_dx>::apply(*x, *w);
  });
}

