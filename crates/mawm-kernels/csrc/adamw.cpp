// AdamW's in-place CPU step as one pass over the flat moments and gradient and the parameters
// they cover (src/optim/fused.rs; the arithmetic is in adamw_kernels.cpp). The square root is
// ATen's own `sqrt_` (MKL's vector square root on this build, which is not the correctly
// rounded one) on blocks small enough to stay in cache. Compiled as part of kernels_glue.cpp.

#include "glue.h"

#include <algorithm>

#include <torch/csrc/autograd/variable.h>

extern "C" void mawm_adamw_moments(float* m, float* v, const float* g, float* d, int64_t n,
                                   float lerp_weight, float beta2, float one_minus_beta2,
                                   float bc2);
extern "C" void mawm_adamw_apply(const float* m, const float* s, float* p, int64_t n, float eps,
                                 float lr_bc1, float scale, float decay);

namespace {

// Elements per block: the block's m, v, g, the root buffer and the parameters' part stay in L2.
constexpr int64_t kBlock = 8192;

}  // namespace

// `count` parameters in the moments' order with their learning-rate multipliers `scale` and
// decay factors `decay`; m, v and g flat float buffers of their total size. Returns null, or a
// malloc'ed message (nothing written) when an input does not fit.
extern "C" char* mawm_adamw_step(const at::Tensor* m, const at::Tensor* v, const at::Tensor* g,
                                 const at::Tensor* const* params, const float* scale,
                                 const float* decay, int64_t count, float lerp_weight,
                                 float beta2, float one_minus_beta2, float bc2, float eps,
                                 float lr_bc1) {
  try {
    std::vector<int64_t> offset(static_cast<size_t>(count) + 1, 0);
    for (int64_t k = 0; k < count; ++k) {
      const at::Tensor& p = *params[k];
      TORCH_CHECK(p.device().is_cpu() && p.scalar_type() == at::kFloat && p.is_contiguous(),
                  "adamw: parameter ", k, " is not a contiguous float CPU tensor");
      offset[k + 1] = offset[k] + p.numel();
    }
    const int64_t total = offset[count];
    for (const at::Tensor* t : {m, v, g}) {
      TORCH_CHECK(t->device().is_cpu() && t->scalar_type() == at::kFloat &&
                      t->is_contiguous() && t->numel() == total,
                  "adamw: the flat buffers must be contiguous float CPU tensors of ", total,
                  " entries");
    }
    float* mp = m->data_ptr<float>();
    float* vp = v->data_ptr<float>();
    const float* gp = g->const_data_ptr<float>();
    std::vector<float*> pp(static_cast<size_t>(count));
    for (int64_t k = 0; k < count; ++k) pp[k] = params[k]->data_ptr<float>();
    at::parallel_for(0, total, kBlock, [&](int64_t begin, int64_t end) {
      at::Tensor root = at::empty({kBlock}, m->options());
      float* rp = root.data_ptr<float>();
      for (int64_t lo = begin; lo < end; lo += kBlock) {
        const int64_t hi = std::min(end, lo + kBlock), n = hi - lo;
        mawm_adamw_moments(mp + lo, vp + lo, gp + lo, rp, n, lerp_weight, beta2,
                           one_minus_beta2, bc2);
        at::Tensor s = root.narrow(0, 0, n);
        s.sqrt_();
        // Each parameter the block covers, with its own multiplier and decay.
        int64_t k = std::upper_bound(offset.begin(), offset.end(), lo) - offset.begin() - 1;
        for (; k < count && offset[k] < hi; ++k) {
          const int64_t a = std::max(lo, offset[k]), b = std::min(hi, offset[k + 1]);
          if (b <= a) continue;
          mawm_adamw_apply(mp + a, rp + (a - lo), pp[k] + (a - offset[k]), b - a, eps, lr_bc1,
                           scale[k], decay[k]);
        }
      }
    });
    // As an in-place ATen op would: saved copies of a parameter see that it changed.
    for (int64_t k = 0; k < count; ++k) torch::autograd::impl::bump_version(*params[k]);
    return nullptr;
  } catch (const std::exception& e) {
    return strdup(e.what());
  }
}
