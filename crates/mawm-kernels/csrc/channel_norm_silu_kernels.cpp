// The arithmetic of channel_norm_silu.cpp over plain float rows, in a translation unit of its
// own compiled with AVX2 and FMA (the Rust side calls it only where the CPU has both). Rows
// whose length is a multiple of 8 (every preset's channel counts) run on 8-float vectors, rows of
// 8 and 16 eight pixels at a time; other lengths take the scalar loop. e^x is the Cephes
// single-precision polynomial (≈1 ulp), so results agree with the unfused ATen composition to
// float rounding (tested).

#include <cstdint>
#include <cstring>

#if defined(__AVX2__) && defined(__FMA__)
#include <immintrin.h>
#define MAWM_AVX2 1
#endif

#include "cephes_exp.h"

namespace {

using namespace mawm_math;

#ifdef MAWM_AVX2
inline __m256 exp8(__m256 x) {
  x = _mm256_min_ps(_mm256_max_ps(x, _mm256_set1_ps(-87.3f)), _mm256_set1_ps(88.3f));
  __m256 n, r;
  reduce8(x, n, r);
  const __m256 p = _mm256_fmadd_ps(poly8(r), _mm256_mul_ps(r, r), _mm256_add_ps(r, _mm256_set1_ps(1.f)));
  return _mm256_mul_ps(p, pow2_8(n));
}

inline __m256 sigmoid8(__m256 z) {
  const __m256 one = _mm256_set1_ps(1.f);
  return _mm256_div_ps(one, _mm256_add_ps(one, exp8(_mm256_sub_ps(_mm256_setzero_ps(), z))));
}

inline float hsum8(__m256 v) {
  const __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
  const __m128 t = _mm_add_ps(s, _mm_movehl_ps(s, s));
  return _mm_cvtss_f32(_mm_add_ss(t, _mm_shuffle_ps(t, t, 1)));
}

// Lane p of the result: the sum of the 8 lanes of s[p] (eight horizontal sums at once).
inline __m256 hsum8x8(const __m256* s) {
  const __m256 ab = _mm256_hadd_ps(_mm256_hadd_ps(s[0], s[1]), _mm256_hadd_ps(s[2], s[3]));
  const __m256 cd = _mm256_hadd_ps(_mm256_hadd_ps(s[4], s[5]), _mm256_hadd_ps(s[6], s[7]));
  return _mm256_add_ps(_mm256_permute2f128_ps(ab, cd, 0x20), _mm256_permute2f128_ps(ab, cd, 0x31));
}

// Lane p of v in every lane.
inline __m256 lane(__m256 v, int p) { return _mm256_permutevar8x32_ps(v, _mm256_set1_epi32(p)); }

// Rows of 8·V ≤ 16 floats are short: one row at a time, the horizontal sums, the square root and
// the division form one long dependency chain per pixel. These take 8 pixels at a time, with the
// per-pixel statistics as the lanes of one vector.

// The forward of pixels p0 … p0 + 7.
template <int V>
inline void forward8(const float* x, const float* w, const float* b, float* y, float* mean,
                     float* rstd, int64_t p0, float eps) {
  constexpr int64_t c = 8 * V;
  const __m256 inv_c = _mm256_set1_ps(1.f / static_cast<float>(c));
  const float* rows = x + p0 * c;
  __m256 part[8];
#pragma GCC unroll 8
  for (int p = 0; p < 8; ++p) {
    part[p] = _mm256_loadu_ps(rows + p * c);
#pragma GCC unroll 2
    for (int j = 1; j < V; ++j)
      part[p] = _mm256_add_ps(part[p], _mm256_loadu_ps(rows + p * c + 8 * j));
  }
  const __m256 mv = _mm256_mul_ps(hsum8x8(part), inv_c);
#pragma GCC unroll 8
  for (int p = 0; p < 8; ++p) {
    const __m256 m = lane(mv, p);
    const __m256 d0 = _mm256_sub_ps(_mm256_loadu_ps(rows + p * c), m);
    part[p] = _mm256_mul_ps(d0, d0);
#pragma GCC unroll 2
    for (int j = 1; j < V; ++j) {
      const __m256 d = _mm256_sub_ps(_mm256_loadu_ps(rows + p * c + 8 * j), m);
      part[p] = _mm256_fmadd_ps(d, d, part[p]);
    }
  }
  const __m256 rv = _mm256_div_ps(
      _mm256_set1_ps(1.f),
      _mm256_sqrt_ps(_mm256_fmadd_ps(hsum8x8(part), inv_c, _mm256_set1_ps(eps))));
  _mm256_storeu_ps(mean + p0, mv);
  _mm256_storeu_ps(rstd + p0, rv);
  __m256 wv[V], bv[V];
#pragma GCC unroll 2
  for (int j = 0; j < V; ++j) {
    wv[j] = _mm256_loadu_ps(w + 8 * j);
    bv[j] = _mm256_loadu_ps(b + 8 * j);
  }
#pragma GCC unroll 8
  for (int p = 0; p < 8; ++p) {
    const __m256 m = lane(mv, p), r = lane(rv, p);
#pragma GCC unroll 2
    for (int j = 0; j < V; ++j) {
      const __m256 xh = _mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(rows + p * c + 8 * j), m), r);
      const __m256 z = _mm256_fmadd_ps(xh, wv[j], bv[j]);
      _mm256_storeu_ps(y + (p0 + p) * c + 8 * j, _mm256_mul_ps(z, sigmoid8(z)));
    }
  }
}

