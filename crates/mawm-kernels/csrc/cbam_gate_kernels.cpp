// The arithmetic of cbam_gate.cpp per image, in a translation unit compiled with AVX2 and FMA
// (called only where the CPU has both). Plain loops over rows of pixels, which the compiler
// vectorises (the sums by `omp simd` reductions, built with -fopenmp-simd), but for the gate's
// logistic function, which it left scalar: that one eight pixels at a time with intrinsics, the
// operations the compiler made of the scalar one (tested bit for bit against a reference).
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

#if defined(__AVX2__) && defined(__FMA__)
#include <immintrin.h>
#define MAWM_AVX2 1
#endif

namespace {

using mawm_math::sigmoid_scalar;

#ifdef MAWM_AVX2
// out[q] = sigmoid_scalar(zs[q]) for 8 lanes, with the roundings of its compiled form:
// 1 / fma(p, 2^n, 1) with p = fma(p5(r), r², r) + 1 and r = x − n·ln2 (two fused steps),
// x = −z (channel_norm_silu's exp8 instead ends fma(p5(r), r², r + 1)). Lanes whose x the
// scalar code clamps (|x| beyond 87.3 / 88.3, where it returns constants folded at compile
// time) are recomputed by sigmoid_scalar itself.
inline void sigmoid8(const float* zs, float* out) {
  using namespace mawm_math;
  const __m256 x = _mm256_sub_ps(_mm256_setzero_ps(), _mm256_loadu_ps(zs));
  __m256 n, r;
  reduce8(x, n, r);
  const __m256 one = _mm256_set1_ps(1.f);
  const __m256 p = _mm256_add_ps(_mm256_fmadd_ps(poly8(r), _mm256_mul_ps(r, r), r), one);
  const __m256 s = _mm256_div_ps(one, _mm256_fmadd_ps(p, pow2_8(n), one));
  _mm256_storeu_ps(out, s);
  const __m256 clamped = _mm256_or_ps(_mm256_cmp_ps(x, _mm256_set1_ps(-87.3f), _CMP_LT_OQ),
                                      _mm256_cmp_ps(x, _mm256_set1_ps(88.3f), _CMP_GT_OQ));
  if (_mm256_movemask_ps(clamped) != 0) {
    for (int q = 0; q < 8; ++q) out[q] = sigmoid_scalar(zs[q]);
  }
}

// Three planar vectors (a, b, c: 8 pixels each) → 24 floats interleaved a0 b0 c0 a1 … c7, and
// back: element moves only.
inline void interleave3(__m256 a, __m256 b, __m256 c, float* out) {
  const __m256i i0 = _mm256_setr_epi32(0, 0, 0, 1, 1, 1, 2, 2);
  const __m256i i1 = _mm256_setr_epi32(2, 3, 3, 3, 4, 4, 4, 5);
  const __m256i i2 = _mm256_setr_epi32(5, 5, 6, 6, 6, 7, 7, 7);
  auto pick = [](__m256 v, __m256i i) { return _mm256_permutevar8x32_ps(v, i); };
  _mm256_storeu_ps(out, _mm256_blend_ps(_mm256_blend_ps(pick(a, i0), pick(b, i0), 0x92),
                                        pick(c, i0), 0x24));
  _mm256_storeu_ps(out + 8, _mm256_blend_ps(_mm256_blend_ps(pick(a, i1), pick(b, i1), 0x24),
                                            pick(c, i1), 0x49));
  _mm256_storeu_ps(out + 16, _mm256_blend_ps(_mm256_blend_ps(pick(a, i2), pick(b, i2), 0x49),
                                             pick(c, i2), 0x92));
}

inline void deinterleave3(const float* in, __m256& a, __m256& b, __m256& c) {
  const __m256 v0 = _mm256_loadu_ps(in), v1 = _mm256_loadu_ps(in + 8),
               v2 = _mm256_loadu_ps(in + 16);
  // Each channel's elements sit at distinct positions of the three vectors: blend, then sort.
  const __m256 ta = _mm256_blend_ps(_mm256_blend_ps(v0, v1, 0x92), v2, 0x24);
  const __m256 tb = _mm256_blend_ps(_mm256_blend_ps(v0, v1, 0x24), v2, 0x49);
  const __m256 tc = _mm256_blend_ps(_mm256_blend_ps(v0, v1, 0x49), v2, 0x92);
  a = _mm256_permutevar8x32_ps(ta, _mm256_setr_epi32(0, 3, 6, 1, 4, 7, 2, 5));
  b = _mm256_permutevar8x32_ps(tb, _mm256_setr_epi32(1, 4, 7, 2, 5, 0, 3, 6));
  c = _mm256_permutevar8x32_ps(tc, _mm256_setr_epi32(2, 5, 0, 3, 6, 1, 4, 7));
}
#endif

// s[p] = σ(z[p]) for p < n.
void sigmoid_all(const float* z, float* s, int64_t n) {
  int64_t p = 0;
#ifdef MAWM_AVX2
  for (; p + 8 <= n; p += 8) sigmoid8(z + p, s + p);
#endif
  for (; p < n; ++p) s[p] = sigmoid_scalar(z[p]);
}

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
    sigmoid_all(z.data(), sn, hw);
    float* yn = y + n * hw * c;
    int64_t done = 0;
#ifdef MAWM_AVX2
    if (c == 3) {
      // The image's three channels, eight pixels at a time, written channels-last.
      const __m256 g0 = _mm256_set1_ps(gn[0]), g1 = _mm256_set1_ps(gn[1]),
                   g2 = _mm256_set1_ps(gn[2]);
      for (; done + 8 <= hw; done += 8) {
        const __m256 sv = _mm256_loadu_ps(sn + done);
        const float* fp = fn + done;
        interleave3(_mm256_mul_ps(_mm256_mul_ps(_mm256_loadu_ps(fp), g0), sv),
                    _mm256_mul_ps(_mm256_mul_ps(_mm256_loadu_ps(fp + hw), g1), sv),
                    _mm256_mul_ps(_mm256_mul_ps(_mm256_loadu_ps(fp + 2 * hw), g2), sv),
                    yn + done * 3);
      }
    }
#endif
    for (int64_t ch = 0; ch < c; ++ch) {
      const float gk = gn[ch];
      const float* fk = fn + ch * hw;
      for (int64_t p = done; p < hw; ++p) yn[p * c + ch] = fk[p] * gk * sn[p];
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
    int64_t moved = 0;
#ifdef MAWM_AVX2
    if (c == 3) {
      for (; moved + 8 <= hw; moved += 8) {
        __m256 a, b, cc;
        deinterleave3(dyn + moved * 3, a, b, cc);
        _mm256_storeu_ps(dyc.data() + moved, a);
        _mm256_storeu_ps(dyc.data() + hw + moved, b);
        _mm256_storeu_ps(dyc.data() + 2 * hw + moved, cc);
      }
    }
#endif
    for (int64_t p = moved; p < hw; ++p) {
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
