// The arithmetic of deconv_out.cpp per image, compiled with AVX2 and FMA (called only where the
// CPU has both). Plain loops, vectorised by the compiler; rows of the input width are
// accumulated in local arrays, which for the 32-pixel rows of every preset (64×64 images) have a
// compile-time length and stay in vector registers.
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

// x (H, W, C) channels-last → C zero-padded planes.
void pad_planes(const float* x, const Shape& s, float* planes) {
  std::fill(planes, planes + s.cin * s.plane, 0.f);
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

// Output rows 2m + a of channel co, both column phases, interleaved into `out` (2W floats).
// kW is the input width when known at compile time (0: use s.w).
template <int64_t kW>
void forward_row(const float* planes, const float* wt, const Shape& s, int64_t co, int64_t a,
                 int64_t m, float bias, float* out) {
  constexpr int64_t kMax = kW > 0 ? kW : 1;
  const int64_t w = kW > 0 ? kW : s.w;
  float fixed0[kMax], fixed1[kMax];
  std::vector<float> dyn0, dyn1;
  float* acc0 = fixed0;
  float* acc1 = fixed1;
  if (kW == 0) {
    dyn0.resize(w);
    dyn1.resize(w);
    acc0 = dyn0.data();
    acc1 = dyn1.data();
  }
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

}  // namespace

// Images [begin, end): x (N, H, W, Cin) channels-last, wt (Cin, Cout, 4, 4), bias (Cout) →
// y (N, Cout, 2H, 2W).
extern "C" void mawm_deconv_out_forward(const float* x, const float* wt, const float* bias,
                                        float* y, int64_t begin, int64_t end, int64_t cin,
                                        int64_t cout, int64_t h, int64_t w) {
  const Shape s(cin, cout, h, w);
  std::vector<float> planes(cin * s.plane);
  for (int64_t n = begin; n < end; ++n) {
    pad_planes(x + n * h * w * cin, s, planes.data());
    float* yn = y + n * cout * 4 * h * w;
    for (int64_t co = 0; co < cout; ++co) {
      for (int64_t a = 0; a < 2; ++a) {
        for (int64_t m = 0; m < h; ++m) {
          float* out = yn + (co * 2 * h + 2 * m + a) * 2 * w;
          if (w == 32) {
            forward_row<32>(planes.data(), wt, s, co, a, m, bias[co], out);
          } else {
            forward_row<0>(planes.data(), wt, s, co, a, m, bias[co], out);
          }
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
  std::vector<float> planes(cin * s.plane), phases(cout * 4 * s.plane);
  double* dw = acc;
  double* db = acc + cin * cout * 16;
  for (int64_t n = begin; n < end; ++n) {
    pad_planes(x + n * h * w * cin, s, planes.data());
    const float* dyn = dy + n * cout * 4 * h * w;
    phase_planes(dyn, s, phases.data());
    for (int64_t co = 0; co < cout; ++co) {
      float sum = 0.f;
      const float* d = dyn + co * 4 * h * w;
#pragma omp simd reduction(+ : sum)
      for (int64_t p = 0; p < 4 * h * w; ++p) sum += d[p];
      db[co] += sum;
    }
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
