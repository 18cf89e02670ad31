// The arithmetic of cbam_gate.cpp per image, in a translation unit compiled with AVX2 and FMA
// (called only where the CPU has both). Plain loops over rows of pixels, which the compiler
// vectorises (the sums by `omp simd` reductions, built with -fopenmp-simd); no intrinsics.
//
// For one image, with f (C, H, W) planar, the channel gate g (C) and the spatial kernel
// w (2, k, k), r = (k − 1) / 2:
//   fc = f·g (per channel), P₀ = mean_c fc, P₁ = max_c fc (per pixel),
//   z = Σ_{j, dy, dx} w[j, dy, dx]·P_j[y + dy − r, x + dx − r] (zero outside), s = σ(z),
//   y = fc·s, written channels-last (H, W, C).
// Backward from dy (H, W, C), f needing no gradient:
//   dz = (Σ_c dy·fc)·s·(1 − s), dw[j, dy, dx] = Σ_p dz·P_j(shifted),
//   dP_j = the transposed correlation of dz with w_j,
//   dfc = dy·s + dP₀ / C + dP₁·[fc = P₁] / #{c : fc = P₁}   (max's gradient split over ties,
//   as ATen's amax backward does), dg[c] = Σ_p dfc·f.

#include <algorithm>
#include <cstdint>
#include <limits>
#include <vector>

#include "cephes_exp.h"

namespace {

using mawm_math::sigmoid_scalar;

// The pooled planes of one image, zero-padded by r on every side (row length W + 2r), and the
// per-pixel tie count of the channel maximum.
struct Pooled {
  int64_t pw;
  std::vector<float> mean, max, ties;
};

void pool(const float* f, const float* g, int64_t c, int64_t h, int64_t w, int64_t r,
          Pooled& out) {
  const int64_t hw = h * w;
  out.pw = w + 2 * r;
  const int64_t padded = (h + 2 * r) * out.pw;
  out.mean.assign(padded, 0.f);
  out.max.assign(padded, 0.f);
  out.ties.assign(hw, 0.f);
  std::vector<float> sum(hw, 0.f), mx(hw, -std::numeric_limits<float>::infinity());
  for (int64_t k = 0; k < c; ++k) {
    const float gk = g[k];
    const float* fk = f + k * hw;
    for (int64_t p = 0; p < hw; ++p) {
      const float v = fk[p] * gk;
      sum[p] += v;
      mx[p] = std::max(mx[p], v);
    }
  }
  for (int64_t k = 0; k < c; ++k) {
    const float gk = g[k];
    const float* fk = f + k * hw;
    for (int64_t p = 0; p < hw; ++p) out.ties[p] += (fk[p] * gk == mx[p]) ? 1.f : 0.f;
  }
  const float inv_c = 1.f / static_cast<float>(c);
  for (int64_t y = 0; y < h; ++y) {
    float* mrow = out.mean.data() + (y + r) * out.pw + r;
    float* xrow = out.max.data() + (y + r) * out.pw + r;
    for (int64_t x = 0; x < w; ++x) {
      mrow[x] = sum[y * w + x] * inv_c;
      xrow[x] = mx[y * w + x];
    }
  }
}

// z = the k×k correlation of the two padded planes with w (2, k, k).
void gate_logits(const Pooled& pl, const float* wt, int64_t h, int64_t w, int64_t k,
                 float* z) {
  std::fill(z, z + h * w, 0.f);
  const float* planes[2] = {pl.mean.data(), pl.max.data()};
  for (int j = 0; j < 2; ++j) {
    for (int64_t dy = 0; dy < k; ++dy) {
      for (int64_t dx = 0; dx < k; ++dx) {
        const float wv = wt[(j * k + dy) * k + dx];
        for (int64_t y = 0; y < h; ++y) {
          const float* in = planes[j] + (y + dy) * pl.pw + dx;
          float* o = z + y * w;
          for (int64_t x = 0; x < w; ++x) o[x] += wv * in[x];
        }
      }
    }
  }
}

}  // namespace

