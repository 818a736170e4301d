// hmvfas::affine_crop - a network input straight from the uint8 BGR frame: the frame resampled (bilinear) through
// an affine map and written as float32 RGB ``value * scale + offset`` into the caller's (Ho, Wo, 3) buffer (the
// NHWC memory the native mesh and detector read without a copy). One pass replaces cv2.warpAffine + cvtColor + the
// float scaling (models/crops.py): the mesh's rotated 192x192 ROI (scale 1/255, border replicated) and the
// detector's 128x128 letterbox (scale 2/255, offset -1, zero border).
//
// Sampling: output pixel (row r, column c) samples the frame at x = m0 c + m1 r + m2, y = m3 c + m4 r + m5 in
// pixel-index coordinates (pixel centres at integers; cv2.WARP_INVERSE_MAP's convention), bilinear between the
// four neighbours floor(x), floor(x) + 1 (and y). Border: ``replicate`` clamps each neighbour's index into the frame
// (cv2.BORDER_REPLICATE); otherwise a neighbour outside the frame is 0 (cv2.BORDER_CONSTANT, value 0). x, y are
// clamped to [-1, W] x [-1, H] before the floor (a NaN coordinate becomes -1), so any finite or non-finite map
// gives defined values and every read stays inside the frame; the Python side refuses a non-finite map anyway.
//
// Memory: a cold 640x480 frame comes from DRAM, and a bilinear pass that meets it line by line waits one miss
// latency per line. So the source region is first read once with ordinary loads in ascending rows and columns
// (touch_rows: the bounding box of a rotated crop; only the rows of weight > 0 of an axis-aligned one), which the
// hardware prefetcher streams at bandwidth, and the bilinear pass then runs on cached data. Rotated maps run 8
// pixels at a time on AVX2 + FMA (the x86-64-v3 and v4 levels; masked dword gathers, a neighbour of weight 0 is not
// read), else one pixel at a time. An axis-aligned map that steps >= 2 source rows per output row (the letterbox;
// MediaPipe's of a 640x480 frame samples every 5th pixel of every 5th row exactly) takes a separable path: per-column
// and per-row neighbour tables, a row of weight 0 never read.
//
// Arithmetic: coordinates per row in double, per pixel in float (error ~1e-5 px for frames up to a few thousand
// pixels); weights and the interpolation in float. Results do not depend on the batch (one frame per call).

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "ops.h"

// No contraction of a * b + c into one fused multiply-add (GCC's vector intrinsics are plain vector operators to
// it): the scaled levels must round as numpy's separate multiply and add do (the cv2 path's values, bit for bit).
// The fused multiply-adds wanted are written as _mm256_fmadd_ps.
#pragma GCC optimize("fp-contract=off")

#if defined(__x86_64__)
#include <immintrin.h>
#endif

