// The arithmetic of deconv_mid.cpp, compiled with AVX2 and FMA (called only where the CPU has
// both): a 4×4 transposed convolution with stride 2 and padding 1, channels-last in and out,
// no bias, to a multiple of 8 output channels (the glue takes 8 or 16).
//
// y[2m + a, 2l + b, co] = Σ_taps Σ_ci x[m + dy, l + dx, ci]·w[ci, co, ky, kx]: each output
// phase (a, b) takes two taps per axis — phase 0 reads k = 1 at offset 0 and k = 3 at offset −1,
// phase 1 reads k = 0 at offset +1 and k = 2 at offset 0. The input sits in a zero-padded
// (H + 2) × (W + 2) copy so the taps at the border read zeros. Each block computes P output
// pixels of one phase row × 8·V output channels in P·V vector accumulators: per (tap, ci), V
// weight vectors are loaded once and each input value is broadcast once, so a multiply-add costs
// about one load (the shape oneDNN runs at ~25 GFLOP/s here for 8 output channels).
//
// With 8 output channels a block takes both column phases at once (block8_both), which share
// most of their broadcasts. Summation order per output, in every block: taps (row-major over
// the phase's 2 × 2), then ci ascending (tested against a scalar reference bit for bit).

#include <algorithm>
#include <cstdint>
#include <vector>

#if defined(__AVX2__) && defined(__FMA__)
#include <immintrin.h>

namespace {

// (kernel index, input offset) of the two taps of phase 0 or 1, per axis.
constexpr int64_t kTap[2][2][2] = {{{1, 0}, {3, -1}}, {{0, 1}, {2, 0}}};

struct Shape {
  int64_t cin, cout, h, w, pw;
};

// P output pixels (columns l0 … l0 + P − 1 of phase b, output row 2m + a) × 8·V channels from
// co0, added over the four taps and every ci.
template <int V, int P>
inline void block(const float* pad, const float* wp, const Shape& s, int64_t a, int64_t b,
                  int64_t m, int64_t l0, int64_t co0, float* y) {
  __m256 acc[P][V];
#pragma GCC unroll 16
  for (int p = 0; p < P; ++p)
#pragma GCC unroll 4
    for (int v = 0; v < V; ++v) acc[p][v] = _mm256_setzero_ps();
  for (int ty = 0; ty < 2; ++ty) {
    const int64_t r = m + kTap[a][ty][1] + 1;
    for (int tx = 0; tx < 2; ++tx) {
      const float* xr = pad + (r * s.pw + l0 + kTap[b][tx][1] + 1) * s.cin;
      const float* wq = wp + (((a * 2 + b) * 2 + ty) * 2 + tx) * s.cin * s.cout + co0;
      for (int64_t ci = 0; ci < s.cin; ++ci) {
        __m256 wv[V];
#pragma GCC unroll 4
        for (int v = 0; v < V; ++v) wv[v] = _mm256_loadu_ps(wq + ci * s.cout + 8 * v);
#pragma GCC unroll 16
        for (int p = 0; p < P; ++p) {
          const __m256 xb = _mm256_broadcast_ss(xr + p * s.cin + ci);
#pragma GCC unroll 4
          for (int v = 0; v < V; ++v) acc[p][v] = _mm256_fmadd_ps(xb, wv[v], acc[p][v]);
        }
      }
    }
  }
  const int64_t ow = 2 * s.w;
  float* out = y + ((2 * m + a) * ow + 2 * l0 + b) * s.cout + co0;
#pragma GCC unroll 16
  for (int p = 0; p < P; ++p)
#pragma GCC unroll 4
    for (int v = 0; v < V; ++v) _mm256_storeu_ps(out + 2 * p * s.cout + 8 * v, acc[p][v]);
}

// block<1, P> for 8 output channels and both column phases at once: phase 1's taps read the
// pixel right of phase 0's, so per (tap, ci) P + 1 broadcasts serve 2·P multiply-adds (P + P
// per phase in block). Each accumulator takes the taps and channels in block's order.
template <int P>
inline void block8_both(const float* pad, const float* wp, const Shape& s, int64_t a, int64_t m,
                        int64_t l0, float* y) {
  __m256 acc0[P], acc1[P];
  for (int p = 0; p < P; ++p) acc0[p] = acc1[p] = _mm256_setzero_ps();
  for (int ty = 0; ty < 2; ++ty) {
    const int64_t r = m + kTap[a][ty][1] + 1;
    for (int tx = 0; tx < 2; ++tx) {
      // Phase 1 reads one pixel right of phase 0 at both taps (offsets +1, 0 against 0, −1).
      const float* xr = pad + (r * s.pw + l0 + kTap[0][tx][1] + 1) * s.cin;
      const float* wq0 = wp + (((a * 2 + 0) * 2 + ty) * 2 + tx) * s.cin * 8;
      const float* wq1 = wp + (((a * 2 + 1) * 2 + ty) * 2 + tx) * s.cin * 8;
      for (int64_t ci = 0; ci < s.cin; ++ci) {
        const __m256 w0 = _mm256_loadu_ps(wq0 + ci * 8), w1 = _mm256_loadu_ps(wq1 + ci * 8);
        __m256 xb = _mm256_broadcast_ss(xr + ci);
        for (int p = 0; p < P; ++p) {
          acc0[p] = _mm256_fmadd_ps(xb, w0, acc0[p]);
          xb = _mm256_broadcast_ss(xr + (p + 1) * s.cin + ci);
          acc1[p] = _mm256_fmadd_ps(xb, w1, acc1[p]);
        }
      }
    }
  }
  // Output pixels 2(l0 + p) and 2(l0 + p) + 1 are neighbours: one 64-byte run each.
  float* out = y + ((2 * m + a) * 2 * s.w + 2 * l0) * 8;
  for (int p = 0; p < P; ++p) {
    _mm256_storeu_ps(out + 16 * p, acc0[p]);
    _mm256_storeu_ps(out + 16 * p + 8, acc1[p]);
  }
}

// The 8-channel image: both column phases per block, then the columns left over one by one.
void image8(const float* pad, const float* wp, const Shape& s, float* y) {
  constexpr int P = 4;
  for (int64_t a = 0; a < 2; ++a) {
    for (int64_t m = 0; m < s.h; ++m) {
      int64_t l = 0;
      for (; l + P <= s.w; l += P) block8_both<P>(pad, wp, s, a, m, l, y);
      for (; l < s.w; ++l)
        for (int64_t b = 0; b < 2; ++b) block<1, 1>(pad, wp, s, a, b, m, l, 0, y);
    }
  }
}

template <int V, int P>
void image(const float* pad, const float* wp, const Shape& s, float* y) {
  for (int64_t co0 = 0; co0 < s.cout; co0 += 8 * V) {
    for (int64_t a = 0; a < 2; ++a) {
      for (int64_t m = 0; m < s.h; ++m) {
        for (int64_t b = 0; b < 2; ++b) {
          int64_t l = 0;
          for (; l + P <= s.w; l += P) block<V, P>(pad, wp, s, a, b, m, l, co0, y);
          for (; l < s.w; ++l) block<V, 1>(pad, wp, s, a, b, m, l, co0, y);
        }
      }
    }
  }
}

}  // namespace

