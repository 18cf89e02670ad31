// AdamW's in-place CPU step (src/optim/fused.rs) over a range of elements, in two loops around
// ATen's own square root (adamw.cpp): the float operations of `AdamW::apply_in_place`'s ATen ops
// in their order, with the same roundings. ATen's `lerp_` and `addcmul_` are fused
// multiply-adds on this build (in their vector loops and their scalar tails alike; the tests
// compare with the ATen ops), so they are written as `std::fma` here; every other step rounds
// on its own. This file is compiled on its own with -ffp-contract=off, so that the compiler
// fuses nothing else.

#include <cmath>
#include <cstdint>

// m ← lerp(m, g, w); v ← addcmul(v·β2, g·(1 − β2), g); d ← v / bc2.
extern "C" void mawm_adamw_moments(float* m, float* v, const float* g, float* d, int64_t n,
                                   float lerp_weight, float beta2, float one_minus_beta2,
                                   float bc2) {
  // lerp: m + w·(g − m) for |w| < ½, else g − (1 − w)·(g − m), each one FMA.
  const bool small = std::fabs(lerp_weight) < 0.5f;
  const float coeff = small ? lerp_weight : lerp_weight - 1.f;
#pragma omp simd
  for (int64_t i = 0; i < n; ++i) {
    const float gi = g[i];
    const float mi = m[i];
    m[i] = std::fma(coeff, gi - mi, small ? mi : gi);
    const float vn = std::fma(gi * one_minus_beta2, gi, v[i] * beta2);
    v[i] = vn;
    d[i] = vn / bc2;
  }
}

// With s = √(v / bc2) from ATen: u ← m / (s + ε)·(lr / bc1)·scale; p ← p·decay − u.
extern "C" void mawm_adamw_apply(const float* m, const float* s, float* p, int64_t n, float eps,
                                 float lr_bc1, float scale, float decay) {
#pragma omp simd
  for (int64_t i = 0; i < n; ++i) {
    const float denom = s[i] + eps;
    float u = m[i] / denom;
    u = u * lr_bc1;
    u = u * scale;
    const float decayed = p[i] * decay;
    p[i] = decayed - u;
  }
}