// Images [begin, end) of the batch: y (N, H, W, C) and the gate s (N, H, W).
extern "C" void mawm_cbam_gate_forward(const float* f, const float* g, const float* wt,
                                       float* y, float* s, int64_t begin, int64_t end,
                                       int64_t c, int64_t h, int64_t w, int64_t k) {
  const int64_t hw = h * w;
  const int64_t r = (k - 1) / 2;
  Pooled pl;
  std::vector<float> z(hw);
  for (int64_t n = begin; n < end; ++n) {
    const float* fn = f + n * c * hw;
    const float* gn = g + n * c;
    pool(fn, gn, c, h, w, r, pl);
    gate_logits(pl, wt, h, w, k, z.data());
    float* sn = s + n * hw;
    for (int64_t p = 0; p < hw; ++p) sn[p] = sigmoid_scalar(z[p]);
    float* yn = y + n * hw * c;
    for (int64_t ch = 0; ch < c; ++ch) {
      const float gk = gn[ch];
      const float* fk = fn + ch * hw;
      for (int64_t p = 0; p < hw; ++p) yn[p * c + ch] = fk[p] * gk * sn[p];
    }
  }
}

// The backward of images [begin, end): dg (N, C) rows written, dw (2·k·k) accumulated into
// `dw_acc` (one accumulator per thread).
extern "C" void mawm_cbam_gate_backward(const float* f, const float* g, const float* wt,
                                        const float* s, const float* dy, float* dg,
                                        double* dw_acc, int64_t begin, int64_t end, int64_t c,
                                        int64_t h, int64_t w, int64_t k) {
  const int64_t hw = h * w;
  const int64_t r = (k - 1) / 2;
  Pooled pl;
  std::vector<float> dyc(c * hw), dz(hw), dmean, dmax, mx(hw), a(hw), b(hw);
  for (int64_t n = begin; n < end; ++n) {
    const float* fn = f + n * c * hw;
    const float* gn = g + n * c;
    const float* sn = s + n * hw;
    const float* dyn = dy + n * hw * c;
    pool(fn, gn, c, h, w, r, pl);
    // dy planar, so that every loop below runs over contiguous pixels.
    for (int64_t p = 0; p < hw; ++p) {
      for (int64_t ch = 0; ch < c; ++ch) dyc[ch * hw + p] = dyn[p * c + ch];
    }
    // dz = (Σ_c dy·fc)·s·(1 − s)
    std::fill(dz.begin(), dz.end(), 0.f);
    for (int64_t ch = 0; ch < c; ++ch) {
      const float gk = gn[ch];
      const float* fk = fn + ch * hw;
      const float* dk = dyc.data() + ch * hw;
      for (int64_t p = 0; p < hw; ++p) dz[p] += dk[p] * (fk[p] * gk);
    }
    for (int64_t p = 0; p < hw; ++p) dz[p] *= sn[p] * (1.f - sn[p]);
    // dw and the padded dP_j.
    dmean.assign(pl.mean.size(), 0.f);
    dmax.assign(pl.max.size(), 0.f);
    const float* planes[2] = {pl.mean.data(), pl.max.data()};
    float* dplanes[2] = {dmean.data(), dmax.data()};
    for (int j = 0; j < 2; ++j) {
      for (int64_t ky = 0; ky < k; ++ky) {
        for (int64_t kx = 0; kx < k; ++kx) {
          const float wv = wt[(j * k + ky) * k + kx];
          float acc = 0.f;
          for (int64_t yy = 0; yy < h; ++yy) {
            const float* in = planes[j] + (yy + ky) * pl.pw + kx;
            float* din = dplanes[j] + (yy + ky) * pl.pw + kx;
            const float* d = dz.data() + yy * w;
            float row = 0.f;
#pragma omp simd reduction(+ : row)
            for (int64_t x = 0; x < w; ++x) {
              row += d[x] * in[x];
              din[x] += wv * d[x];
            }
            acc += row;
          }
          dw_acc[(j * k + ky) * k + kx] += acc;
        }
      }
    }
    // Per pixel: the channel maximum, dP₀ / C and dP₁ / #ties; then dg.
    const float inv_c = 1.f / static_cast<float>(c);
    for (int64_t yy = 0; yy < h; ++yy) {
      const int64_t row = (yy + r) * pl.pw + r;
      for (int64_t x = 0; x < w; ++x) {
        const int64_t p = yy * w + x;
        mx[p] = pl.max[row + x];
        a[p] = dmean[row + x] * inv_c;
        b[p] = dmax[row + x] / pl.ties[p];
      }
    }
    for (int64_t ch = 0; ch < c; ++ch) {
      const float gk = gn[ch];
      const float* fk = fn + ch * hw;
      const float* dk = dyc.data() + ch * hw;
      double acc = 0.0;
#pragma omp simd reduction(+ : acc)
      for (int64_t p = 0; p < hw; ++p) {
        const float tie = (fk[p] * gk == mx[p]) ? b[p] : 0.f;
        acc += static_cast<double>((dk[p] * sn[p] + a[p] + tie) * fk[p]);
      }
      dg[n * c + ch] = static_cast<float>(acc);
    }
  }
}
