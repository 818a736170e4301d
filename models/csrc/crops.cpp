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
// latency per line (measured ~4x slower than touching first). So the source region is first read once with
// ordinary loads in ascending columns, 8 rows side by side (touch_rows: the bounding box of a rotated crop; only the
// rows of weight > 0 of an axis-aligned one), which the hardware prefetcher streams at bandwidth, and the bilinear
// pass then runs on cached data.
//
// Compute: once cached, the rotated crop was bound by its instruction count, not memory (measured here, Zen 4: the
// same loop with the pixel reads replaced by a constant took ~1/3 of the time, reads from a 4 KB window as long as
// from the frame). Masked dword gathers (4 per 8 pixels) and a scalar RGB interleave cost most of it; now each
// pixel's two neighbours in a source row come from one 8-byte scalar load, byte shuffles pick the channels, and
// permutes (AVX2: permute + blend; AVX-512: two-source permutes) interleave RGB into full-width stores. Gathers (dword
// or qword, AVX2 or AVX-512) were measured slower than the scalar loads. Rotated maps run 8 pixels at a time on AVX2
// + FMA (x86-64-v3), 16 at AVX-512 (v4), else one pixel at a time (the Python side uses OpenCV there: slower
// natively). An axis-aligned map that steps >= 2 source rows per output row (the letterbox; MediaPipe's of a 640x480
// frame samples every 5th pixel of every 5th row exactly) takes a separable path: per-column and per-row neighbour
// tables, a row of weight 0 never read, and a sample of exactly one pixel written from a 256-entry table of levels.
// The v3 and v4 paths give the same bits (the same operations per pixel); the one-pixel loop sums in another order.
//
// Arithmetic: coordinates per row in double, per pixel in float (error ~1e-5 px for frames up to a few thousand
// pixels); weights and the interpolation in float. Results do not depend on the batch (one frame per call).

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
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

