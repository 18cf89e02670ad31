// The arithmetic of deconv_out.cpp per image, compiled with AVX2 and FMA (called only where the
// CPU has both). The forward runs along output rows, 8 columns to a vector: written out with
// intrinsics for widths that are a multiple of 8 (every preset's 32-pixel rows), where the
// compiled plain loop spilled its accumulators, and as that plain loop otherwise; both do the
// same float operations in the same order (src/fused/deconv_out.rs tests them against a
// scalar reference bit for bit). The backward for 8 or 16 input channels (the CPU presets'
// decoders) keeps the channels in vector lanes (see backward_image_vec); other counts take
// plain loops.
//
// A 4×4 transposed convolution with stride 2 and padding 1, x (H, W, Cin) channels-last →
// y (Cout, 2H, 2W) planar: y[co, 2m + a, 2l + b] = bias[co] + Σ_ci Σ_taps x[ci, i, j]·w[ci, co,
// ky, kx] with 2i − 1 + ky = 2m + a and 2j − 1 + kx = 2l + b. Each output phase takes two taps
// per axis: phase 0 reads k = 1 at i = m and k = 3 at i = m − 1, phase 1 reads k = 0 at
// i = m + 1 and k = 2 at i = m. Inputs sit in zero-padded planes (H + 2) × (W + 2), so taps
// outside the map read zeros.

#include <algorithm>
#include <cstdint>
#include <vector>

#if defined(__AVX2__) && defined(__FMA__)
#include <immintrin.h>
#define MAWM_AVX2 1
#endif