// w (Cin, Cout, 4, 4) → wp[a][b][ty][tx][ci][co]: the weights of each phase's taps, output
// channels contiguous.
extern "C" void mawm_deconv_mid_pack(const float* w, float* wp, int64_t cin, int64_t cout) {
  for (int64_t a = 0; a < 2; ++a)
    for (int64_t b = 0; b < 2; ++b)
      for (int64_t ty = 0; ty < 2; ++ty)
        for (int64_t tx = 0; tx < 2; ++tx) {
          const int64_t ky = kTap[a][ty][0], kx = kTap[b][tx][0];
          float* dst = wp + (((a * 2 + b) * 2 + ty) * 2 + tx) * cin * cout;
          for (int64_t ci = 0; ci < cin; ++ci)
            for (int64_t co = 0; co < cout; ++co)
              dst[ci * cout + co] = w[((ci * cout + co) * 4 + ky) * 4 + kx];
        }
}

// Images [begin, end): x (N, H, W, Cin) channels-last, wp packed by mawm_deconv_mid_pack →
// y (N, 2H, 2W, Cout) channels-last. Cout must be a multiple of 8 (blocks of 16 where it divides).
extern "C" void mawm_deconv_mid_forward(const float* x, const float* wp, float* y, int64_t begin,
                                        int64_t end, int64_t cin, int64_t cout, int64_t h,
                                        int64_t w) {
  const Shape s{cin, cout, h, w, w + 2};
  std::vector<float> pad((h + 2) * (w + 2) * cin, 0.f);
  for (int64_t n = begin; n < end; ++n) {
    const float* xn = x + n * h * w * cin;
    for (int64_t i = 0; i < h; ++i)
      std::copy(xn + i * w * cin, xn + (i + 1) * w * cin, pad.data() + ((i + 1) * s.pw + 1) * cin);
    float* yn = y + n * 4 * h * w * cout;
    if (cout % 16 == 0) {
      image<2, 4>(pad.data(), wp, s, yn);
    } else if (cout == 8) {
      image8(pad.data(), wp, s, yn);
    } else {
      image<1, 8>(pad.data(), wp, s, yn);
    }
  }
}

#else

extern "C" void mawm_deconv_mid_pack(const float*, float*, int64_t, int64_t) {}
extern "C" void mawm_deconv_mid_forward(const float*, const float*, float*, int64_t, int64_t,
                                        int64_t, int64_t, int64_t, int64_t) {}

#endif