// Every cache line of bytes [b0, b1) of the source rows row_of(0), ..., row_of(n - 1), read once with ordinary
// loads in ascending columns, 8 rows side by side: a cold frame streams in at bandwidth (the hardware prefetcher
// follows the runs, 8 in flight; one row at a time was measured ~1.4x slower on a 350-row box, ~2x on the letterbox's
// rows 5 apart) and the bilinear pass then finds it in cache. (Software prefetch instructions were measured here to
// be dropped under load: a cold crop cost the same with them as without; ordinary loads cannot be dropped.)
template <class RowOf>
void touch_rows(const CropArgs& a, int64_t n, RowOf row_of, int64_t b0, int64_t b1) {
  constexpr int kRows = 8;
  unsigned acc = 0;
  int64_t i = 0;
  for (; i + kRows <= n; i += kRows) {
    const uint8_t* rows[kRows];
    for (int k = 0; k < kRows; ++k) rows[k] = a.src + row_of(i + k) * a.row_stride;
    for (int64_t b = b0; b < b1; b += 64)
      for (int k = 0; k < kRows; ++k) acc += rows[k][b];
    for (int k = 0; k < kRows; ++k) acc += rows[k][b1 - 1];
  }
  for (; i < n; ++i) {
    const uint8_t* row = a.src + row_of(i) * a.row_stride;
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
  const int64_t r0 = inside(y0, a.h), r1 = inside(y1 + 1.0, a.h);
  touch_rows(a, r1 - r0 + 1, [r0](int64_t i) { return r0 + i; }, inside(x0, a.w) * 3, inside(x1 + 1.0, a.w) * 3 + 3);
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

// The 8 bytes of the frame at byte offset o (little endian), for 0 <= o <= bytes - 3: bytes past the frame's end
// are not read (0 there).
inline uint64_t load8(const uint8_t* src, int32_t o, int32_t bytes) {
  uint64_t v = 0;
  std::memcpy(&v, src + o, static_cast<size_t>(std::min(bytes - o, 8)));
  return v;
}

// 8 pixels' floats r, g, b interleaved into the 24 floats at o (RGB RGB ...): 3 permutes, 6 blends, 3 stores.
__attribute__((target("avx2,fma"))) inline void store_rgb8(float* o, __m256 r, __m256 g, __m256 b) {
  const __m256 rp = _mm256_permutevar8x32_ps(r, _mm256_setr_epi32(0, 3, 6, 1, 4, 7, 2, 5));
  const __m256 gp = _mm256_permutevar8x32_ps(g, _mm256_setr_epi32(5, 0, 3, 6, 1, 4, 7, 2));
  const __m256 bp = _mm256_permutevar8x32_ps(b, _mm256_setr_epi32(2, 5, 0, 3, 6, 1, 4, 7));
  _mm256_storeu_ps(o, _mm256_blend_ps(_mm256_blend_ps(rp, gp, 0x92), bp, 0x24));  // r0 g0 b0 r1 g1 b1 r2 g2
  _mm256_storeu_ps(o + 8, _mm256_blend_ps(_mm256_blend_ps(bp, rp, 0x92), gp, 0x24));  // b2 r3 g3 b3 r4 g4 b4 r5
  _mm256_storeu_ps(o + 16, _mm256_blend_ps(_mm256_blend_ps(gp, bp, 0x92), rp, 0x24));  // g5 b5 r6 g6 b6 r7 g7 b7
}

// One source row's neighbours of 8 pixels (byte offsets ``off`` of the left neighbours; ``same``: -1 where the
// right neighbour is the left one, the clamped border) as floats [left, right][b, g, r]. One 8-byte scalar load per
// pixel holds both neighbours (6 bytes; byte shuffles pick the channels); measured faster here than dword or qword
// gathers (AVX2 or AVX-512) by ~1.3x. Every byte read lies inside the frame (a load that would end past its last
// byte reads only the bytes up to it).
__attribute__((target("avx2,fma"))) inline void neighbours8(const uint8_t* src, __m256i off, int32_t bytes,
                                                            __m256i same, bool any_same, __m256 (&p)[2][3]) {
  const __m128i lo = _mm256_castsi256_si128(off), hi = _mm256_extracti128_si256(off, 1);
  const uint64_t o01 = static_cast<uint64_t>(_mm_cvtsi128_si64(lo));
  const uint64_t o23 = static_cast<uint64_t>(_mm_extract_epi64(lo, 1));
  const uint64_t o45 = static_cast<uint64_t>(_mm_cvtsi128_si64(hi));
  const uint64_t o67 = static_cast<uint64_t>(_mm_extract_epi64(hi, 1));
  const bool tail = !_mm256_testz_si256(_mm256_cmpgt_epi32(off, _mm256_set1_epi32(bytes - 8)), _mm256_set1_epi32(-1));
  auto at = [&](uint64_t pair, bool upper) {
    const int32_t o = static_cast<int32_t>(upper ? pair >> 32 : pair & 0xffffffffu);
    uint64_t v;
    if (__builtin_expect(tail, 0))
      v = load8(src, o, bytes);
    else
      std::memcpy(&v, src + o, 8);
    return static_cast<long long>(v);
  };
  // qa: pixels 0, 1 | 4, 5; qb: 2, 3 | 6, 7 (per 128-bit lane; the 64-bit unpacks below restore the order)
  const __m256i qa = _mm256_setr_epi64x(at(o01, false), at(o01, true), at(o45, false), at(o45, true));
  const __m256i qb = _mm256_setr_epi64x(at(o23, false), at(o23, true), at(o67, false), at(o67, true));
#pragma GCC unroll 3
  for (int k = 0; k < 3; ++k) {
    // per 128-bit lane, qwords q0, q1 -> dwords [q0 byte k, q1 byte k, q0 byte k + 3, q1 byte k + 3]
    const char z = -128, k0 = static_cast<char>(k), k1 = static_cast<char>(k + 8), k2 = static_cast<char>(k + 3),
               k3 = static_cast<char>(k + 11);
    const __m256i pick = _mm256_setr_epi8(k0, z, z, z, k1, z, z, z, k2, z, z, z, k3, z, z, z, k0, z, z, z, k1, z, z, z,
                                          k2, z, z, z, k3, z, z, z);
    const __m256i sa = _mm256_shuffle_epi8(qa, pick), sb = _mm256_shuffle_epi8(qb, pick);
    const __m256i left = _mm256_unpacklo_epi64(sa, sb);
    __m256i right = _mm256_unpackhi_epi64(sa, sb);
    if (any_same) right = _mm256_blendv_epi8(right, left, same);
    p[0][k] = _mm256_cvtepi32_ps(left);
    p[1][k] = _mm256_cvtepi32_ps(right);
  }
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

// Columns [c_begin, ow) of output row r of the general map, 8 pixels at a time (the rest one by one). Needs a
// frame of >= 4 bytes whose byte offsets fit in int32.
__attribute__((target("avx2,fma"))) void general_row_avx2(const CropArgs& a, int64_t r, int64_t c_begin) {
  const float xr = static_cast<float>(a.m[1] * static_cast<double>(r) + a.m[2]);
  const float yr = static_cast<float>(a.m[4] * static_cast<double>(r) + a.m[5]);
  const __m256 m0 = _mm256_set1_ps(static_cast<float>(a.m[0])), m3 = _mm256_set1_ps(static_cast<float>(a.m[3]));
  const __m256 scale = _mm256_set1_ps(a.scale), offset = _mm256_set1_ps(a.offset);
  const __m256i stride = _mm256_set1_epi32(static_cast<int32_t>(a.row_stride)), three = _mm256_set1_epi32(3);
  const int32_t bytes = static_cast<int32_t>((a.h - 1) * a.row_stride + a.w * 3);
  const __m256 iota = _mm256_setr_ps(0, 1, 2, 3, 4, 5, 6, 7);
  // locals: the stores to ``out`` could otherwise alias every field of ``a`` (reloaded after each store)
  const uint8_t* __restrict src = a.src;
  const int32_t w = static_cast<int32_t>(a.w), h = static_cast<int32_t>(a.h);
  const bool replicate = a.replicate, levels = a.round;
  const int64_t ow = a.ow;
  float* __restrict out = a.dst + r * a.ow * 3;
  int64_t c = c_begin;
  for (; c + 8 <= ow; c += 8) {
    const __m256 fc = _mm256_add_ps(_mm256_set1_ps(static_cast<float>(c)), iota);
    __m256i x0, x1, y0, y1;
    __m256 wx0, wx1, wy0, wy1;
    taps8(_mm256_fmadd_ps(fc, m0, _mm256_set1_ps(xr)), w, replicate, x0, x1, wx0, wx1);
    taps8(_mm256_fmadd_ps(fc, m3, _mm256_set1_ps(yr)), h, replicate, y0, y1, wy0, wy1);
    if (!levels) {  // scaled weights; rounded levels are scaled after the rounding
      wy0 = _mm256_mul_ps(wy0, scale);
      wy1 = _mm256_mul_ps(wy1, scale);
    }
    const __m256i col0 = _mm256_mullo_epi32(x0, three);
    const __m256 w00 = _mm256_mul_ps(wy0, wx0), w01 = _mm256_mul_ps(wy0, wx1);
    const __m256 w10 = _mm256_mul_ps(wy1, wx0), w11 = _mm256_mul_ps(wy1, wx1);
    const __m256i same = _mm256_cmpeq_epi32(x0, x1);  // x1 is x0 + 1 but where clamped to x0 (frame's side)
    const bool any_same = !_mm256_testz_si256(same, same);
    __m256 top[2][3], bottom[2][3];  // [left, right neighbour][b, g, r]
    neighbours8(src, _mm256_add_epi32(_mm256_mullo_epi32(y0, stride), col0), bytes, same, any_same, top);
    neighbours8(src, _mm256_add_epi32(_mm256_mullo_epi32(y1, stride), col0), bytes, same, any_same, bottom);
    const __m256* rounded = levels ? &scale : nullptr;
    store_rgb8(out + 3 * c, mix8(w00, w01, w10, w11, top[0][2], top[1][2], bottom[0][2], bottom[1][2], offset, rounded),
               mix8(w00, w01, w10, w11, top[0][1], top[1][1], bottom[0][1], bottom[1][1], offset, rounded),
               mix8(w00, w01, w10, w11, top[0][0], top[1][0], bottom[0][0], bottom[1][0], offset, rounded));
  }
  general_pixels(a, r, c);
}

// The general map at AVX-512 (the x86-64-v4 level), 16 pixels at a time: the operations per pixel of the AVX2 path
// (so the same bits), measured ~1.15x faster hot than 8 at a time here (Zen 4).
#define HMVFAS_V4 __attribute__((target("avx512f,avx512bw,avx512vl,avx512dq,avx2,fma")))

// taps8 for 16 coordinates.
HMVFAS_V4 inline void taps16(__m512 v, int32_t n, bool replicate, __m512i& i0, __m512i& i1, __m512& w0, __m512& w1) {
  v = _mm512_max_ps(v, _mm512_set1_ps(-1.0f));  // NaN -> -1 (max returns the second operand)
  v = _mm512_min_ps(v, _mm512_set1_ps(static_cast<float>(n)));
  const __m512i k1 = _mm512_cvttps_epi32(_mm512_add_ps(v, _mm512_set1_ps(1.0f)));
  const __m512i k0 = _mm512_sub_epi32(k1, _mm512_set1_epi32(1));
  w1 = _mm512_sub_ps(v, _mm512_cvtepi32_ps(k0));
  w0 = _mm512_sub_ps(_mm512_set1_ps(1.0f), w1);
  const __m512i last = _mm512_set1_epi32(n - 1);
  if (!replicate) {
    const __mmask16 in0 = _mm512_cmpge_epi32_mask(k0, _mm512_setzero_si512()) & _mm512_cmple_epi32_mask(k0, last);
    w0 = _mm512_maskz_mov_ps(in0, w0);
    w1 = _mm512_maskz_mov_ps(_mm512_cmple_epi32_mask(k1, last), w1);
  }
  i0 = _mm512_min_epi32(_mm512_max_epi32(k0, _mm512_setzero_si512()), last);
  i1 = _mm512_min_epi32(k1, last);
}

// mix8 for 16 pixels.
HMVFAS_V4 inline __m512 mix16(__m512 w00, __m512 w01, __m512 w10, __m512 w11, __m512 p00, __m512 p01, __m512 p10,
                              __m512 p11, __m512 offset, const __m512* scale) {
  const __m512 top = _mm512_fmadd_ps(w01, p01, _mm512_mul_ps(w00, p00));
  const __m512 bottom = _mm512_fmadd_ps(w11, p11, _mm512_mul_ps(w10, p10));
  const __m512 v = _mm512_add_ps(top, bottom);
  if (scale == nullptr) return _mm512_add_ps(v, offset);
  const __m512 level = _mm512_roundscale_ps(v, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  return _mm512_add_ps(_mm512_mul_ps(level, *scale), offset);
}

// 16 pixels' r, g, b interleaved into the 48 floats at o: per output vector, r and g paired, then b put in.
HMVFAS_V4 inline void store_rgb16(float* o, __m512 r, __m512 g, __m512 b) {
  // float 16 k + e is channel (16 k + e) % 3 of pixel (16 k + e) / 3; indices >= 16 pick the second operand
  alignas(64) static constexpr int32_t kRg[3][16] = {{0, 16, 0, 1, 17, 0, 2, 18, 0, 3, 19, 0, 4, 20, 0, 5},
                                                     {21, 0, 6, 22, 0, 7, 23, 0, 8, 24, 0, 9, 25, 0, 10, 26},
                                                     {0, 11, 27, 0, 12, 28, 0, 13, 29, 0, 14, 30, 0, 15, 31, 0}};
  alignas(64) static constexpr int32_t kB[3][16] = {{0, 1, 16, 3, 4, 17, 6, 7, 18, 9, 10, 19, 12, 13, 20, 15},
                                                    {0, 21, 2, 3, 22, 5, 6, 23, 8, 9, 24, 11, 12, 25, 14, 15},
                                                    {26, 1, 2, 27, 4, 5, 28, 7, 8, 29, 10, 11, 30, 13, 14, 31}};
#pragma GCC unroll 3
  for (int k = 0; k < 3; ++k) {
    const __m512 rg = _mm512_permutex2var_ps(r, _mm512_load_si512(kRg[k]), g);
    _mm512_storeu_ps(o + 16 * k, _mm512_permutex2var_ps(rg, _mm512_load_si512(kB[k]), b));
  }
}

// neighbours8 for 16 pixels (``same``: the lanes whose right neighbour is the left one).
HMVFAS_V4 inline void neighbours16(const uint8_t* src, __m512i off, int32_t bytes, __mmask16 same,
                                   __m512 (&p)[2][3]) {
  uint64_t pairs[8];  // the offsets out of the register (a store and reloads were measured slower)
  for (int j = 0; j < 4; ++j) {
    const __m128i q = j == 0 ? _mm512_castsi512_si128(off)
                      : j == 1 ? _mm512_extracti32x4_epi32(off, 1)
                      : j == 2 ? _mm512_extracti32x4_epi32(off, 2)
                               : _mm512_extracti32x4_epi32(off, 3);
    pairs[2 * j] = static_cast<uint64_t>(_mm_cvtsi128_si64(q));
    pairs[2 * j + 1] = static_cast<uint64_t>(_mm_extract_epi64(q, 1));
  }
  const bool tail = _mm512_cmpgt_epi32_mask(off, _mm512_set1_epi32(bytes - 8)) != 0;
  auto at = [&](int i) {
    const int32_t o = static_cast<int32_t>((i & 1) ? pairs[i >> 1] >> 32 : pairs[i >> 1] & 0xffffffffu);
    uint64_t v;
    if (__builtin_expect(tail, 0))
      v = load8(src, o, bytes);
    else
      std::memcpy(&v, src + o, 8);
    return static_cast<long long>(v);
  };
  // per 128-bit lane j: qa holds pixels 4 j, 4 j + 1, qb 4 j + 2, 4 j + 3 (the 64-bit unpacks restore the order)
  const __m512i qa = _mm512_setr_epi64(at(0), at(1), at(4), at(5), at(8), at(9), at(12), at(13));
  const __m512i qb = _mm512_setr_epi64(at(2), at(3), at(6), at(7), at(10), at(11), at(14), at(15));
#pragma GCC unroll 3
  for (int k = 0; k < 3; ++k) {
    const char z = -128, k0 = static_cast<char>(k), k1 = static_cast<char>(k + 8), k2 = static_cast<char>(k + 3),
               k3 = static_cast<char>(k + 11);
    const __m512i pick = _mm512_broadcast_i32x4(_mm_setr_epi8(k0, z, z, z, k1, z, z, z, k2, z, z, z, k3, z, z, z));
    const __m512i sa = _mm512_shuffle_epi8(qa, pick), sb = _mm512_shuffle_epi8(qb, pick);
    const __m512i left = _mm512_unpacklo_epi64(sa, sb);
    const __m512i right = _mm512_mask_blend_epi32(same, _mm512_unpackhi_epi64(sa, sb), left);
    p[0][k] = _mm512_cvtepi32_ps(left);
    p[1][k] = _mm512_cvtepi32_ps(right);
  }
}

// general_row_avx2 16 pixels at a time (the rest 8 at a time, then one by one).
HMVFAS_V4 void general_row_avx512(const CropArgs& a, int64_t r) {
  const float xr = static_cast<float>(a.m[1] * static_cast<double>(r) + a.m[2]);
  const float yr = static_cast<float>(a.m[4] * static_cast<double>(r) + a.m[5]);
  const __m512 m0 = _mm512_set1_ps(static_cast<float>(a.m[0])), m3 = _mm512_set1_ps(static_cast<float>(a.m[3]));
  const __m512 scale = _mm512_set1_ps(a.scale), offset = _mm512_set1_ps(a.offset);
  const __m512i stride = _mm512_set1_epi32(static_cast<int32_t>(a.row_stride)), three = _mm512_set1_epi32(3);
  const int32_t bytes = static_cast<int32_t>((a.h - 1) * a.row_stride + a.w * 3);
  const __m512 iota = _mm512_setr_ps(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
  // locals: the stores to ``out`` could otherwise alias every field of ``a`` (reloaded after each store)
  const uint8_t* __restrict src = a.src;
  const int32_t w = static_cast<int32_t>(a.w), h = static_cast<int32_t>(a.h);
  const bool replicate = a.replicate, levels = a.round;
  const int64_t ow = a.ow;
  float* __restrict out = a.dst + r * a.ow * 3;
  int64_t c = 0;
  for (; c + 16 <= ow; c += 16) {
    const __m512 fc = _mm512_add_ps(_mm512_set1_ps(static_cast<float>(c)), iota);
    __m512i x0, x1, y0, y1;
    __m512 wx0, wx1, wy0, wy1;
    taps16(_mm512_fmadd_ps(fc, m0, _mm512_set1_ps(xr)), w, replicate, x0, x1, wx0, wx1);
    taps16(_mm512_fmadd_ps(fc, m3, _mm512_set1_ps(yr)), h, replicate, y0, y1, wy0, wy1);
    if (!levels) {  // scaled weights; rounded levels are scaled after the rounding
      wy0 = _mm512_mul_ps(wy0, scale);
      wy1 = _mm512_mul_ps(wy1, scale);
    }
    const __m512i col0 = _mm512_mullo_epi32(x0, three);
    const __m512 w00 = _mm512_mul_ps(wy0, wx0), w01 = _mm512_mul_ps(wy0, wx1);
    const __m512 w10 = _mm512_mul_ps(wy1, wx0), w11 = _mm512_mul_ps(wy1, wx1);
    const __mmask16 same = _mm512_cmpeq_epi32_mask(x0, x1);
    __m512 top[2][3], bottom[2][3];
    neighbours16(src, _mm512_add_epi32(_mm512_mullo_epi32(y0, stride), col0), bytes, same, top);
    neighbours16(src, _mm512_add_epi32(_mm512_mullo_epi32(y1, stride), col0), bytes, same, bottom);
    const __m512* rounded = levels ? &scale : nullptr;
    store_rgb16(out + 3 * c,
                mix16(w00, w01, w10, w11, top[0][2], top[1][2], bottom[0][2], bottom[1][2], offset, rounded),
                mix16(w00, w01, w10, w11, top[0][1], top[1][1], bottom[0][1], bottom[1][1], offset, rounded),
                mix16(w00, w01, w10, w11, top[0][0], top[1][0], bottom[0][0], bottom[1][0], offset, rounded));
  }
  general_row_avx2(a, r, c);
}
#undef HMVFAS_V4
#endif

// The general (rotated) map, row by row, after touching its source region.
void crop_general(const CropArgs& a, bool avx2, bool avx512) {
  touch_source(a);
  for (int64_t r = 0; r < a.oh; ++r) {
#if defined(__x86_64__)
    if (avx512) {
      general_row_avx512(a, r);
      continue;
    }
    if (avx2) {
      general_row_avx2(a, r, 0);
      continue;
    }
#endif
    general_pixels(a, r, 0);
  }
}

// An axis-aligned map (m1 = m3 = 0): separable tables, rows of weight 0 never read. Where every column and a row
// sample exactly one pixel each (weights 1 and 0: MediaPipe's letterbox of a 640x480 frame, 5 px steps), the value
// is that pixel's level v (1 * (1 * v + 0 * v') is v exactly, and so is its rounding), written as the table entry
// v * scale + offset: the same operations, so the same bits as the bilinear loop, ~3x faster (measured here).
void crop_separable(const CropArgs& a) {
  std::vector<Taps> cols(static_cast<size_t>(a.ow));
  std::vector<int32_t> exact(static_cast<size_t>(a.ow));  // a column's byte offset when it samples one pixel, -1 none
  bool all_exact = a.scale > 0.0f;  // (a positive scale: no signed zeros to tell apart)
  int64_t lo = a.w, hi = -1;  // the source columns read (for the touch)
  for (int64_t c = 0; c < a.ow; ++c) {
    Taps t = taps_of(static_cast<float>(a.m[0] * static_cast<double>(c) + a.m[2]), a.w, a.replicate);
    if (t.w0 == 1.0f && t.w1 == 0.0f)
      exact[static_cast<size_t>(c)] = t.i0 * 3;
    else if (t.w0 == 0.0f && t.w1 == 0.0f)
      exact[static_cast<size_t>(c)] = -1;
    else
      all_exact = false;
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
  float level[256];  // v * scale + offset
  if (all_exact)
    for (int v = 0; v < 256; ++v) level[v] = static_cast<float>(v) * a.scale + a.offset;
  auto row_taps = [&](int64_t r) {
    Taps t = taps_of(static_cast<float>(a.m[4] * static_cast<double>(r) + a.m[5]), a.h, a.replicate);
    if (t.w1 == 0.0f) t.i1 = t.i0;
    if (t.w0 == 0.0f) t.i0 = t.i1;
    return t;
  };
  if (lo <= hi) {  // the rows of weight > 0, touched (touch_rows)
    std::vector<int32_t> rows;
    rows.reserve(static_cast<size_t>(2 * a.oh));
    for (int64_t r = 0; r < a.oh; ++r) {
      const Taps t = row_taps(r);
      if (t.w0 != 0.0f) rows.push_back(t.i0);
      if (t.w1 != 0.0f && t.i1 != t.i0) rows.push_back(t.i1);
    }
    touch_rows(a, static_cast<int64_t>(rows.size()), [&rows](int64_t i) { return rows[static_cast<size_t>(i)]; },
               lo * 3, hi * 3 + 3);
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
    if (all_exact && ty.w0 == 1.0f && ty.w1 == 0.0f) {  // one pixel per sample (above)
      for (int64_t c = 0; c < a.ow; ++c) {
        const int32_t o = exact[static_cast<size_t>(c)];
        float* px = out + 3 * c;
        if (o < 0) {  // a column outside the frame: weights 0, level 0
          px[0] = px[1] = px[2] = level[0];
          continue;
        }
        px[0] = level[r0[o + 2]];  // BGR -> RGB
        px[1] = level[r0[o + 1]];
        px[2] = level[r0[o]];
      }
      continue;
    }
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
    crop_general(a, avx2, avx2 && level == "x86-64-v4");
  return out;
}

}  // namespace hmvfas
