// CBAM's channel scaling and spatial attention (eq. 10) on a float CPU batch that needs no
// gradient itself (the encoder's input image), with its backward, as one autograd function
// (see src/fused/cbam_gate.rs for why and for the fallback):
//   y = (f·g)·σ(Conv_k([mean_c f·g ; max_c f·g])),
// f (N, C, H, W), the channel gate g (N, C) of eq. 9, the spatial kernel w (1, 2, k, k).
// The backward returns the gradients of g and w only. The arithmetic is in
// cbam_gate_kernels.cpp. Compiled as part of kernels_glue.cpp.

#include "glue.h"

extern "C" void mawm_cbam_gate_forward(const float* f, const float* g, const float* wt,
                                       float* y, float* s, int64_t begin, int64_t end,
                                       int64_t c, int64_t h, int64_t w, int64_t k);
extern "C" void mawm_cbam_gate_backward(const float* f, const float* g, const float* wt,
                                        const float* s, const float* dy, float* dg,
                                        double* dw_acc, int64_t begin, int64_t end, int64_t c,
                                        int64_t h, int64_t w, int64_t k);

namespace {

using mawm_glue::AutogradContext;
using mawm_glue::variable_list;

struct CbamGate : public torch::autograd::Function<CbamGate> {
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& f_in, const at::Tensor& g_in,
                            const at::Tensor& w_in) {
    const at::Tensor f = f_in.contiguous();
    const at::Tensor g = g_in.contiguous();
    const at::Tensor w = w_in.contiguous();
    const int64_t n = f.size(0), c = f.size(1), h = f.size(2), wd = f.size(3), k = w.size(3);
    at::Tensor y =
        at::empty({n, c, h, wd}, f.options().memory_format(at::MemoryFormat::ChannelsLast));
    at::Tensor s = at::empty({n, h, wd}, f.options());
    const float* fp = f.const_data_ptr<float>();
    const float* gp = g.const_data_ptr<float>();
    const float* wp = w.const_data_ptr<float>();
    float* yp = y.data_ptr<float>();
    float* sp = s.data_ptr<float>();
    at::parallel_for(0, n, 1, [&](int64_t begin, int64_t end) {
      mawm_cbam_gate_forward(fp, gp, wp, yp, sp, begin, end, c, h, wd, k);
    });
    ctx->save_for_backward({f, g, w, s});
    return y;
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const at::Tensor& f = saved[0];
    const at::Tensor& g = saved[1];
    const at::Tensor& w = saved[2];
    const at::Tensor& s = saved[3];
    const at::Tensor dy = grads[0].contiguous(at::MemoryFormat::ChannelsLast);
    const int64_t n = f.size(0), c = f.size(1), h = f.size(2), wd = f.size(3), k = w.size(3);
    at::Tensor dg = at::empty({n, c}, g.options());
    // Per-thread sums of dw in double, reduced at the end.
    mawm_glue::PerThreadSums<double> dw_sums(2 * k * k);
    const float* fp = f.const_data_ptr<float>();
    const float* gp = g.const_data_ptr<float>();
    const float* wp = w.const_data_ptr<float>();
    const float* sp = s.const_data_ptr<float>();
    const float* dyp = dy.const_data_ptr<float>();
    float* dgp = dg.data_ptr<float>();
    at::parallel_for(0, n, 1, [&](int64_t begin, int64_t end) {
      mawm_cbam_gate_backward(fp, gp, wp, sp, dyp, dgp, dw_sums.mine(), begin, end, c, h, wd,
                              k);
    });
    at::Tensor dw = at::empty({1, 2, k, k}, w.options());
    dw_sums.reduce(dw.data_ptr<float>());
    return {at::Tensor(), dg, dw};
  }
};

}  // namespace

// C entry point for Rust (tensor handles are tch's `at::Tensor*`; see mawm_glue::guarded).
extern "C" char* mawm_cbam_gate(const at::Tensor* f, const at::Tensor* g, const at::Tensor* w,
                                at::Tensor** out) {
  return mawm_glue::guarded(out, [&] {
    TORCH_CHECK(f->dim() == 4, "cbam_gate: f must be (N, C, H, W)");
    TORCH_CHECK(f->scalar_type() == at::kFloat && f->device().is_cpu() &&
                    g->scalar_type() == at::kFloat && g->device().is_cpu() &&
                    w->scalar_type() == at::kFloat && w->device().is_cpu(),
                "cbam_gate: float CPU tensors only");
    TORCH_CHECK(!f->requires_grad(), "cbam_gate: f must not need a gradient");
    TORCH_CHECK(f->size(0) > 0 && f->size(1) > 0, "cbam_gate: empty batch");
    TORCH_CHECK(g->dim() == 2 && g->size(0) == f->size(0) && g->size(1) == f->size(1),
                "cbam_gate: g must be (N, C)");
    TORCH_CHECK(w->dim() == 4 && w->size(0) == 1 && w->size(1) == 2 && w->size(2) == w->size(3) &&
                    w->size(3) % 2 == 1,
                "cbam_gate: w must be (1, 2, k, k) with k odd");
    return CbamGate::apply(*f, *g, *w);
  });
}