// The backward of rows of exactly 8·V floats, with dw and db summed in registers over the
// whole block of pixels (V ≤ 8 covers 8 … 64 channels).
template <int V>
void backward_vec(const float* x, const float* w, const float* b, const float* mean,
                  const float* rstd, const float* dy, float* dx, float* dw_acc, float* db_acc,
                  int64_t begin, int64_t end) {
  constexpr int64_t c = 8 * V;
  const float inv_c = 1.f / static_cast<float>(c);
  const __m256 one = _mm256_set1_ps(1.f);
  __m256 dwv[V], dbv[V], wv[V], bv[V];
  for (int j = 0; j < V; ++j) {
    dwv[j] = dbv[j] = _mm256_setzero_ps();
    wv[j] = _mm256_loadu_ps(w + 8 * j);
    bv[j] = _mm256_loadu_ps(b + 8 * j);
  }
  int64_t p = begin;
  if (V <= 2) {
    // 8 pixels at a time (see forward8): dz·w kept in `dx` between the two passes.
    const __m256 inv_cv = _mm256_set1_ps(inv_c);
    for (; p + 8 <= end; p += 8) {
      const __m256 mv8 = _mm256_loadu_ps(mean + p), rv8 = _mm256_loadu_ps(rstd + p);
      __m256 gs[8], gxs[8];
#pragma GCC unroll 8
      for (int q = 0; q < 8; ++q) {
        const float* row = x + (p + q) * c;
        const float* drow = dy + (p + q) * c;
        float* out = dx + (p + q) * c;
        const __m256 m = lane(mv8, q), r = lane(rv8, q);
        gs[q] = gxs[q] = _mm256_setzero_ps();
#pragma GCC unroll 2
        for (int j = 0; j < V; ++j) {
          const __m256 xh = _mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(row + 8 * j), m), r);
          const __m256 z = _mm256_fmadd_ps(xh, wv[j], bv[j]);
          const __m256 s = sigmoid8(z);
          const __m256 dz = _mm256_mul_ps(_mm256_mul_ps(_mm256_loadu_ps(drow + 8 * j), s),
                                          _mm256_fmadd_ps(z, _mm256_sub_ps(one, s), one));
          dwv[j] = _mm256_fmadd_ps(dz, xh, dwv[j]);
          dbv[j] = _mm256_add_ps(dz, dbv[j]);
          const __m256 g = _mm256_mul_ps(dz, wv[j]);
          gs[q] = _mm256_add_ps(gs[q], g);
          gxs[q] = _mm256_fmadd_ps(g, xh, gxs[q]);
          _mm256_storeu_ps(out + 8 * j, g);
        }
      }
      const __m256 gm8 = _mm256_mul_ps(hsum8x8(gs), inv_cv);
      const __m256 gxm8 = _mm256_mul_ps(hsum8x8(gxs), inv_cv);
#pragma GCC unroll 8
      for (int q = 0; q < 8; ++q) {
        const float* row = x + (p + q) * c;
        float* out = dx + (p + q) * c;
        const __m256 m = lane(mv8, q), r = lane(rv8, q);
        const __m256 gm = lane(gm8, q), gxm = lane(gxm8, q);
#pragma GCC unroll 2
        for (int j = 0; j < V; ++j) {
          const __m256 xh = _mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(row + 8 * j), m), r);
          const __m256 g = _mm256_loadu_ps(out + 8 * j);
          _mm256_storeu_ps(out + 8 * j,
                           _mm256_mul_ps(r, _mm256_fnmadd_ps(xh, gxm, _mm256_sub_ps(g, gm))));
        }
      }
    }
  }
  for (; p < end; ++p) {
    const float* row = x + p * c;
    const float* drow = dy + p * c;
    float* out = dx + p * c;
    const __m256 mv = _mm256_set1_ps(mean[p]), rv = _mm256_set1_ps(rstd[p]);
    __m256 xh[V], g[V];
    __m256 gs = _mm256_setzero_ps(), gxs = _mm256_setzero_ps();
    for (int j = 0; j < V; ++j) {
      xh[j] = _mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(row + 8 * j), mv), rv);
      const __m256 z = _mm256_fmadd_ps(xh[j], wv[j], bv[j]);
      const __m256 s = sigmoid8(z);
      // dz = dy·s·(1 + z·(1 − s))
      const __m256 dz = _mm256_mul_ps(_mm256_mul_ps(_mm256_loadu_ps(drow + 8 * j), s),
                                      _mm256_fmadd_ps(z, _mm256_sub_ps(one, s), one));
      dwv[j] = _mm256_fmadd_ps(dz, xh[j], dwv[j]);
      dbv[j] = _mm256_add_ps(dz, dbv[j]);
      g[j] = _mm256_mul_ps(dz, wv[j]);
      gs = _mm256_add_ps(gs, g[j]);
      gxs = _mm256_fmadd_ps(g[j], xh[j], gxs);
    }
    const __m256 gm = _mm256_set1_ps(hsum8(gs) * inv_c);
    const __m256 gxm = _mm256_set1_ps(hsum8(gxs) * inv_c);
    for (int j = 0; j < V; ++j) {
      // dx = r·(g − mean(g) − x̂·mean(g·x̂))
      _mm256_storeu_ps(out + 8 * j,
                       _mm256_mul_ps(rv, _mm256_fnmadd_ps(xh[j], gxm, _mm256_sub_ps(g[j], gm))));
    }
  }
  for (int j = 0; j < V; ++j) {
    _mm256_storeu_ps(dw_acc + 8 * j, _mm256_add_ps(_mm256_loadu_ps(dw_acc + 8 * j), dwv[j]));
    _mm256_storeu_ps(db_acc + 8 * j, _mm256_add_ps(_mm256_loadu_ps(db_acc + 8 * j), dbv[j]));
  }
}
#endif

}  // namespace