namespace {

// The two taps (kernel index, input offset) of output phase 0 or 1, per axis.
constexpr int64_t kTap[2][2][2] = {{{1, 0}, {3, -1}}, {{0, 1}, {2, 0}}};

struct Shape {
  int64_t cin, cout, h, w, pw, plane;
  Shape(int64_t ci, int64_t co, int64_t hh, int64_t ww)
      : cin(ci), cout(co), h(hh), w(ww), pw(ww + 2), plane((hh + 2) * (ww + 2)) {}
  float weight(const float* wt, int64_t ci, int64_t co, int64_t ky, int64_t kx) const {
    return wt[((ci * cout + co) * 4 + ky) * 4 + kx];
  }
};

#ifdef MAWM_AVX2
// v[p] lane q → v[q] lane p (an 8 × 8 transpose).
inline void transpose8(__m256* v) {
  __m256 t[8], u[8];
  for (int p = 0; p < 8; p += 2) {
    t[p] = _mm256_unpacklo_ps(v[p], v[p + 1]);
    t[p + 1] = _mm256_unpackhi_ps(v[p], v[p + 1]);
  }
  for (int p = 0; p < 8; p += 4) {
    u[p] = _mm256_shuffle_ps(t[p], t[p + 2], 0x44);
    u[p + 1] = _mm256_shuffle_ps(t[p], t[p + 2], 0xEE);
    u[p + 2] = _mm256_shuffle_ps(t[p + 1], t[p + 3], 0x44);
    u[p + 3] = _mm256_shuffle_ps(t[p + 1], t[p + 3], 0xEE);
  }
  for (int p = 0; p < 4; ++p) {
    v[p] = _mm256_permute2f128_ps(u[p], u[p + 4], 0x20);
    v[p + 4] = _mm256_permute2f128_ps(u[p], u[p + 4], 0x31);
  }
}
#endif

// x (H, W, C) channels-last → the interiors of C zero-padded planes (the caller zeroes the
// planes once; only the interiors are written, so the borders stay zero from image to image).
void pad_planes(const float* x, const Shape& s, float* planes) {
#ifdef MAWM_AVX2
  if (s.cin % 8 == 0 && s.w % 8 == 0) {
    // 8 pixels × 8 channels at a time, transposed in registers.
    for (int64_t i = 0; i < s.h; ++i) {
      for (int64_t j = 0; j < s.w; j += 8) {
        const float* px = x + (i * s.w + j) * s.cin;
        for (int64_t k = 0; k < s.cin; k += 8) {
          __m256 v[8];
          for (int p = 0; p < 8; ++p) v[p] = _mm256_loadu_ps(px + p * s.cin + k);
          transpose8(v);
          float* dst = planes + k * s.plane + (i + 1) * s.pw + j + 1;
          for (int q = 0; q < 8; ++q) _mm256_storeu_ps(dst + q * s.plane, v[q]);
        }
      }
    }
    return;
  }
#endif
  for (int64_t i = 0; i < s.h; ++i) {
    for (int64_t j = 0; j < s.w; ++j) {
      const float* px = x + (i * s.w + j) * s.cin;
      for (int64_t k = 0; k < s.cin; ++k) planes[k * s.plane + (i + 1) * s.pw + j + 1] = px[k];
    }
  }
}

// dy (Cout, 2H, 2W) planar → a zero-padded plane per (co, a, b) holding dy[co, 2m + a, 2l + b].
void phase_planes(const float* dy, const Shape& s, float* phases) {
  std::fill(phases, phases + s.cout * 4 * s.plane, 0.f);
  for (int64_t co = 0; co < s.cout; ++co) {
    const float* d = dy + co * 4 * s.h * s.w;
    for (int64_t a = 0; a < 2; ++a) {
      for (int64_t b = 0; b < 2; ++b) {
        float* ph = phases + (co * 4 + a * 2 + b) * s.plane;
        for (int64_t m = 0; m < s.h; ++m) {
          const float* row = d + (2 * m + a) * 2 * s.w + b;
          float* out = ph + (m + 1) * s.pw + 1;
          for (int64_t l = 0; l < s.w; ++l) out[l] = row[2 * l];
        }
      }
    }
  }
}

// db[co] += Σ dy[co, ·, ·] of one image, dy (Cout, 2H, 2W) planar.
void add_bias_grad(const float* dy, const Shape& s, double* db) {
  for (int64_t co = 0; co < s.cout; ++co) {
    float sum = 0.f;
    const float* d = dy + co * 4 * s.h * s.w;
#pragma omp simd reduction(+ : sum)
    for (int64_t p = 0; p < 4 * s.h * s.w; ++p) sum += d[p];
    db[co] += sum;
  }
}

// Output rows 2m + a of channel co, both column phases, interleaved into `out` (2W floats):
// the plain loop, for widths the vector one (forward_row_vec) does not take.
void forward_row(const float* planes, const float* wt, const Shape& s, int64_t co, int64_t a,
                 int64_t m, float bias, float* out) {
  const int64_t w = s.w;
  std::vector<float> acc0v(w), acc1v(w);
  float* acc0 = acc0v.data();
  float* acc1 = acc1v.data();
  for (int64_t l = 0; l < w; ++l) acc0[l] = acc1[l] = bias;
  for (int64_t ci = 0; ci < s.cin; ++ci) {
    for (const auto& ty : kTap[a]) {
      const float* r = planes + ci * s.plane + (m + ty[1] + 1) * s.pw + 1;
      // Column phase 0: k = 1 at j = l, k = 3 at j = l − 1; phase 1: k = 0 at l + 1, k = 2 at l.
      const float w1 = s.weight(wt, ci, co, ty[0], 1), w3 = s.weight(wt, ci, co, ty[0], 3);
      const float w0 = s.weight(wt, ci, co, ty[0], 0), w2 = s.weight(wt, ci, co, ty[0], 2);
#pragma omp simd
      for (int64_t l = 0; l < w; ++l) {
        acc0[l] += w1 * r[l] + w3 * r[l - 1];
        acc1[l] += w0 * r[l + 1] + w2 * r[l];
      }
    }
  }
  for (int64_t l = 0; l < w; ++l) {
    out[2 * l] = acc0[l];
    out[2 * l + 1] = acc1[l];
  }
}

#ifdef MAWM_AVX2
// forward_row's arithmetic for NV·8 ≤ 32 columns from l0 (a multiple of 8), in NV + NV vector
// accumulators: per input channel and kernel row, acc + fma(w_a, x_a, w_b·x_b) for each column
// phase, the same operations in the same order as the compiled plain loop (tested bit for bit).
template <int NV>
inline void forward_row_vec(const float* planes, const float* wt, const Shape& s, int64_t co,
                            int64_t a, int64_t m, int64_t l0, float bias, float* out) {
  __m256 acc0[NV], acc1[NV];
  for (int v = 0; v < NV; ++v) acc0[v] = acc1[v] = _mm256_set1_ps(bias);
  for (int64_t ci = 0; ci < s.cin; ++ci) {
    for (const auto& ty : kTap[a]) {
      const float* r = planes + ci * s.plane + (m + ty[1] + 1) * s.pw + 1 + l0;
      const __m256 w1 = _mm256_set1_ps(s.weight(wt, ci, co, ty[0], 1));
      const __m256 w3 = _mm256_set1_ps(s.weight(wt, ci, co, ty[0], 3));
      const __m256 w0 = _mm256_set1_ps(s.weight(wt, ci, co, ty[0], 0));
      const __m256 w2 = _mm256_set1_ps(s.weight(wt, ci, co, ty[0], 2));
      for (int v = 0; v < NV; ++v) {
        const __m256 rm = _mm256_loadu_ps(r + 8 * v - 1), r0 = _mm256_loadu_ps(r + 8 * v),
                     rp = _mm256_loadu_ps(r + 8 * v + 1);
        acc0[v] = _mm256_add_ps(acc0[v], _mm256_fmadd_ps(w1, r0, _mm256_mul_ps(w3, rm)));
        acc1[v] = _mm256_add_ps(acc1[v], _mm256_fmadd_ps(w0, rp, _mm256_mul_ps(w2, r0)));
      }
    }
  }
  // Interleave the phases: out[2l] = acc0, out[2l + 1] = acc1.
  for (int v = 0; v < NV; ++v) {
    const __m256 lo = _mm256_unpacklo_ps(acc0[v], acc1[v]);
    const __m256 hi = _mm256_unpackhi_ps(acc0[v], acc1[v]);
    float* o = out + 2 * (l0 + 8 * v);
    _mm256_storeu_ps(o, _mm256_permute2f128_ps(lo, hi, 0x20));
    _mm256_storeu_ps(o + 8, _mm256_permute2f128_ps(lo, hi, 0x31));
  }
}

// A whole output row with the vector loop, in pieces of up to 32 columns (W a multiple of 8).
inline void forward_row_vecs(const float* planes, const float* wt, const Shape& s, int64_t co,
                             int64_t a, int64_t m, float bias, float* out) {
  for (int64_t l0 = 0; l0 < s.w; l0 += 32) {
    switch (std::min<int64_t>(4, (s.w - l0) / 8)) {
      case 4: forward_row_vec<4>(planes, wt, s, co, a, m, l0, bias, out); break;
      case 3: forward_row_vec<3>(planes, wt, s, co, a, m, l0, bias, out); break;
      case 2: forward_row_vec<2>(planes, wt, s, co, a, m, l0, bias, out); break;
      default: forward_row_vec<1>(planes, wt, s, co, a, m, l0, bias, out); break;
    }
  }
}
#endif

// dx row i of input channel ci: Σ over co and the 16 taps of w·dy at the outputs it fed.
template <int64_t kW>
void backward_data_row(const float* phases, const float* wt, const Shape& s, int64_t ci,
                       int64_t i, float* out /* strided by cin */) {
  constexpr int64_t kMax = kW > 0 ? kW : 1;
  const int64_t w = kW > 0 ? kW : s.w;
  float fixed[kMax];
  std::vector<float> dyn;
  float* acc = fixed;
  if (kW == 0) {
    dyn.resize(w);
    acc = dyn.data();
  }
  for (int64_t j = 0; j < w; ++j) acc[j] = 0.f;
  for (int64_t co = 0; co < s.cout; ++co) {
    for (int64_t a = 0; a < 2; ++a) {
      for (const auto& ty : kTap[a]) {
        // Output row 2m + a with m = i − offset read input row i through tap ty.
        const int64_t row = (i - ty[1] + 1) * s.pw + 1;
        const float* p0 = phases + (co * 4 + a * 2) * s.plane + row;
        const float* p1 = phases + (co * 4 + a * 2 + 1) * s.plane + row;
        const float w1 = s.weight(wt, ci, co, ty[0], 1), w3 = s.weight(wt, ci, co, ty[0], 3);
        const float w0 = s.weight(wt, ci, co, ty[0], 0), w2 = s.weight(wt, ci, co, ty[0], 2);
#pragma omp simd
        for (int64_t j = 0; j < w; ++j) {
          acc[j] += w1 * p0[j] + w3 * p0[j + 1] + w0 * p1[j - 1] + w2 * p1[j];
        }
      }
    }
  }
  for (int64_t j = 0; j < w; ++j) out[j * s.cin] = acc[j];
}

// dw of input channel ci, output channel co, row phase a: Σ_{i, j} x·dy over both taps ty and
// all four column taps, accumulated lane-wise and reduced once.
template <int64_t kW>
void backward_weight(const float* planes, const float* phases, const Shape& s, int64_t ci,
                     int64_t co, int64_t a, double* dw) {
  constexpr int64_t kMax = kW > 0 ? kW : 1;
  const int64_t w = kW > 0 ? kW : s.w;
  for (const auto& ty : kTap[a]) {
    // Lanes of the four column taps: k = 1, 3 (phase 0) and k = 0, 2 (phase 1).
    float fixed[4][kMax];
    std::vector<float> dyn;
    float* acc[4] = {fixed[0], fixed[1], fixed[2], fixed[3]};
    if (kW == 0) {
      dyn.assign(4 * w, 0.f);
      for (int q = 0; q < 4; ++q) acc[q] = dyn.data() + q * w;
    }
    for (int q = 0; q < 4; ++q) {
      for (int64_t j = 0; j < w; ++j) acc[q][j] = 0.f;
    }
    for (int64_t i = 0; i < s.h; ++i) {
      const float* xr = planes + ci * s.plane + (i + 1) * s.pw + 1;
      const int64_t row = (i - ty[1] + 1) * s.pw + 1;
      const float* p0 = phases + (co * 4 + a * 2) * s.plane + row;
      const float* p1 = phases + (co * 4 + a * 2 + 1) * s.plane + row;
#pragma omp simd
      for (int64_t j = 0; j < w; ++j) {
        acc[0][j] += xr[j] * p0[j];
        acc[1][j] += xr[j] * p0[j + 1];
        acc[2][j] += xr[j] * p1[j - 1];
        acc[3][j] += xr[j] * p1[j];
      }
    }
    const int64_t kx[4] = {1, 3, 0, 2};
    for (int q = 0; q < 4; ++q) {
      float sum = 0.f;
      for (int64_t j = 0; j < w; ++j) sum += acc[q][j];
      dw[((ci * s.cout + co) * 4 + ty[0]) * 4 + kx[q]] += sum;
    }
  }
}


#ifdef MAWM_AVX2
// The backward for C_in = 8·V (V = 1, 2: the tiny and small decoders), channels in vector lanes
// and the upstream gradient in zero-padded planes, dyp[co] (2H + 2) × (2W + 2): output pixel
// (2i − 1 + ky, 2j − 1 + kx) sits at padded (2i + ky, 2j + kx).
//
// dx[i, j, ·] = Σ_co Σ_{ky, kx} w[·, co, ky, kx]·dy[co, 2i − 1 + ky, 2j − 1 + kx]: P pixels of a
// row in P·V accumulators, each weight vector loaded once per P pixels, each dy value broadcast.
template <int V, int P>
inline void dx_block(const float* dyp, const float* wpk, const Shape& s, int64_t i, int64_t j0,
                     float* dx) {
  const int64_t pw2 = 2 * s.w + 2, plane2 = (2 * s.h + 2) * pw2;
  __m256 acc[P][V];
#pragma GCC unroll 8
  for (int p = 0; p < P; ++p)
#pragma GCC unroll 2
    for (int v = 0; v < V; ++v) acc[p][v] = _mm256_setzero_ps();
  for (int64_t co = 0; co < s.cout; ++co) {
    for (int64_t ky = 0; ky < 4; ++ky) {
      const float* row = dyp + co * plane2 + (2 * i + ky) * pw2 + 2 * j0;
#pragma GCC unroll 4
      for (int64_t kx = 0; kx < 4; ++kx) {
        const float* wq = wpk + ((co * 4 + ky) * 4 + kx) * s.cin;
        __m256 wv[V];
#pragma GCC unroll 2
        for (int v = 0; v < V; ++v) wv[v] = _mm256_loadu_ps(wq + 8 * v);
#pragma GCC unroll 8
        for (int p = 0; p < P; ++p) {
          const __m256 d = _mm256_broadcast_ss(row + 2 * p + kx);
#pragma GCC unroll 2
          for (int v = 0; v < V; ++v) acc[p][v] = _mm256_fmadd_ps(d, wv[v], acc[p][v]);
        }
      }
    }
  }
#pragma GCC unroll 8
  for (int p = 0; p < P; ++p)
#pragma GCC unroll 2
    for (int v = 0; v < V; ++v)
      _mm256_storeu_ps(dx + (i * s.w + j0 + p) * s.cin + 8 * v, acc[p][v]);
}

// dx_block<1, P> for 8 input channels with the kernel row's four weight vectors in registers:
// pixel p reads dy columns 2p … 2p + 3 of the padded row, the last two of which pixel p + 1
// reads first, so each dy value is broadcast once. Each accumulator still takes (co, ky, kx)
// in order.
template <int P>
inline void dx_block8(const float* dyp, const float* wpk, const Shape& s, int64_t i, int64_t j0,
                      float* dx) {
  const int64_t pw2 = 2 * s.w + 2, plane2 = (2 * s.h + 2) * pw2;
  __m256 acc[P];
  for (int p = 0; p < P; ++p) acc[p] = _mm256_setzero_ps();
  for (int64_t co = 0; co < s.cout; ++co) {
    for (int64_t ky = 0; ky < 4; ++ky) {
      const float* row = dyp + co * plane2 + (2 * i + ky) * pw2 + 2 * j0;
      const float* wq = wpk + (co * 4 + ky) * 4 * 8;
      const __m256 w0 = _mm256_loadu_ps(wq), w1 = _mm256_loadu_ps(wq + 8),
                   w2 = _mm256_loadu_ps(wq + 16), w3 = _mm256_loadu_ps(wq + 24);
      __m256 d0 = _mm256_broadcast_ss(row), d1 = _mm256_broadcast_ss(row + 1);
      for (int p = 0; p < P; ++p) {
        const __m256 d2 = _mm256_broadcast_ss(row + 2 * p + 2);
        const __m256 d3 = _mm256_broadcast_ss(row + 2 * p + 3);
        acc[p] = _mm256_fmadd_ps(d0, w0, acc[p]);
        acc[p] = _mm256_fmadd_ps(d1, w1, acc[p]);
        acc[p] = _mm256_fmadd_ps(d2, w2, acc[p]);
        acc[p] = _mm256_fmadd_ps(d3, w3, acc[p]);
        d0 = d2;
        d1 = d3;
      }
    }
  }
  for (int p = 0; p < P; ++p) _mm256_storeu_ps(dx + (i * s.w + j0 + p) * 8, acc[p]);
}

// dw[·, co, ky, kx] += Σ_{i, j} x[i, j, ·]·dy[co, 2i − 1 + ky, 2j − 1 + kx] for KY consecutive
// kernel rows from ky0 and all four kx: 4·KY·V accumulators over the image, each added to in
// pixel order. Two pixels at a time: pixel j reads dy columns 2j … 2j + 3 of a padded row and
// pixel j + 1 columns 2j + 2 … 2j + 5, so six broadcasts serve both.
template <int V, int KY>
inline void dw_pass(const float* x, const float* dyp, const Shape& s, int64_t co, int64_t ky0,
                    double* dw) {
  const int64_t pw2 = 2 * s.w + 2, plane2 = (2 * s.h + 2) * pw2;
  __m256 acc[KY][4][V];
  for (int a = 0; a < KY; ++a)
    for (int kx = 0; kx < 4; ++kx)
      for (int v = 0; v < V; ++v) acc[a][kx][v] = _mm256_setzero_ps();
  for (int64_t i = 0; i < s.h; ++i) {
    const float* xrow = x + i * s.w * s.cin;
    const float* rows = dyp + co * plane2 + (2 * i + ky0) * pw2;
    int64_t j = 0;
    for (; j + 2 <= s.w; j += 2) {
      __m256 x0[V], x1[V];
      for (int v = 0; v < V; ++v) {
        x0[v] = _mm256_loadu_ps(xrow + j * s.cin + 8 * v);
        x1[v] = _mm256_loadu_ps(xrow + (j + 1) * s.cin + 8 * v);
      }
      for (int a = 0; a < KY; ++a) {
        const float* row = rows + a * pw2 + 2 * j;
        __m256 d[6];
        for (int q = 0; q < 6; ++q) d[q] = _mm256_broadcast_ss(row + q);
        for (int kx = 0; kx < 4; ++kx)
          for (int v = 0; v < V; ++v) acc[a][kx][v] = _mm256_fmadd_ps(d[kx], x0[v], acc[a][kx][v]);
        for (int kx = 0; kx < 4; ++kx)
          for (int v = 0; v < V; ++v)
            acc[a][kx][v] = _mm256_fmadd_ps(d[kx + 2], x1[v], acc[a][kx][v]);
      }
    }
    for (; j < s.w; ++j) {
      __m256 xv[V];
      for (int v = 0; v < V; ++v) xv[v] = _mm256_loadu_ps(xrow + j * s.cin + 8 * v);
      for (int a = 0; a < KY; ++a) {
        const float* row = rows + a * pw2 + 2 * j;
        for (int kx = 0; kx < 4; ++kx) {
          const __m256 d = _mm256_broadcast_ss(row + kx);
          for (int v = 0; v < V; ++v) acc[a][kx][v] = _mm256_fmadd_ps(d, xv[v], acc[a][kx][v]);
        }
      }
    }
  }
  for (int a = 0; a < KY; ++a)
    for (int kx = 0; kx < 4; ++kx)
      for (int v = 0; v < V; ++v) {
        alignas(32) float lanes[8];
        _mm256_store_ps(lanes, acc[a][kx][v]);
        for (int l = 0; l < 8; ++l) {
          const int64_t ci = 8 * v + l;
          dw[((ci * s.cout + co) * 4 + ky0 + a) * 4 + kx] += lanes[l];
        }
      }
}

template <int V>
void backward_image_vec(const float* xn, const float* wpk, const float* dyn, float* dxn,
                        const Shape& s, float* dyp, double* dw) {
  // dy (Cout, 2H, 2W) → the interiors of zero-padded planes (the caller zeroes `dyp` once;
  // the borders stay zero from image to image).
  const int64_t pw2 = 2 * s.w + 2, plane2 = (2 * s.h + 2) * pw2;
  for (int64_t co = 0; co < s.cout; ++co)
    for (int64_t r = 0; r < 2 * s.h; ++r)
      std::copy(dyn + (co * 2 * s.h + r) * 2 * s.w, dyn + (co * 2 * s.h + r + 1) * 2 * s.w,
                dyp + co * plane2 + (r + 1) * pw2 + 1);
  // Every block gives each pixel the same sum in the same order, so the block widths only
  // decide the speed: 8 pixels per dx_block8 for 8 channels, then 4 per dx_block.
  for (int64_t i = 0; i < s.h; ++i) {
    int64_t j = 0;
    if (V == 1) {
      for (; j + 8 <= s.w; j += 8) dx_block8<8>(dyp, wpk, s, i, j, dxn);
    }
    for (; j + 4 <= s.w; j += 4) dx_block<V, 4>(dyp, wpk, s, i, j, dxn);
    for (; j < s.w; ++j) dx_block<V, 1>(dyp, wpk, s, i, j, dxn);
  }
  for (int64_t co = 0; co < s.cout; ++co) {
    if (V == 1) {
      dw_pass<V, 2>(xn, dyp, s, co, 0, dw);
      dw_pass<V, 2>(xn, dyp, s, co, 2, dw);
    } else {
      for (int64_t ky = 0; ky < 4; ++ky) dw_pass<V, 1>(xn, dyp, s, co, ky, dw);
    }
  }
}
#endif

}  // namespace

