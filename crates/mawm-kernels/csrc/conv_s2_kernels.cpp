// The loops of conv_s2.cpp, compiled with AVX2 and FMA (called only where the CPU has both).
//
// A 4×4 convolution with stride 2 and padding 1, x (N, H, W, Cin) channels-last → y (N, H/2,
// W/2, Cout) channels-last:
//   y[n, oy, ox, co] = Σ_ky Σ_kx Σ_ci x[n, 2·oy − 1 + ky, 2·ox − 1 + kx, ci] · w[co, ci, ky, kx]
// with taps outside the map reading zero. The weight comes packed in blocks of 16 output
// channels (the last block 8 wide where Cout is 8 more than a multiple of 16), each block
// (ky, kx, ci, 16) so that a block's taps stream contiguously. A tile of 4 output pixels × one
// block stays in 8 (or 4) vector registers while the taps stream past. For each output row the
// four input rows it reads are copied once into a buffer with a zero column either side, so
// that (kx, ci) is one contiguous run of 4·Cin values for every pixel. Each output is summed by
// one thread in a fixed order (ky, then kx and ci), so the result does not depend on the number
// of threads.

#include <immintrin.h>

#include <algorithm>
#include <cstdint>
#include <vector>

namespace {

constexpr int64_t kPixels = 4;  // output pixels per tile (the output width is a multiple of 4)

// One tile: output pixels ox0 … ox0 + 3 of the row whose padded input rows are `rows[ky]`
// (null for a row outside the map), into the 8·V channels of one weight block `wb`.
template <int V>
void tile(const float* const rows[4], const float* wb, float* out, int64_t ox0, int64_t cin,
          int64_t cout) {
  constexpr int64_t kWidth = 8 * V;
  const int64_t run = 4 * cin;  // (kx, ci) taps of one kernel row
  __m256 acc[kPixels][V];
  for (int64_t p = 0; p < kPixels; ++p)
    for (int v = 0; v < V; ++v) acc[p][v] = _mm256_setzero_ps();
  for (int64_t ky = 0; ky < 4; ++ky) {
    if (rows[ky] == nullptr) continue;  // a row of zero taps
    // Padded column 2·ox is input column 2·ox − 1, the first tap of output pixel ox.
    const float* src[kPixels];
    for (int64_t p = 0; p < kPixels; ++p) src[p] = rows[ky] + 2 * (ox0 + p) * cin;
    const float* wk = wb + ky * run * kWidth;
    for (int64_t j = 0; j < run; ++j) {
      __m256 wv[V];
      for (int v = 0; v < V; ++v) wv[v] = _mm256_loadu_ps(wk + j * kWidth + 8 * v);
      for (int64_t p = 0; p < kPixels; ++p) {
        const __m256 b = _mm256_broadcast_ss(src[p] + j);
        for (int v = 0; v < V; ++v) acc[p][v] = _mm256_fmadd_ps(b, wv[v], acc[p][v]);
      }
    }
  }
  for (int64_t p = 0; p < kPixels; ++p)
    for (int v = 0; v < V; ++v) _mm256_storeu_ps(out + p * cout + 8 * v, acc[p][v]);
}

}  // namespace

// Output rows [begin, end) of the N · H/2 rows (row r is image r / (H/2), output row r % (H/2)).
// Needs Cout a multiple of 8 and W/2 a multiple of 4 (conv_s2.cpp checks).
extern "C" void mawm_conv_s2_forward(const float* x, const float* wp, float* y, int64_t begin,
                                     int64_t end, int64_t cin, int64_t cout, int64_t h,
                                     int64_t w) {
  const int64_t oh = h / 2, ow = w / 2, padded = (w + 2) * cin;
  std::vector<float> buf(static_cast<size_t>(4 * padded), 0.f);
  for (int64_t r = begin; r < end; ++r) {
    const int64_t n = r / oh, oy = r % oh;
    const float* rows[4];
    for (int64_t ky = 0; ky < 4; ++ky) {
      const int64_t iy = 2 * oy - 1 + ky;
      if (iy < 0 || iy >= h) {
        rows[ky] = nullptr;
        continue;
      }
      // Columns 1 … W of the buffer row; columns 0 and W + 1 stay zero.
      const float* src = x + (n * h + iy) * w * cin;
      std::copy(src, src + w * cin, buf.data() + ky * padded + cin);
      rows[ky] = buf.data() + ky * padded;
    }
    float* out_row = y + r * ow * cout;
    for (int64_t ox0 = 0; ox0 < ow; ox0 += kPixels) {
      int64_t co0 = 0;
      for (; co0 + 16 <= cout; co0 += 16)
        tile<2>(rows, wp + co0 * cin * 16, out_row + ox0 * cout + co0, ox0, cin, cout);
      if (co0 < cout)
        tile<1>(rows, wp + co0 * cin * 16, out_row + ox0 * cout + co0, ox0, cin, cout);
    }
  }
}