extern "C" void mawm_cns_forward(const float* x, const float* w, const float* b, float* y,
                                 float* mean, float* rstd, int64_t begin, int64_t end, int64_t c,
                                 float eps) {
  const float inv_c = 1.f / static_cast<float>(c);
  int64_t p = begin;
#ifdef MAWM_AVX2
  if (c == 8) {
    for (; p + 8 <= end; p += 8) forward8<1>(x, w, b, y, mean, rstd, p, eps);
  } else if (c == 16) {
    for (; p + 8 <= end; p += 8) forward8<2>(x, w, b, y, mean, rstd, p, eps);
  }
#endif
  for (; p < end; ++p) {
    const float* row = x + p * c;
    float* out = y + p * c;
#ifdef MAWM_AVX2
    if (c % 8 == 0) {
      __m256 acc = _mm256_setzero_ps();
      for (int64_t k = 0; k < c; k += 8) acc = _mm256_add_ps(acc, _mm256_loadu_ps(row + k));
      const float m = hsum8(acc) * inv_c;
      const __m256 mv = _mm256_set1_ps(m);
      __m256 sq = _mm256_setzero_ps();
      for (int64_t k = 0; k < c; k += 8) {
        const __m256 d = _mm256_sub_ps(_mm256_loadu_ps(row + k), mv);
        sq = _mm256_fmadd_ps(d, d, sq);
      }
      const float r = 1.f / __builtin_sqrtf(hsum8(sq) * inv_c + eps);
      mean[p] = m;
      rstd[p] = r;
      const __m256 rv = _mm256_set1_ps(r);
      for (int64_t k = 0; k < c; k += 8) {
        const __m256 xh = _mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(row + k), mv), rv);
        const __m256 z = _mm256_fmadd_ps(xh, _mm256_loadu_ps(w + k), _mm256_loadu_ps(b + k));
        _mm256_storeu_ps(out + k, _mm256_mul_ps(z, sigmoid8(z)));
      }
      continue;
    }