// Images [begin, end): x (N, H, W, Cin) channels-last, wt (Cin, Cout, 4, 4), bias (Cout) →
// y (N, Cout, 2H, 2W).
extern "C" void mawm_deconv_out_forward(const float* x, const float* wt, const float* bias,
                                        float* y, int64_t begin, int64_t end, int64_t cin,
                                        int64_t cout, int64_t h, int64_t w) {
  const Shape s(cin, cout, h, w);
  std::vector<float> planes(cin * s.plane, 0.f);
  for (int64_t n = begin; n < end; ++n) {
    pad_planes(x + n * h * w * cin, s, planes.data());
    float* yn = y + n * cout * 4 * h * w;
    for (int64_t co = 0; co < cout; ++co) {
      for (int64_t a = 0; a < 2; ++a) {
        for (int64_t m = 0; m < h; ++m) {
          float* out = yn + (co * 2 * h + 2 * m + a) * 2 * w;
#ifdef MAWM_AVX2
          if (w % 8 == 0) {
            forward_row_vecs(planes.data(), wt, s, co, a, m, bias[co], out);
            continue;
          }
#endif
          forward_row(planes.data(), wt, s, co, a, m, bias[co], out);
        }
      }
    }
  }
}

// The backward of images [begin, end) from dy (N, Cout, 2H, 2W) planar: dx (N, H, W, Cin)
// channels-last written, dw (Cin·Cout·16) then db (Cout) accumulated into `acc` (per thread).
extern "C" void mawm_deconv_out_backward(const float* x, const float* wt, const float* dy,
                                         float* dx, double* acc, int64_t begin, int64_t end,
                                         int64_t cin, int64_t cout, int64_t h, int64_t w) {
  const Shape s(cin, cout, h, w);
  double* dw = acc;
  double* db = acc + cin * cout * 16;
#ifdef MAWM_AVX2
  if (cin == 8 || cin == 16) {
    // w (Cin, Cout, 4, 4) → wpk[co][ky][kx][ci].
    std::vector<float> wpk(cin * cout * 16), dyp(cout * (2 * h + 2) * (2 * w + 2));
    for (int64_t ci = 0; ci < cin; ++ci)
      for (int64_t co = 0; co < cout; ++co)
        for (int64_t k = 0; k < 16; ++k)
          wpk[(co * 16 + k) * cin + ci] = wt[(ci * cout + co) * 16 + k];
    for (int64_t n = begin; n < end; ++n) {
      const float* dyn = dy + n * cout * 4 * h * w;
      add_bias_grad(dyn, s, db);
      const float* xn = x + n * h * w * cin;
      float* dxn = dx + n * h * w * cin;
      if (cin == 8) {
        backward_image_vec<1>(xn, wpk.data(), dyn, dxn, s, dyp.data(), dw);
      } else {
        backward_image_vec<2>(xn, wpk.data(), dyn, dxn, s, dyp.data(), dw);
      }
    }
    return;
  }
#endif
  std::vector<float> planes(cin * s.plane, 0.f), phases(cout * 4 * s.plane);
  for (int64_t n = begin; n < end; ++n) {
    pad_planes(x + n * h * w * cin, s, planes.data());
    const float* dyn = dy + n * cout * 4 * h * w;
    phase_planes(dyn, s, phases.data());
    add_bias_grad(dyn, s, db);
    float* dxn = dx + n * h * w * cin;
    for (int64_t ci = 0; ci < cin; ++ci) {
      for (int64_t i = 0; i < h; ++i) {
        float* out = dxn + i * w * cin + ci;
        if (w == 32) {
          backward_data_row<32>(phases.data(), wt, s, ci, i, out);
        } else {
          backward_data_row<0>(phases.data(), wt, s, ci, i, out);
        }
      }
      for (int64_t co = 0; co < cout; ++co) {
        for (int64_t a = 0; a < 2; ++a) {
          if (w == 32) {
            backward_weight<32>(planes.data(), phases.data(), s, ci, co, a, dw);
          } else {
            backward_weight<0>(planes.data(), phases.data(), s, ci, co, a, dw);
          }
        }
      }
    }
  }
}