namespace hmvfas {
namespace {

struct CropArgs {
  const uint8_t* src;
  int64_t h, w, row_stride;  // frame rows, columns, bytes between rows (pixels 3 bytes apart, channels 1)
  float* dst;
  int64_t oh, ow;  // output rows, columns (rows ow * 3 floats apart)
  double m[6];
  float scale, offset;
  bool replicate;
  bool round;  // the interpolated value rounded to an integer level (a uint8 crop, as cv2's) before the scaling
};

// v to the nearest integer, ties to even (cvRound's rounding), for 0 <= v < 2^22: the float adder rounds it.
inline float round_level(float v) {
  constexpr float kMagic = 12582912.0f;  // 1.5 * 2^23
  volatile float t = v + kMagic;  // volatile: no algebraic folding of (v + M) - M
  return t - kMagic;
}

// One axis's neighbours of coordinate v in [0, n): indices i0, i1 (inside the frame) and weights w0, w1.
struct Taps {
  int32_t i0, i1;
  float w0, w1;
};

inline Taps taps_of(float v, int64_t n, bool replicate) {
  const float hi = static_cast<float>(n);
  v = v > -1.0f ? v : -1.0f;  // NaN -> -1
  v = v < hi ? v : hi;
  const int32_t k1 = static_cast<int32_t>(v + 1.0f);  // floor(v) + 1: v + 1 >= 0 truncates to its floor
  const int32_t k0 = k1 - 1;
  float w1 = v - static_cast<float>(k0);
  float w0 = 1.0f - w1;
  const int32_t last = static_cast<int32_t>(n - 1);
  if (!replicate) {
    if (k0 < 0 || k0 > last) w0 = 0.0f;
    if (k1 > last) w1 = 0.0f;
  }
  return {std::min(std::max(k0, 0), last), std::min(k1, last), w0, w1};
}

// Every cache line of source rows [r0, r1], bytes [b0, b1) of each, read once with ordinary loads, in ascending
// order: a cold frame streams in at bandwidth (the hardware prefetcher follows the runs) and the bilinear pass then
// finds it in cache. (Software prefetch instructions were measured here to be dropped under load: a cold crop cost
// the same with them as without; ordinary loads cannot be dropped.)
void touch_rows(const CropArgs& a, int64_t r0, int64_t r1, int64_t b0, int64_t b1) {
  unsigned acc = 0;
  for (int64_t r = r0; r <= r1; ++r) {
    const uint8_t* row = a.src + r * a.row_stride;
    for (int64_t b = b0; b < b1; b += 64) acc += row[b];
    acc += row[b1 - 1];
  }
  asm volatile("" : : "r"(acc));  // keeps the loads (no store: safe from any thread)
}

// The bounding box of the source pixels the general map reads (its four output corners), touched.
void touch_source(const CropArgs& a) {
  double x0 = HUGE_VAL, x1 = -HUGE_VAL, y0 = HUGE_VAL, y1 = -HUGE_VAL;
  for (const double r : {0.0, static_cast<double>(a.oh - 1)})
    for (const double c : {0.0, static_cast<double>(a.ow - 1)}) {
      const double x = a.m[0] * c + a.m[1] * r + a.m[2], y = a.m[3] * c + a.m[4] * r + a.m[5];
      x0 = std::min(x0, x), x1 = std::max(x1, x), y0 = std::min(y0, y), y1 = std::max(y1, y);
    }
  if (!(x0 <= x1 && y0 <= y1) || !std::isfinite(x1 - x0) || !std::isfinite(y1 - y0)) return;  // nothing sane
  const auto inside = [](double v, int64_t n) {
    return static_cast<int64_t>(std::clamp(std::floor(v), 0.0, static_cast<double>(n - 1)));
  };
  touch_rows(a, inside(y0, a.h), inside(y1 + 1.0, a.h), inside(x0, a.w) * 3, inside(x1 + 1.0, a.w) * 3 + 3);
}

// Columns [c_begin, ow) of output row r of the general map, one pixel at a time.
void general_pixels(const CropArgs& a, int64_t r, int64_t c_begin) {
  // locals: the stores to ``out`` could otherwise alias every field of ``a`` (reloaded after each store)
  const float m0 = static_cast<float>(a.m[0]);
  const float m3 = static_cast<float>(a.m[3]);
  const float xr = static_cast<float>(a.m[1] * static_cast<double>(r) + a.m[2]);
  const float yr = static_cast<float>(a.m[4] * static_cast<double>(r) + a.m[5]);
  const uint8_t* __restrict src = a.src;
  const int64_t w = a.w, h = a.h, rs = a.row_stride, ow = a.ow;
  const float scale = a.scale, offset = a.offset;
  const bool replicate = a.replicate, round = a.round;
  float* __restrict out = a.dst + r * ow * 3;
  for (int64_t c = c_begin; c < ow; ++c) {
    const float fc = static_cast<float>(c);
    const Taps tx = taps_of(fc * m0 + xr, w, replicate);
    const Taps ty = taps_of(fc * m3 + yr, h, replicate);
    const uint8_t* r0 = src + ty.i0 * rs;
    const uint8_t* r1 = src + ty.i1 * rs;
    const uint8_t* p00 = r0 + tx.i0 * 3;
    const uint8_t* p01 = r0 + tx.i1 * 3;
    const uint8_t* p10 = r1 + tx.i0 * 3;
    const uint8_t* p11 = r1 + tx.i1 * 3;
    const float ws = round ? 1.0f : scale;  // rounded levels are scaled after the rounding
    const float w00 = ty.w0 * tx.w0 * ws, w01 = ty.w0 * tx.w1 * ws;
    const float w10 = ty.w1 * tx.w0 * ws, w11 = ty.w1 * tx.w1 * ws;
    float v[3];
    for (int k = 0; k < 3; ++k) {
      v[k] = w00 * static_cast<float>(p00[k]) + w01 * static_cast<float>(p01[k]) + w10 * static_cast<float>(p10[k]) +
             w11 * static_cast<float>(p11[k]);
      v[k] = (round ? round_level(v[k]) * scale : v[k]) + offset;
    }
    out[3 * c] = v[2];  // BGR -> RGB
    out[3 * c + 1] = v[1];
    out[3 * c + 2] = v[0];
  }
}

#if defined(__x86_64__)
// One axis's taps of 8 coordinates (as taps_of): indices (clamped into the frame) and weights (0 for a neighbour
// outside the frame unless ``replicate``).
__attribute__((target("avx2,fma"))) inline void taps8(__m256 v, int32_t n, bool replicate, __m256i& i0, __m256i& i1,
                                                      __m256& w0, __m256& w1) {
  v = _mm256_max_ps(v, _mm256_set1_ps(-1.0f));  // NaN -> -1 (max returns the second operand)
  v = _mm256_min_ps(v, _mm256_set1_ps(static_cast<float>(n)));
  const __m256i k1 = _mm256_cvttps_epi32(_mm256_add_ps(v, _mm256_set1_ps(1.0f)));
  const __m256i k0 = _mm256_sub_epi32(k1, _mm256_set1_epi32(1));
  w1 = _mm256_sub_ps(v, _mm256_cvtepi32_ps(k0));
  w0 = _mm256_sub_ps(_mm256_set1_ps(1.0f), w1);
  const __m256i last = _mm256_set1_epi32(n - 1);
  if (!replicate) {
    const __m256i in0 = _mm256_andnot_si256(_mm256_or_si256(_mm256_cmpgt_epi32(_mm256_setzero_si256(), k0),
                                                            _mm256_cmpgt_epi32(k0, last)),
                                            _mm256_set1_epi32(-1));
    const __m256i in1 = _mm256_andnot_si256(_mm256_cmpgt_epi32(k1, last), _mm256_set1_epi32(-1));
    w0 = _mm256_and_ps(w0, _mm256_castsi256_ps(in0));
    w1 = _mm256_and_ps(w1, _mm256_castsi256_ps(in1));
  }
  i0 = _mm256_min_epi32(_mm256_max_epi32(k0, _mm256_setzero_si256()), last);
  i1 = _mm256_min_epi32(k1, last);
}

// The 3 bytes of the pixels at byte offsets ``off`` as floats b, g, r where ``weight`` is not 0 (0 elsewhere: a
// neighbour of weight 0 is not read). Dword gathers; the one dword that would end past the frame's last byte is
// read one byte earlier and shifted.
__attribute__((target("avx2,fma"))) inline void pixels8(const uint8_t* src, __m256i off, int32_t limit, __m256 weight,
                                                        __m256& b, __m256& g, __m256& r) {
  const __m256i late = _mm256_cmpgt_epi32(off, _mm256_set1_epi32(limit));  // -1 where off > limit
  const __m256i at = _mm256_add_epi32(off, late);
  const __m256i shift = _mm256_and_si256(late, _mm256_set1_epi32(8));
  const __m256i read = _mm256_castps_si256(_mm256_cmp_ps(weight, _mm256_setzero_ps(), _CMP_NEQ_OQ));
  const __m256i word =
      _mm256_mask_i32gather_epi32(_mm256_setzero_si256(), reinterpret_cast<const int*>(src), at, read, 1);
  const __m256i v = _mm256_srlv_epi32(word, shift);
  const __m256i byte = _mm256_set1_epi32(0xff);
  b = _mm256_cvtepi32_ps(_mm256_and_si256(v, byte));
  g = _mm256_cvtepi32_ps(_mm256_and_si256(_mm256_srli_epi32(v, 8), byte));
  r = _mm256_cvtepi32_ps(_mm256_and_si256(_mm256_srli_epi32(v, 16), byte));
}

// v = w00 p00 + w01 p01 + w10 p10 + w11 p11; v + offset, or with ``scale``: round(v) * scale + offset
__attribute__((target("avx2,fma"))) inline __m256 mix8(__m256 w00, __m256 w01, __m256 w10, __m256 w11, __m256 p00,
                                                      __m256 p01, __m256 p10, __m256 p11, __m256 offset,
                                                      const __m256* scale) {
  const __m256 top = _mm256_fmadd_ps(w01, p01, _mm256_mul_ps(w00, p00));
  const __m256 bottom = _mm256_fmadd_ps(w11, p11, _mm256_mul_ps(w10, p10));
  const __m256 v = _mm256_add_ps(top, bottom);
  if (scale == nullptr) return _mm256_add_ps(v, offset);
  return _mm256_add_ps(_mm256_mul_ps(_mm256_round_ps(v, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC), *scale), offset);
}

// Output row r of the general map, 8 pixels at a time (the rest one by one). Needs a frame of >= 4 bytes whose
// byte offsets fit in int32.
__attribute__((target("avx2,fma"))) void general_row_avx2(const CropArgs& a, int64_t r) {
  const float xr = static_cast<float>(a.m[1] * static_cast<double>(r) + a.m[2]);
  const float yr = static_cast<float>(a.m[4] * static_cast<double>(r) + a.m[5]);
  const __m256 m0 = _mm256_set1_ps(static_cast<float>(a.m[0])), m3 = _mm256_set1_ps(static_cast<float>(a.m[3]));
  const __m256 scale = _mm256_set1_ps(a.scale), offset = _mm256_set1_ps(a.offset);
  const __m256i stride = _mm256_set1_epi32(static_cast<int32_t>(a.row_stride)), three = _mm256_set1_epi32(3);
  const int32_t limit = static_cast<int32_t>((a.h - 1) * a.row_stride + a.w * 3 - 4);
  const __m256 iota = _mm256_setr_ps(0, 1, 2, 3, 4, 5, 6, 7);
  float* out = a.dst + r * a.ow * 3;
  int64_t c = 0;
  for (; c + 8 <= a.ow; c += 8) {
    const __m256 fc = _mm256_add_ps(_mm256_set1_ps(static_cast<float>(c)), iota);
    __m256i x0, x1, y0, y1;
    __m256 wx0, wx1, wy0, wy1;
    taps8(_mm256_fmadd_ps(fc, m0, _mm256_set1_ps(xr)), static_cast<int32_t>(a.w), a.replicate, x0, x1, wx0, wx1);
    taps8(_mm256_fmadd_ps(fc, m3, _mm256_set1_ps(yr)), static_cast<int32_t>(a.h), a.replicate, y0, y1, wy0, wy1);
    if (!a.round) {  // scaled weights; rounded levels are scaled after the rounding
      wy0 = _mm256_mul_ps(wy0, scale);
      wy1 = _mm256_mul_ps(wy1, scale);
    }
    const __m256i row0 = _mm256_mullo_epi32(y0, stride), row1 = _mm256_mullo_epi32(y1, stride);
    const __m256i col0 = _mm256_mullo_epi32(x0, three), col1 = _mm256_mullo_epi32(x1, three);
    const __m256 w00 = _mm256_mul_ps(wy0, wx0), w01 = _mm256_mul_ps(wy0, wx1);
    const __m256 w10 = _mm256_mul_ps(wy1, wx0), w11 = _mm256_mul_ps(wy1, wx1);
    __m256 b00, g00, r00, b01, g01, r01, b10, g10, r10, b11, g11, r11;
    pixels8(a.src, _mm256_add_epi32(row0, col0), limit, w00, b00, g00, r00);
    pixels8(a.src, _mm256_add_epi32(row0, col1), limit, w01, b01, g01, r01);
    pixels8(a.src, _mm256_add_epi32(row1, col0), limit, w10, b10, g10, r10);
    pixels8(a.src, _mm256_add_epi32(row1, col1), limit, w11, b11, g11, r11);
    const __m256* rounded = a.round ? &scale : nullptr;
    alignas(32) float rgb[3][8];
    _mm256_store_ps(rgb[0], mix8(w00, w01, w10, w11, r00, r01, r10, r11, offset, rounded));
    _mm256_store_ps(rgb[1], mix8(w00, w01, w10, w11, g00, g01, g10, g11, offset, rounded));
    _mm256_store_ps(rgb[2], mix8(w00, w01, w10, w11, b00, b01, b10, b11, offset, rounded));
    float* o = out + 3 * c;
    for (int k = 0; k < 8; ++k) {
      o[3 * k] = rgb[0][k];
      o[3 * k + 1] = rgb[1][k];
      o[3 * k + 2] = rgb[2][k];
    }
  }
  general_pixels(a, r, c);
}
#endif

// The general (rotated) map, row by row, after touching its source region.
void crop_general(const CropArgs& a, bool avx2) {
  touch_source(a);
  for (int64_t r = 0; r < a.oh; ++r) {
#if defined(__x86_64__)
    if (avx2) {
      general_row_avx2(a, r);
      continue;
    }
#endif
    general_pixels(a, r, 0);
  }
}

// An axis-aligned map (m1 = m3 = 0): separable tables, rows of weight 0 never read.
void crop_separable(const CropArgs& a) {
  std::vector<Taps> cols(static_cast<size_t>(a.ow));
  int64_t lo = a.w, hi = -1;  // the source columns read (for the touch)
  for (int64_t c = 0; c < a.ow; ++c) {
    Taps t = taps_of(static_cast<float>(a.m[0] * static_cast<double>(c) + a.m[2]), a.w, a.replicate);
    if (!a.round) {  // scaled weights; rounded levels are scaled after the rounding
      t.w0 *= a.scale;
      t.w1 *= a.scale;
    }
    if (t.w1 == 0.0f) t.i1 = t.i0;  // not read (same pixel)
    if (t.w0 == 0.0f) t.i0 = t.i1;
    cols[static_cast<size_t>(c)] = t;
    if (t.w0 != 0.0f || t.w1 != 0.0f) {
      lo = std::min<int64_t>(lo, t.i0);
      hi = std::max<int64_t>(hi, t.i1);
    }
  }
  auto row_taps = [&](int64_t r) {
    Taps t = taps_of(static_cast<float>(a.m[4] * static_cast<double>(r) + a.m[5]), a.h, a.replicate);
    if (t.w1 == 0.0f) t.i1 = t.i0;
    if (t.w0 == 0.0f) t.i0 = t.i1;
    return t;
  };
  for (int64_t r = 0; r < a.oh && lo <= hi; ++r) {  // the rows of weight > 0, touched (touch_rows)
    const Taps t = row_taps(r);
    if (t.w0 != 0.0f) touch_rows(a, t.i0, t.i0, lo * 3, hi * 3 + 3);
    if (t.w1 != 0.0f && t.i1 != t.i0) touch_rows(a, t.i1, t.i1, lo * 3, hi * 3 + 3);
  }
  for (int64_t r = 0; r < a.oh; ++r) {
    const Taps ty = row_taps(r);
    float* out = a.dst + r * a.ow * 3;
    if ((ty.w0 == 0.0f && ty.w1 == 0.0f) || hi < lo) {
      std::fill(out, out + a.ow * 3, a.offset);  // wholly outside the frame (zero border)
      continue;
    }
    const uint8_t* r0 = a.src + ty.i0 * a.row_stride;
    const uint8_t* r1 = a.src + ty.i1 * a.row_stride;
    if (ty.i0 == ty.i1) {  // one source row (the other's weight is 0, or both clamp to one row)
      const float wy = ty.w0 + ty.w1;
      for (int64_t c = 0; c < a.ow; ++c) {
        const Taps& tx = cols[static_cast<size_t>(c)];
        const uint8_t* p0 = r0 + tx.i0 * 3;
        const uint8_t* p1 = r0 + tx.i1 * 3;
        for (int k = 0; k < 3; ++k) {
          const float v = wy * (tx.w0 * static_cast<float>(p0[k]) + tx.w1 * static_cast<float>(p1[k]));
          out[3 * c + 2 - k] = (a.round ? round_level(v) * a.scale : v) + a.offset;
        }
      }
      continue;
    }
    for (int64_t c = 0; c < a.ow; ++c) {
      const Taps& tx = cols[static_cast<size_t>(c)];
      const uint8_t* p00 = r0 + tx.i0 * 3;
      const uint8_t* p01 = r0 + tx.i1 * 3;
      const uint8_t* p10 = r1 + tx.i0 * 3;
      const uint8_t* p11 = r1 + tx.i1 * 3;
      for (int k = 0; k < 3; ++k) {
        const float top = tx.w0 * static_cast<float>(p00[k]) + tx.w1 * static_cast<float>(p01[k]);
        const float bottom = tx.w0 * static_cast<float>(p10[k]) + tx.w1 * static_cast<float>(p11[k]);
        const float v = ty.w0 * top + ty.w1 * bottom;
        out[3 * c + 2 - k] = (a.round ? round_level(v) * a.scale : v) + a.offset;
      }
    }
  }
}

}  // namespace

at::Tensor& op_affine_crop(const at::Tensor& frame, at::Tensor& out, at::ArrayRef<double> matrix, double scale,
                           double offset, bool replicate, bool round) {
  TORCH_CHECK(frame.device().is_cpu() && frame.scalar_type() == at::kByte && frame.dim() == 3 && frame.size(2) == 3 &&
                  frame.size(0) >= 1 && frame.size(1) >= 1,
              "hmvfas::affine_crop: frame must be uint8 CPU (H, W, 3) with H, W >= 1");
  TORCH_CHECK(frame.size(0) < (1 << 24) && frame.size(1) < (1 << 24),
              "hmvfas::affine_crop: frame sides must be below 2^24 pixels");
  TORCH_CHECK(frame.stride(2) == 1 && frame.stride(1) == 3 && (frame.size(0) == 1 || frame.stride(0) >= 3 * frame.size(1)),
              "hmvfas::affine_crop: frame pixels must be 3 contiguous bytes in rows of ascending addresses");
  TORCH_CHECK(out.device().is_cpu() && out.scalar_type() == at::kFloat && out.dim() == 3 && out.size(2) == 3 &&
                  out.is_contiguous(),
              "hmvfas::affine_crop: out must be a contiguous float32 CPU (Ho, Wo, 3) tensor");
  TORCH_CHECK(matrix.size() == 6, "hmvfas::affine_crop: matrix must be the 6 values of a 2x3 affine map");
  CropArgs a{};
  a.src = frame.data_ptr<uint8_t>();
  a.h = frame.size(0);
  a.w = frame.size(1);
  a.row_stride = frame.stride(0);
  a.dst = out.data_ptr<float>();
  a.oh = out.size(0);
  a.ow = out.size(1);
  std::copy(matrix.begin(), matrix.end(), a.m);
  a.scale = static_cast<float>(scale);
  a.offset = static_cast<float>(offset);
  a.replicate = replicate;
  a.round = round;
  if (a.oh == 0 || a.ow == 0) return out;
  const int64_t bytes = (a.h - 1) * a.row_stride + a.w * 3;
  const std::string level = op_select_isa("");  // the vector path on the levels that have AVX2 + FMA
  const bool avx2 = (level == "x86-64-v3" || level == "x86-64-v4") && bytes >= 4 && bytes < (int64_t{1} << 31);
  if (a.m[1] == 0.0 && a.m[3] == 0.0 && (!avx2 || std::abs(a.m[4]) >= 2.0))
    crop_separable(a);
  else
    crop_general(a, avx2);
  return out;
}

}  // namespace hmvfas
