// Fused per-pixel channel LayerNorm + affine + SiLU for channels-last float CPU feature maps,
// with its backward, as one autograd function (see src/fused/channel_norm.rs for why and for
// the fallback).
//
// For every pixel p of x (N, C, H, W) stored NHWC, over its C contiguous values:
//   mean = Σ x / C, var = Σ (x − mean)² / C, r = 1 / √(var + ε), x̂ = (x − mean)·r,
//   z = x̂·w + b, y = z·σ(z).
// Backward, with s = σ(z) and dz = dy·s·(1 + z·(1 − s)), g = dz·w:
//   dx = r·(g − mean(g) − x̂·mean(g·x̂)),  dw = Σ_p dz·x̂,  db = Σ_p dz.
// One pass reads x and writes y; the backward reads x and dy and writes dx — instead of the
// dozen full-size passes of permute, LayerNorm, affine and SiLU with their backwards.
// Compiled as part of kernels_glue.cpp.

#include "glue.h"

namespace {

using mawm_glue::AutogradContext;
using mawm_glue::variable_list;

// Rows of C values; pixels are split across threads in blocks of this many.
constexpr int64_t kGrain = 256;

}  // namespace

// The vectorised loops (channel_norm_silu_kernels.cpp).
extern "C" void mawm_cns_forward(const float* x, const float* w, const float* b, float* y,
                                 float* mean, float* rstd, int64_t begin, int64_t end, int64_t c,
                                 float eps);
extern "C" void mawm_cns_backward(const float* x, const float* w, const float* b,
                                  const float* mean, const float* rstd, const float* dy,
                                  float* dx, float* dw_acc, float* db_acc, int64_t begin,
                                  int64_t end, int64_t c);

namespace {

struct ChannelNormSilu : public torch::autograd::Function<ChannelNormSilu> {
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& x, const at::Tensor& w,
                            const at::Tensor& b, double eps) {
    const int64_t c = x.size(1);
    const int64_t pixels = x.numel() / c;
    at::Tensor y = at::empty_like(x, at::MemoryFormat::ChannelsLast);
    at::Tensor mean = at::empty({pixels}, x.options());
    at::Tensor rstd = at::empty({pixels}, x.options());
    const float* xp = x.const_data_ptr<float>();
    const float* wp = w.const_data_ptr<float>();
    const float* bp = b.const_data_ptr<float>();
    float* yp = y.data_ptr<float>();
    float* mp = mean.data_ptr<float>();
    float* rp = rstd.data_ptr<float>();
    const float e = static_cast<float>(eps);
    at::parallel_for(0, pixels, kGrain, [&](int64_t begin, int64_t end) {
      mawm_cns_forward(xp, wp, bp, yp, mp, rp, begin, end, c, e);
    });
    ctx->save_for_backward({x, w, b, mean, rstd});
    return y;
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const at::Tensor& x = saved[0];
    const at::Tensor& w = saved[1];
    const at::Tensor& b = saved[2];
    const at::Tensor& mean = saved[3];
    const at::Tensor& rstd = saved[4];
    const at::Tensor dy = grads[0].contiguous(at::MemoryFormat::ChannelsLast);
    const int64_t c = x.size(1);
    const int64_t pixels = x.numel() / c;
    at::Tensor dx = at::empty_like(x, at::MemoryFormat::ChannelsLast);
    // Per-thread partial sums of dw and db (one slot: dw then db), reduced at the end.
    mawm_glue::PerThreadSums<float> sums(2 * c);
    const float* xp = x.const_data_ptr<float>();
    const float* wp = w.const_data_ptr<float>();
    const float* bp = b.const_data_ptr<float>();
    const float* mp = mean.const_data_ptr<float>();
    const float* rp = rstd.const_data_ptr<float>();
    const float* dyp = dy.const_data_ptr<float>();
    float* dxp = dx.data_ptr<float>();
    at::parallel_for(0, pixels, kGrain, [&](int64_t begin, int64_t end) {
      float* acc = sums.mine();
      mawm_cns_backward(xp, wp, bp, mp, rp, dyp, dxp, acc, acc + c, begin, end, c);
    });
    at::Tensor dwb = at::empty({2 * c}, w.options());
    sums.reduce(dwb.data_ptr<float>());
    return {dx, dwb.narrow(0, 0, c), dwb.narrow(0, c, c), at::Tensor()};
  }
};

}  // namespace

// C entry point for Rust (tensor handles are tch's `at::Tensor*`; see mawm_glue::guarded).
extern "C" char* mawm_channel_norm_silu(const at::Tensor* x, const at::Tensor* w,
                                        const at::Tensor* b, double eps, at::Tensor** out) {
  return mawm_glue::guarded(out, [&] {
    TORCH_CHECK(x->dim() == 4, "channel_norm_silu: x must be (N, C, H, W)");
    TORCH_CHECK(x->scalar_type() == at::kFloat && x->device().is_cpu(),
                "channel_norm_silu: float CPU tensors only");
    TORCH_CHECK(x->is_contiguous(at::MemoryFormat::ChannelsLast),
                "channel_norm_silu: x must be channels-last");
    TORCH_CHECK(x->size(1) <= 1024, "channel_norm_silu: at most 1024 channels");
    TORCH_CHECK(w->numel() == x->size(1) && b->numel() == x->size(1),
                "channel_norm_silu: gain and bias need C entries");
    TORCH_CHECK(w->is_contiguous() && b->is_contiguous(),
                "channel_norm_silu: gain and bias must be contiguous");
    return ChannelNormSilu::apply(*x, *w, *b, eps);
  });
}
