// The motion predictor's loss (eqs. 4 and 6) per frame as one autograd function for float CPU
// logits (see src/fused/focal_loss.rs for why and for the fallback):
// l (B, T) = g·Σ_{h,w} α_t·(1 − p_t)^γ·(−ln p_t). The gradient goes to the logits only (the
// masks and the AMAS gate are data). The arithmetic is in focal_loss_kernels.cpp. Compiled as
// part of kernels_glue.cpp.

#include <cmath>

#include "glue.h"

extern "C" void mawm_focal_loss_forward(const float* logits, const float* mask,
                                        const float* gate, float alpha, float gamma,
                                        int32_t whole, float* loss, int64_t begin, int64_t end,
                                        int64_t p);
extern "C" void mawm_focal_loss_backward(const float* logits, const float* mask,
                                         const float* gate, float alpha, float gamma,
                                         int32_t whole, const float* dloss, float* dlogits,
                                         int64_t begin, int64_t end, int64_t p);

namespace {

using mawm_glue::AutogradContext;
using mawm_glue::variable_list;

// γ as a whole number of products where it is one (0…8), else −1 (the kernels then use e^{γ ln q}).
int32_t whole_power(double gamma) {
  return gamma >= 0.0 && gamma <= 8.0 && std::floor(gamma) == gamma ? static_cast<int32_t>(gamma)
                                                                      : -1;
}

struct FocalLoss : public torch::autograd::Function<FocalLoss> {
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& logits_in,
                            const at::Tensor& mask_in, const at::Tensor& gate_in, double alpha,
                            double gamma) {
    const at::Tensor logits = logits_in.contiguous();
    const at::Tensor mask = mask_in.contiguous();
    const at::Tensor gate = gate_in.contiguous();
    const int64_t b = logits.size(0), t = logits.size(1);
    const int64_t p = logits.size(2) * logits.size(3);
    at::Tensor loss = at::empty({b, t}, logits.options());
    const float* xp = logits.const_data_ptr<float>();
    const float* mp = mask.const_data_ptr<float>();
    const float* gp = gate.const_data_ptr<float>();
    float* lp = loss.data_ptr<float>();
    const float a = static_cast<float>(alpha), g = static_cast<float>(gamma);
    const int32_t whole = whole_power(gamma);
    at::parallel_for(0, b * t, 1, [&](int64_t begin, int64_t end) {
      mawm_focal_loss_forward(xp, mp, gp, a, g, whole, lp, begin, end, p);
    });
    ctx->save_for_backward({logits, mask, gate});
    ctx->saved_data["alpha"] = alpha;
    ctx->saved_data["gamma"] = gamma;
    return loss;
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const at::Tensor& logits = saved[0];
    const at::Tensor& mask = saved[1];
    const at::Tensor& gate = saved[2];
    const double gamma = ctx->saved_data["gamma"].toDouble();
    const float a = static_cast<float>(ctx->saved_data["alpha"].toDouble());
    const float g = static_cast<float>(gamma);
    const int32_t whole = whole_power(gamma);
    const at::Tensor dloss = grads[0].contiguous();
    const int64_t b = logits.size(0), t = logits.size(1);
    const int64_t p = logits.size(2) * logits.size(3);
    at::Tensor dlogits = at::empty_like(logits);
    const float* xp = logits.const_data_ptr<float>();
    const float* mp = mask.const_data_ptr<float>();
    const float* gp = gate.const_data_ptr<float>();
    const float* dlp = dloss.const_data_ptr<float>();
    float* dxp = dlogits.data_ptr<float>();
    at::parallel_for(0, b * t, 1, [&](int64_t begin, int64_t end) {
      mawm_focal_loss_backward(xp, mp, gp, a, g, whole, dlp, dxp, begin, end, p);
    });
    return {dlogits, at::Tensor(), at::Tensor(), at::Tensor(), at::Tensor()};
  }
};

}  // namespace

// C entry point for Rust (tensor handles are tch's `at::Tensor*`; see mawm_glue::guarded).
extern "C" char* mawm_focal_loss(const at::Tensor* logits, const at::Tensor* mask,
                                 const at::Tensor* gate, double alpha, double gamma,
                                 at::Tensor** out) {
  return mawm_glue::guarded(out, [&] {
    TORCH_CHECK(logits->dim() == 4 && logits->scalar_type() == at::kFloat &&
                    logits->device().is_cpu(),
                "focal_loss: logits must be a float CPU (B, T, H, W)");
    TORCH_CHECK(mask->sizes() == logits->sizes() && mask->scalar_type() == at::kFloat &&
                    mask->device().is_cpu(),
                "focal_loss: mask must be float CPU, shaped like logits");
    TORCH_CHECK(gate->dim() == 2 && gate->size(0) == logits->size(0) &&
                    gate->size(1) == logits->size(1) && gate->scalar_type() == at::kFloat &&
                    gate->device().is_cpu(),
                "focal_loss: gate must be a float CPU (B, T)");
    TORCH_CHECK(!mask->requires_grad() && !gate->requires_grad(),
                "focal_loss: only the logits may need a gradient");
    TORCH_CHECK(gamma >= 0.0, "focal_loss: gamma must be >= 0");
    return FocalLoss::apply(*logits, *mask, *gate, alpha, gamma);
  });
}
