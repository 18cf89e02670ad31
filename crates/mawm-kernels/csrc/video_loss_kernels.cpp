// The arithmetic of video_loss.cpp per frame, compiled with AVX2 and FMA (called only where the
// CPU has both); plain loops vectorised by the compiler (`omp simd`, built with -fopenmp-simd).
//
// Eq. 8 for frame n with C planes of P pixels: target o = frame / 255, pixel weight
// w_p = 1 − ω·(1 − m_p)·g_n, loss l_n = Σ_p w_p Σ_c (ô − o)²; its gradient
// dô = dl_n · 2·(ô − o)·w_p.

#include <cstdint>

extern "C" void mawm_video_loss_forward(const float* pred, const uint8_t* frames,
                                        const float* mask, const float* gate, float omega,
                                        float* loss, int64_t begin, int64_t end, int64_t c,
                                        int64_t p) {
  for (int64_t n = begin; n < end; ++n) {
    const float* m = mask + n * p;
    const float k = omega * gate[n];
    // Summed in double: a float sum over a frame's 12,288 values drifts by ~1e-5 relative.
    double sum = 0.0;
    for (int64_t ch = 0; ch < c; ++ch) {
      const float* x = pred + (n * c + ch) * p;
      const uint8_t* f = frames + (n * c + ch) * p;
#pragma omp simd reduction(+ : sum)
      for (int64_t i = 0; i < p; ++i) {
        const float e = x[i] - static_cast<float>(f[i]) / 255.f;
        sum += static_cast<double>(e * e * (1.f - (1.f - m[i]) * k));
      }
    }
    loss[n] = static_cast<float>(sum);
  }
}

extern "C" void mawm_video_loss_backward(const float* pred, const uint8_t* frames,
                                         const float* mask, const float* gate, float omega,
                                         const float* dloss, float* dpred, int64_t begin,
                                         int64_t end, int64_t c, int64_t p) {
  for (int64_t n = begin; n < end; ++n) {
    const float* m = mask + n * p;
    const float k = omega * gate[n];
    const float d = 2.f * dloss[n];
    for (int64_t ch = 0; ch < c; ++ch) {
      const float* x = pred + (n * c + ch) * p;
      const uint8_t* f = frames + (n * c + ch) * p;
      float* dx = dpred + (n * c + ch) * p;
#pragma omp simd
      for (int64_t i = 0; i < p; ++i) {
        const float e = x[i] - static_cast<float>(f[i]) / 255.f;
        dx[i] = d * e * (1.f - (1.f - m[i]) * k);
      }
    }
  }
}
