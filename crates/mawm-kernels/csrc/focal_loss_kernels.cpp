// The arithmetic of focal_loss.cpp per frame, compiled with AVX2 and FMA (called only where the
// CPU has both); plain loops vectorised by the compiler (`omp simd`, built with -fopenmp-simd).
//
// Eq. 4 summed over a frame's P pixels, times its AMAS gate g_n (eq. 6). With x the logit, m the
// mask, e = e^{−|x|}:  bce = max(x, 0) − x·m + ln(1 + e)  (= −ln p_t for m ∈ {0, 1}),
// p_t = e^{−bce}, q = 1 − p_t, α_t = m·(2α − 1) + 1 − α,  FL = α_t·q^γ·bce,
// l_n = g_n·Σ_p FL. Its gradient, with dbce/dx = σ(x) − m and dq/dx = p_t·dbce/dx:
// dFL/dx = α_t·(σ(x) − m)·(γ·q^{γ−1}·p_t·bce + q^γ).

// Without FP-exception semantics (this file only; no kernel reads the FP status flags): GCC
// otherwise keeps the arithmetic after exp_scalar's clamps in branches it may not speculate, and
// the pixel loops stay scalar (measured: a `tiny` batch's forward took 19 ms instead of 2.6 ms).
#pragma GCC optimize("no-trapping-math")

#include <cstdint>
#include <cstring>

#include "cephes_exp.h"

namespace {

// ln x for a normal positive float: x = f·2^k with f in [√½, √2), ln(f) by the Cephes degree-9
// polynomial in f − 1 (≈1 ulp), plus k·ln 2 in two parts.
inline float log_scalar(float x) {
  int32_t bits;
  std::memcpy(&bits, &x, sizeof bits);
  int32_t k = ((bits >> 23) & 0xff) - 126;  // x = f·2^k, f in [½, 1)
  bits = (bits & 0x807fffff) | 0x3f000000;
  float f;
  std::memcpy(&f, &bits, sizeof f);
  // Selects between computed values only (no arithmetic under a condition), so that the
  // compiler vectorises the callers' loops.
  const bool low = f < 0.707106781186547524f;
  const float fk = static_cast<float>(k) - (low ? 1.f : 0.f);
  f = (low ? f + f : f) - 1.f;
  const float z = f * f;
  float y = 7.0376836292e-2f;
  y = y * f - 1.1514610310e-1f;
  y = y * f + 1.1676998740e-1f;
  y = y * f - 1.2420140846e-1f;
  y = y * f + 1.4249322787e-1f;
  y = y * f - 1.6668057665e-1f;
  y = y * f + 2.0000714765e-1f;
  y = y * f - 2.4999993993e-1f;
  y = y * f + 3.3333331174e-1f;
  y = y * f * z;
  y += fk * mawm_math::kLn2Lo;
  y -= 0.5f * z;
  return f + y + fk * mawm_math::kLn2Hi;
}

// ln(1 + e) for e in [0, 1] without losing e's digits to the rounding of 1 + e: with u = fl(1 + e),
// ln(u)·e/(u − 1) (exact enough, since u − 1 is exact), and e itself where u rounds to 1.
inline float log1p_unit(float e) {
  const float u = 1.f + e;
  const float d = u - 1.f;
  const float l = log_scalar(u) * (e / (d == 0.f ? 1.f : d));
  return d == 0.f ? e : l;
}

// q^γ: W repeated products for a whole γ = W (a compile-time count, so the pixel loops stay
// vectorisable), else (W < 0) e^{γ·ln q}, 0 at q = 0 (γ > 0 there).
template <int W>
inline float power(float q, float gamma) {
  if constexpr (W >= 0) {
    float r = 1.f;
    for (int j = 0; j < W; ++j) r *= q;
    return r;
  } else {
    const float r = mawm_math::exp_scalar(gamma * log_scalar(q > 0.f ? q : 1.f));
    return q > 0.f ? r : 0.f;
  }
}

template <int W>
void forward(const float* logits, const float* mask, const float* gate, float alpha,
             float gamma, float* loss, int64_t begin, int64_t end, int64_t p) {
  const float a1 = 2.f * alpha - 1.f, a0 = 1.f - alpha;
  for (int64_t n = begin; n < end; ++n) {
    const float* x = logits + n * p;
    const float* m = mask + n * p;
    // Summed in double, as the video loss: a frame has 4,096 terms.
    double sum = 0.0;
#pragma omp simd reduction(+ : sum)
    for (int64_t i = 0; i < p; ++i) {
      const float v = x[i];
      const float e = mawm_math::exp_scalar(v < 0.f ? v : -v);
      const float bce = (v > 0.f ? v : 0.f) - v * m[i] + log1p_unit(e);
      const float q = 1.f - mawm_math::exp_scalar(-bce);
      sum += static_cast<double>((m[i] * a1 + a0) * power<W>(q, gamma) * bce);
    }
    loss[n] = static_cast<float>(sum) * gate[n];
  }
}

template <int W>
void backward(const float* logits, const float* mask, const float* gate, float alpha,
              float gamma, const float* dloss, float* dlogits, int64_t begin, int64_t end,
              int64_t p) {
  const float a1 = 2.f * alpha - 1.f, a0 = 1.f - alpha;
  // q^{γ−1} for the first term; γ = 0 has none (its factor γ is 0, and q^{−1} may be ∞).
  constexpr int W1 = W > 0 ? W - 1 : W;
  for (int64_t n = begin; n < end; ++n) {
    const float* x = logits + n * p;
    const float* m = mask + n * p;
    float* dx = dlogits + n * p;
    const float d = dloss[n] * gate[n];
#pragma omp simd
    for (int64_t i = 0; i < p; ++i) {
      const float v = x[i];
      const float e = mawm_math::exp_scalar(v < 0.f ? v : -v);
      const float bce = (v > 0.f ? v : 0.f) - v * m[i] + log1p_unit(e);
      const float pt = mawm_math::exp_scalar(-bce);
      const float q = 1.f - pt;
      const float sig = (v >= 0.f ? 1.f : e) / (1.f + e);
      const float first = W == 0 ? 0.f : gamma * power<W1>(q, gamma - 1.f) * pt * bce;
      dx[i] = d * (m[i] * a1 + a0) * (sig - m[i]) * (first + power<W>(q, gamma));
    }
  }
}

}  // namespace

