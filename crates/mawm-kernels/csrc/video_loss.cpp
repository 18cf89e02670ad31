// The motion-aware video loss (eq. 8) per frame as one autograd function for float CPU
// predictions against u8 frames (see src/fused/video_loss.rs for why and for the fallback):
// l (B, T) = Σ_{c,h,w} (ô − frame/255)²·(1 − ω·(1 − m)·g). The gradient goes to ô only (the
// frames, masks and AMAS gate are data). The arithmetic is in video_loss_kernels.cpp. Compiled
// as part of kernels_glue.cpp.

#include "glue.h"

extern "C" void mawm_video_loss_forward(const float* pred, const uint8_t* frames,
                                        const float* mask, const float* gate, float omega,
                                        float* loss, int64_t begin, int64_t end, int64_t c,
                                        int64_t p);
extern "C" void mawm_video_loss_backward(const float* pred, const uint8_t* frames,
                                         const float* mask, const float* gate, float omega,
                                         const float* dloss, float* dpred, int64_t begin,
                                         int64_t end, int64_t c, int64_t p);

namespace {

using mawm_glue::AutogradContext;
using mawm_glue::variable_list;

struct VideoLoss : public torch::autograd::Function<VideoLoss> {
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& pred_in,
                            const at::Tensor& frames_in, const at::Tensor& mask_in,
                            const at::Tensor& gate_in, double omega) {
    const at::Tensor pred = pred_in.contiguous();
    const at::Tensor frames = frames_in.contiguous();
    const at::Tensor mask = mask_in.contiguous();
    const at::Tensor gate = gate_in.contiguous();
    const int64_t b = pred.size(0), t = pred.size(1), c = pred.size(2);
    const int64_t p = pred.size(3) * pred.size(4);
    at::Tensor loss = at::empty({b, t}, pred.options());
    const float* xp = pred.const_data_ptr<float>();
    const uint8_t* fp = frames.const_data_ptr<uint8_t>();
    const float* mp = mask.const_data_ptr<float>();
    const float* gp = gate.const_data_ptr<float>();
    float* lp = loss.data_ptr<float>();
    const float om = static_cast<float>(omega);
    at::parallel_for(0, b * t, 1, [&](int64_t begin, int64_t end) {
      mawm_video_loss_forward(xp, fp, mp, gp, om, lp, begin, end, c, p);
    });
    ctx->save_for_backward({pred, frames, mask, gate});
    ctx->saved_data["omega"] = omega;
    return loss;
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const at::Tensor& pred = saved[0];
    const at::Tensor& frames = saved[1];
    const at::Tensor& mask = saved[2];
    const at::Tensor& gate = saved[3];
    const float om = static_cast<float>(ctx->saved_data["omega"].toDouble());
    const at::Tensor dloss = grads[0].contiguous();
    const int64_t b = pred.size(0), t = pred.size(1), c = pred.size(2);
    const int64_t p = pred.size(3) * pred.size(4);
    at::Tensor dpred = at::empty_like(pred);
    const float* xp = pred.const_data_ptr<float>();
    const uint8_t* fp = frames.const_data_ptr<uint8_t>();
    const float* mp = mask.const_data_ptr<float>();
    const float* gp = gate.const_data_ptr<float>();
    const float* dlp = dloss.const_data_ptr<float>();
    float* dxp = dpred.data_ptr<float>();
    at::parallel_for(0, b * t, 1, [&](int64_t begin, int64_t end) {
      mawm_video_loss_backward(xp, fp, mp, gp, om, dlp, dxp, begin, end, c, p);
    });
    return {dpred, at::Tensor(), at::Tensor(), at::Tensor(), at::Tensor()};
  }
};

}  // namespace

// C entry point for Rust (tensor handles are tch's `at::Tensor*`; see mawm_glue::guarded).
extern "C" char* mawm_video_loss(const at::Tensor* pred, const at::Tensor* frames,
                                 const at::Tensor* mask, const at::Tensor* gate, double omega,
                                 at::Tensor** out) {
  return mawm_glue::guarded(out, [&] {
    TORCH_CHECK(pred->dim() == 5 && pred->scalar_type() == at::kFloat && pred->device().is_cpu(),
                "video_loss: pred must be a float CPU (B, T, C, H, W)");
    TORCH_CHECK(frames->sizes() == pred->sizes() && frames->scalar_type() == at::kByte &&
                    frames->device().is_cpu(),
                "video_loss: frames must be u8 CPU, shaped like pred");
    const auto s = pred->sizes();
    TORCH_CHECK(mask->dim() == 4 && mask->size(0) == s[0] && mask->size(1) == s[1] &&
                    mask->size(2) == s[3] && mask->size(3) == s[4] &&
                    mask->scalar_type() == at::kFloat && mask->device().is_cpu(),
                "video_loss: mask must be a float CPU (B, T, H, W)");
    TORCH_CHECK(gate->dim() == 2 && gate->size(0) == s[0] && gate->size(1) == s[1] &&
                    gate->scalar_type() == at::kFloat && gate->device().is_cpu(),
                "video_loss: gate must be a float CPU (B, T)");
    TORCH_CHECK(!frames->requires_grad() && !mask->requires_grad() && !gate->requires_grad(),
                "video_loss: only pred may need a gradient");
    return VideoLoss::apply(*pred, *frames, *mask, *gate, omega);
  });
}
