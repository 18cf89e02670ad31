// The decoders' last layer — a 4×4 transposed convolution with stride 2, padding 1 and bias,
// to 1–4 output channels — as one autograd function for float CPU tensors (see
// src/fused/deconv_out.rs for why and for the fallback). Input channels-last, output planar
// (N, Cout, 2H, 2W) like the targets it is compared with; the backward gives dx (channels-last),
// dw and db. The arithmetic is in deconv_out_kernels.cpp. Compiled as part of kernels_glue.cpp.

#include "glue.h"

extern "C" void mawm_deconv_out_forward(const float* x, const float* wt, const float* bias,
                                        float* y, int64_t begin, int64_t end, int64_t cin,
                                        int64_t cout, int64_t h, int64_t w);
extern "C" void mawm_deconv_out_backward(const float* x, const float* wt, const float* dy,
                                         float* dx, double* acc, int64_t begin, int64_t end,
                                         int64_t cin, int64_t cout, int64_t h, int64_t w);

namespace {

using mawm_glue::AutogradContext;
using mawm_glue::variable_list;

struct DeconvOut : public torch::autograd::Function<DeconvOut> {
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& x_in, const at::Tensor& w_in,
                            const at::Tensor& b_in) {
    const at::Tensor x = x_in.contiguous(at::MemoryFormat::ChannelsLast);
    const at::Tensor w = w_in.contiguous();
    const at::Tensor b = b_in.contiguous();
    const int64_t n = x.size(0), cin = x.size(1), h = x.size(2), wd = x.size(3);
    const int64_t cout = w.size(1);
    at::Tensor y = at::empty({n, cout, 2 * h, 2 * wd}, x.options());
    const float* xp = x.const_data_ptr<float>();
    const float* wp = w.const_data_ptr<float>();
    const float* bp = b.const_data_ptr<float>();
    float* yp = y.data_ptr<float>();
    at::parallel_for(0, n, 1, [&](int64_t begin, int64_t end) {
      mawm_deconv_out_forward(xp, wp, bp, yp, begin, end, cin, cout, h, wd);
    });
    ctx->save_for_backward({x, w});
    return y;
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const at::Tensor& x = saved[0];
    const at::Tensor& w = saved[1];
    const at::Tensor dy = grads[0].contiguous();
    const int64_t n = x.size(0), cin = x.size(1), h = x.size(2), wd = x.size(3);
    const int64_t cout = w.size(1);
    const int64_t taps = cin * cout * 16;
    at::Tensor dx = at::empty_like(x, at::MemoryFormat::ChannelsLast);
    // Per-thread sums of dw and db (one slot: dw then db) in double, reduced at the end.
    mawm_glue::PerThreadSums<double> sums(taps + cout);
    const float* xp = x.const_data_ptr<float>();
    const float* wp = w.const_data_ptr<float>();
    const float* dyp = dy.const_data_ptr<float>();
    float* dxp = dx.data_ptr<float>();
    at::parallel_for(0, n, 1, [&](int64_t begin, int64_t end) {
      mawm_deconv_out_backward(xp, wp, dyp, dxp, sums.mine(), begin, end, cin, cout, h, wd);
    });
    at::Tensor dwb = at::empty({taps + cout}, w.options());
    sums.reduce(dwb.data_ptr<float>());
    return {dx, dwb.narrow(0, 0, taps).view({cin, cout, 4, 4}), dwb.narrow(0, taps, cout)};
  }
};

}  // namespace

// C entry point for Rust (tensor handles are tch's `at::Tensor*`; see mawm_glue::guarded).
extern "C" char* mawm_deconv_out(const at::Tensor* x, const at::Tensor* w, const at::Tensor* b,
                                 at::Tensor** out) {
  return mawm_glue::guarded(out, [&] {
    TORCH_CHECK(x->dim() == 4 && x->size(0) > 0 && x->size(1) > 0,
                "deconv_out: x must be a non-empty (N, C, H, W)");
    TORCH_CHECK(x->scalar_type() == at::kFloat && x->device().is_cpu() &&
                    w->scalar_type() == at::kFloat && w->device().is_cpu() &&
                    b->scalar_type() == at::kFloat && b->device().is_cpu(),
                "deconv_out: float CPU tensors only");
    TORCH_CHECK(w->dim() == 4 && w->size(0) == x->size(1) && w->size(2) == 4 && w->size(3) == 4,
                "deconv_out: w must be (C_in, C_out, 4, 4)");
    TORCH_CHECK(b->dim() == 1 && b->size(0) == w->size(1), "deconv_out: bias must be (C_out)");
    return DeconvOut::apply(*x, *w, *b);
  });
}