#endif
    float sum = 0.f;
    for (int64_t k = 0; k < c; ++k) sum += row[k];
    const float m = sum * inv_c;
    float sq = 0.f;
    for (int64_t k = 0; k < c; ++k) sq += (row[k] - m) * (row[k] - m);
    const float r = 1.f / __builtin_sqrtf(sq * inv_c + eps);
    mean[p] = m;
    rstd[p] = r;
    for (int64_t k = 0; k < c; ++k) {
      const float z = (row[k] - m) * r * w[k] + b[k];
      out[k] = z * sigmoid_scalar(z);
    }
  }
}

// Adds this block's dw and db to `dw_acc`, `db_acc` (the caller's per-thread partial sums).
extern "C" void mawm_cns_backward(const float* x, const float* w, const float* b,
                                  const float* mean, const float* rstd, const float* dy,
                                  float* dx, float* dw_acc, float* db_acc, int64_t begin,
                                  int64_t end, int64_t c) {
#ifdef MAWM_AVX2
  switch (c) {
    case 8: return backward_vec<1>(x, w, b, mean, rstd, dy, dx, dw_acc, db_acc, begin, end);
    case 16: return backward_vec<2>(x, w, b, mean, rstd, dy, dx, dw_acc, db_acc, begin, end);
    case 32: return backward_vec<4>(x, w, b, mean, rstd, dy, dx, dw_acc, db_acc, begin, end);
    case 64: return backward_vec<8>(x, w, b, mean, rstd, dy, dx, dw_acc, db_acc, begin, end);
    default: break;
  }
#endif
  const float inv_c = 1.f / static_cast<float>(c);
  for (int64_t p = begin; p < end; ++p) {
    const float* row = x + p * c;
    const float* drow = dy + p * c;
    float* out = dx + p * c;
    const float m = mean[p], r = rstd[p];
#ifdef MAWM_AVX2
    if (c % 8 == 0 && c <= 1024) {
      // Two passes over the row: dz and its sums, then dx (dz kept in `out` meanwhile).
      const __m256 mv = _mm256_set1_ps(m), rv = _mm256_set1_ps(r), one = _mm256_set1_ps(1.f);
      __m256 gs = _mm256_setzero_ps(), gxs = _mm256_setzero_ps();
      for (int64_t k = 0; k < c; k += 8) {
        const __m256 xh = _mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(row + k), mv), rv);
        const __m256 wv = _mm256_loadu_ps(w + k);
        const __m256 z = _mm256_fmadd_ps(xh, wv, _mm256_loadu_ps(b + k));
        const __m256 s = sigmoid8(z);
        // dz = dy·s·(1 + z·(1 − s))
        const __m256 dz = _mm256_mul_ps(_mm256_mul_ps(_mm256_loadu_ps(drow + k), s),
                                        _mm256_fmadd_ps(z, _mm256_sub_ps(one, s), one));
        _mm256_storeu_ps(dw_acc + k, _mm256_fmadd_ps(dz, xh, _mm256_loadu_ps(dw_acc + k)));
        _mm256_storeu_ps(db_acc + k, _mm256_add_ps(dz, _mm256_loadu_ps(db_acc + k)));
        const __m256 g = _mm256_mul_ps(dz, wv);
        gs = _mm256_add_ps(gs, g);
        gxs = _mm256_fmadd_ps(g, xh, gxs);
        _mm256_storeu_ps(out + k, g);
      }
      const __m256 gm = _mm256_set1_ps(hsum8(gs) * inv_c);
      const __m256 gxm = _mm256_set1_ps(hsum8(gxs) * inv_c);
      for (int64_t k = 0; k < c; k += 8) {
        const __m256 xh = _mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(row + k), mv), rv);
        const __m256 g = _mm256_loadu_ps(out + k);
        // dx = r·(g − mean(g) − x̂·mean(g·x̂))
        _mm256_storeu_ps(out + k, _mm256_mul_ps(rv, _mm256_fnmadd_ps(xh, gxm, _mm256_sub_ps(g, gm))));
      }
      continue;
    }
#endif
    float g_sum = 0.f, gx_sum = 0.f;
    for (int64_t k = 0; k < c; ++k) {
      const float xh = (row[k] - m) * r;
      const float z = xh * w[k] + b[k];
      const float s = sigmoid_scalar(z);
      const float dz = drow[k] * s * (1.f + z * (1.f - s));
      dw_acc[k] += dz * xh;
      db_acc[k] += dz;
      out[k] = dz * w[k];
      g_sum += out[k];
      gx_sum += out[k] * xh;
    }
    const float g_mean = g_sum * inv_c, gx_mean = gx_sum * inv_c;
    for (int64_t k = 0; k < c; ++k) {
      const float xh = (row[k] - m) * r;
      out[k] = r * (out[k] - g_mean - xh * gx_mean);
    }
  }
}