// `whole`: γ as a whole number 0…8 (the loops are compiled for each), else −1.
extern "C" void mawm_focal_loss_forward(const float* logits, const float* mask,
                                        const float* gate, float alpha, float gamma,
                                        int32_t whole, float* loss, int64_t begin, int64_t end,
                                        int64_t p) {
  switch (whole) {
#define MAWM_CASE(W) \
  case W:            \
    return forward<W>(logits, mask, gate, alpha, gamma, loss, begin, end, p);
    MAWM_CASE(0) MAWM_CASE(1) MAWM_CASE(2) MAWM_CASE(3) MAWM_CASE(4)
    MAWM_CASE(5) MAWM_CASE(6) MAWM_CASE(7) MAWM_CASE(8)
#undef MAWM_CASE
    default:
      return forward<-1>(logits, mask, gate, alpha, gamma, loss, begin, end, p);
  }
}

extern "C" void mawm_focal_loss_backward(const float* logits, const float* mask,
                                         const float* gate, float alpha, float gamma,
                                         int32_t whole, const float* dloss, float* dlogits,
                                         int64_t begin, int64_t end, int64_t p) {
  switch (whole) {
#define MAWM_CASE(W) \
  case W:            \
    return backward<W>(logits, mask, gate, alpha, gamma, dloss, dlogits, begin, end, p);
    MAWM_CASE(0) MAWM_CASE(1) MAWM_CASE(2) MAWM_CASE(3) MAWM_CASE(4)
    MAWM_CASE(5) MAWM_CASE(6) MAWM_CASE(7) MAWM_CASE(8)
#undef MAWM_CASE
    default:
      return backward<-1>(logits, mask, gate, alpha, gamma, dloss, dlogits, begin, end, p);
  }
}
