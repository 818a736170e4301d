// The kernels' loops, compiled once per instruction-set level (see kernels.h). The including file defines
// HV_WIDTH (floats per vector), HV_DW_CHUNK (vectors of channels a depthwise position sums at once, three
// chains each), HV_DW_POS (interior depthwise positions summed at once, sharing each tap vector), HV_DW_ACC
// (accumulator vectors of such a group), HV_PW_ACC (accumulator vectors of a 1x1 register block), HV_PW_GMAX
// (positions per block at most), HV_LEVEL (the level's name) and HV_TABLE (the table's function name), then sets
// its target.
// Everything here has internal linkage, and nothing from a header is instantiated here (no std templates).

#define HV_SIMD_WIDTH HV_WIDTH
#include "simd.h"

namespace {

inline vf prelu(vf v, vf a) { return v > zero_v() ? v : v * a; }
inline float prelu1(float v, float a) { return v > 0.0f ? v : v * a; }
inline int64_t imax(int64_t a, int64_t b) { return a > b ? a : b; }

// ---- 3x3 depthwise on NHWC rows

// Output position = bias + sum over the k taps of src[t] * wt[t] (c contiguous floats each).
inline void sum_taps(float* yo, const float* const* src, const float* const* wt, int k, const float* b, int64_t c) {
  int64_t ch = 0;
  for (; ch + W <= c; ch += W) {
    vf acc = ld(b + ch);
    for (int t = 0; t < k; ++t) acc += ld(src[t] + ch) * ld(wt[t] + ch);
    st(yo + ch, acc);
  }
  for (; ch < c; ++ch) {
    float acc = b[ch];
    for (int t = 0; t < k; ++t) acc += src[t][ch] * wt[t][ch];
    yo[ch] = acc;
  }
}

// An interior position (all 9 taps inside) with C (a multiple of W) channels known at compile time.
template <int C>
inline void interior(float* yo, const float* base, const int64_t* offset, const float* w, const float* b) {
  for (int ch = 0; ch < C; ch += W) {
    vf acc = ld(b + ch);
#pragma GCC unroll 9
    for (int t = 0; t < 9; ++t) acc += ld(base + offset[t] + ch) * ld(w + t * C + ch);
    st(yo + ch, acc);
  }
}

void depthwise_rows(const hmvfas::DepthwiseArgs& a, int64_t begin, int64_t end) {
  const int64_t c = a.c, size = a.size, stride = a.stride, pad_before = a.pad_before, out_size = a.out_size;
  int64_t offset[9];
  for (int ki = 0; ki < 3; ++ki) {
    for (int kj = 0; kj < 3; ++kj) offset[3 * ki + kj] = (ki * size + kj) * c;
  }
  const bool fixed_c = (c == 16 || c == 32 || c == 64 || c == 128) && c % W == 0;
  for (int64_t task = begin; task < end; ++task) {
    const int64_t bi = task / out_size;
    const int64_t oi = task % out_size;
    const float* xb = a.x + bi * size * size * c;
    float* yrow = a.y + (bi * out_size + oi) * out_size * c;
    const int64_t i0 = oi * stride - pad_before;
    const bool rows_inside = i0 >= 0 && i0 + 2 < size;
    for (int64_t oj = 0; oj < out_size; ++oj) {
      const int64_t j0 = oj * stride - pad_before;
      float* yo = yrow + oj * c;
      if (fixed_c && rows_inside && j0 >= 0 && j0 + 2 < size) {
        const float* base = xb + (i0 * size + j0) * c;
        switch (c) {
          case 16: interior<16>(yo, base, offset, a.taps, a.bias); break;
          case 32: interior<32>(yo, base, offset, a.taps, a.bias); break;
          case 64: interior<64>(yo, base, offset, a.taps, a.bias); break;
          default: interior<128>(yo, base, offset, a.taps, a.bias); break;
        }
        continue;
      }
      const float* src[9];
      const float* wt[9];
      int k = 0;
      for (int ki = 0; ki < 3; ++ki) {
        const int64_t i = i0 + ki;
        if (i < 0 || i >= size) continue;
        for (int kj = 0; kj < 3; ++kj) {
          const int64_t j = j0 + kj;
          if (j < 0 || j >= size) continue;
          src[k] = xb + (i * size + j) * c;
          wt[k] = a.taps + (3 * ki + kj) * c;
          ++k;
        }
      }
      sum_taps(yo, src, wt, k, a.bias, c);
    }
  }
}

// ---- bias + PReLU in place

void bias_act_rows(float* x, const float* b, const float* slope, int64_t c, int64_t begin, int64_t end) {
  for (int64_t r = begin; r < end; ++r) {
    float* row = x + r * c;
    int64_t ch = 0;
    for (; ch + W <= c; ch += W) st(row + ch, prelu(ld(row + ch) + ld(b + ch), ld(slope + ch)));
    for (; ch < c; ++ch) row[ch] = prelu1(row[ch] + b[ch], slope[ch]);
  }
}

// ---- a BlazeBlock fused per output row: the row's depthwise sums into ``drow`` (L1), then the 1x1 product,
// skip (max-pool on stride 2), bias and PReLU in registers, blocks of G positions x OB output vectors (each
// weight vector loaded once per block), one write per output position.

// Positions oj .. oj + G - 1 counted from the start of output row oi (they may run on into the next rows of a
// row group: the rows of a sample are contiguous in ``yrow`` and ``drow``).
// ``PF``: the weight rows kPrefetchRows inputs ahead are prefetched (the first block of a strip: a wide block's
// weight, 16-64 KB, comes from L2 or L3, where the next block of the strip finds it in L1).
constexpr int64_t kPrefetchRows = 16;

template <int CIN, int COUT, int OB, int G, bool PF = false>
inline void pointwise_block(const hmvfas::FusedArgs& a, float* yrow, const float* drow, const float* xb, int64_t oi,
                            int64_t oj, int ob) {
  constexpr int QI = CIN / W;
  const int64_t size = a.size, ldx = a.ldx;
  const int64_t out_size = size / a.stride;
  vf acc[G][OB];
  for (int g = 0; g < G; ++g) {
    // the skip's input position: (oi, oj + g) on stride 1 (out_size == size), its 2x2 window on stride 2
    const int64_t flat = oi * out_size + oj + g;
    const float* sp = a.stride == 1 ? xb + flat * ldx
                                    : xb + (2 * (flat / out_size) * size + 2 * (flat % out_size)) * ldx;
    for (int q = 0; q < OB; ++q) {
      const int qa = ob + q;
      acc[g][q] = ld(a.pw_bias + W * qa);
      if (qa >= QI) continue;  // the skip is zero-padded in channels
      if (a.stride == 1) {
        acc[g][q] += ld(sp + W * qa);
      } else {
        const float* p = sp + W * qa;
        const float* r = p + size * ldx;
        acc[g][q] += vmax(vmax(ld(p), ld(p + ldx)), vmax(ld(r), ld(r + ldx)));
      }
    }
  }
  const float* dg = drow + oj * CIN;
  const float* wb = a.wt + W * ob;
  for (int k = 0; k < CIN; ++k) {
    if constexpr (PF) {
      const float* pf = wb + (k + kPrefetchRows) * COUT;  // past the end: a prefetch never faults
      for (int l = 0; l < OB * W; l += 16) __builtin_prefetch(pf + l);
    }
    multiply_add<OB, G>(acc, wb + k * COUT, dg + k, CIN);
  }
  for (int g = 0; g < G; ++g) {
    float* yo = yrow + (oj + g) * a.ldy + W * ob;
    for (int q = 0; q < OB; ++q) st(yo + W * q, prelu(acc[g][q], ld(a.slope + W * (ob + q))));
  }
}

// P interior positions from oj on (all their taps inside the map) at once, DQ vectors of channels at a time: each
// tap vector loaded once for the P positions (one position alone loads a tap per multiply-add, which made the
// depthwise part bound by loads); per position the same three chains and order as one position alone.
template <int CIN, int P>
inline void depthwise_interior(const hmvfas::FusedArgs& a, const float* xb, int64_t i0, int64_t oj, float* drow) {
  constexpr int QI = CIN / W;
  constexpr int DQ = cmin(QI, cmin(HV_DW_CHUNK, HV_DW_ACC / (3 * P)));
  static_assert(DQ >= 1 && QI % DQ == 0, "channel chunks must divide the channels");
  const int64_t size = a.size, ldx = a.ldx, ldt = a.ldt, step = a.stride * ldx;
  const float* base = xb + (i0 * size + oj * a.stride - a.pad_before) * ldx;
  for (int q0 = 0; q0 < QI; q0 += DQ) {
    vf dv[P][DQ], r1[P][DQ], r2[P][DQ];
    for (int p = 0; p < P; ++p) {
      for (int q = 0; q < DQ; ++q) {
        dv[p][q] = ld(a.dw_bias + W * (q0 + q));
        r1[p][q] = r2[p][q] = zero_v();
      }
    }
    const float* tp = a.taps + W * q0;
#pragma GCC unroll 3
    for (int kj = 0; kj < 3; ++kj) {
      const float* s0 = base + kj * ldx + W * q0;
      const float* s1 = s0 + size * ldx;
      const float* s2 = s1 + size * ldx;
      for (int q = 0; q < DQ; ++q) {
        const vf t0 = ld(tp + kj * ldt + W * q);
        const vf t1 = ld(tp + (3 + kj) * ldt + W * q);
        const vf t2 = ld(tp + (6 + kj) * ldt + W * q);
        for (int p = 0; p < P; ++p) {
          dv[p][q] += ld(s0 + p * step + W * q) * t0;
          r1[p][q] += ld(s1 + p * step + W * q) * t1;
          r2[p][q] += ld(s2 + p * step + W * q) * t2;
        }
      }
    }
    for (int p = 0; p < P; ++p) {
      for (int q = 0; q < DQ; ++q) st(drow + (oj + p) * CIN + W * (q0 + q), dv[p][q] + (r1[p][q] + r2[p][q]));
    }
  }
}

// One output row's depthwise sums, DQ vectors of channels at a time in three chains (one per kernel row);
// interior positions HV_DW_POS at a time.
template <int CIN>
inline void depthwise_row(const hmvfas::FusedArgs& a, const float* xb, int64_t i0, int64_t out_size, float* drow) {
  constexpr int QI = CIN / W;
  constexpr int DQ = cmin(QI, HV_DW_CHUNK);
  constexpr int P = HV_DW_POS;
  static_assert(QI % DQ == 0, "channel chunks must divide the channels");
  const int64_t size = a.size, ldx = a.ldx, ldt = a.ldt;
  const bool rows_inside = i0 >= 0 && i0 + 2 < size;
  for (int64_t oj = 0; oj < out_size;) {
    const int64_t j0 = oj * a.stride - a.pad_before;
    if constexpr (P > 1) {
      if (rows_inside && j0 >= 0 && oj + P <= out_size && (oj + P - 1) * a.stride - a.pad_before + 2 < size) {
        depthwise_interior<CIN, P>(a, xb, i0, oj, drow);
        oj += P;
        continue;
      }
    }
    const bool inside = rows_inside && j0 >= 0 && j0 + 2 < size;
    for (int q0 = 0; q0 < QI; q0 += DQ) {
      vf dv[DQ];
      for (int q = 0; q < DQ; ++q) dv[q] = ld(a.dw_bias + W * (q0 + q));
      if (inside) {
        const float* base = xb + (i0 * size + j0) * ldx + W * q0;
        const float* tp = a.taps + W * q0;
        vf r1[DQ], r2[DQ];
        for (int q = 0; q < DQ; ++q) r1[q] = r2[q] = zero_v();
#pragma GCC unroll 3
        for (int kj = 0; kj < 3; ++kj) {
          const float* s0 = base + kj * ldx;
          const float* s1 = s0 + size * ldx;
          const float* s2 = s1 + size * ldx;
          for (int q = 0; q < DQ; ++q) {
            dv[q] += ld(s0 + W * q) * ld(tp + kj * ldt + W * q);
            r1[q] += ld(s1 + W * q) * ld(tp + (3 + kj) * ldt + W * q);
            r2[q] += ld(s2 + W * q) * ld(tp + (6 + kj) * ldt + W * q);
          }
        }
        for (int q = 0; q < DQ; ++q) dv[q] += r1[q] + r2[q];
      } else {
        for (int ki = 0; ki < 3; ++ki) {
          const int64_t i = i0 + ki;
          if (i < 0 || i >= size) continue;
          for (int kj = 0; kj < 3; ++kj) {
            const int64_t j = j0 + kj;
            if (j < 0 || j >= size) continue;
            const float* src = xb + (i * size + j) * ldx + W * q0;
            const float* w = a.taps + (3 * ki + kj) * ldt + W * q0;
            for (int q = 0; q < DQ; ++q) dv[q] += ld(src + W * q) * ld(w + W * q);
          }
        }
      }
      for (int q = 0; q < DQ; ++q) st(drow + oj * CIN + W * (q0 + q), dv[q]);
    }
    ++oj;
  }
}

// ``count`` (< G) positions of a row group as one block of that many.
template <int CIN, int COUT, int OB, int G, bool PF = false>
inline void pointwise_tail(const hmvfas::FusedArgs& a, float* yrow, const float* drow, const float* xb, int64_t oi,
                           int64_t oj, int ob, int64_t count) {
  if constexpr (G > 1) {
    if (count == G - 1) {
      pointwise_block<CIN, COUT, OB, G - 1, PF>(a, yrow, drow, xb, oi, oj, ob);
    } else {
      pointwise_tail<CIN, COUT, OB, G - 1, PF>(a, yrow, drow, xb, oi, oj, ob, count);
    }
  }
}

// Rows in groups of up to kGroupPositions output positions of one sample and kGroupFloats depthwise sums (a
// small map's rows together: the 1x1 weight is read once per group and register blocks run on across rows;
// ``drow`` holds the group's depthwise sums, L1-resident: at most max(out_size, kGroupPositions) * CIN floats).
constexpr int64_t kGroupPositions = 64;
constexpr int64_t kGroupFloats = 4096;

template <int CIN, int COUT>
void fused_block_rows(const hmvfas::FusedArgs& a, int64_t begin, int64_t end, float* drow) {
  static_assert(CIN % W == 0 && COUT % W == 0 && COUT >= CIN, "channel counts must be multiples of the vector");
  constexpr int QO = COUT / W;
  constexpr int OB = cmin(QO, 4);
  constexpr int G = cmin(HV_PW_GMAX, HV_PW_ACC / OB);
  static_assert(QO % OB == 0, "output blocks must divide the outputs");
  constexpr bool kWide = CIN * COUT >= 64 * 64;  // weights beyond L1
  const int64_t out_size = a.size / a.stride;
  const int64_t group = imax(1, cmin(kGroupPositions, kGroupFloats / CIN) / out_size);
  for (int64_t task = begin; task < end;) {
    const int64_t bi = task / out_size;
    const int64_t oi = task % out_size;
    int64_t rows = group < out_size - oi ? group : out_size - oi;  // rows of this sample
    if (rows > end - task) rows = end - task;
    const float* xb = a.x + bi * a.size * a.size * a.ldx;
    float* yrow = a.y + (bi * out_size + oi) * out_size * a.ldy;
    for (int64_t r = 0; r < rows; ++r) {
      depthwise_row<CIN>(a, xb, (oi + r) * a.stride - a.pad_before, out_size, drow + r * out_size * CIN);
    }
    const int64_t positions = rows * out_size;
    // the fewest blocks of at most G positions, their sizes balanced (4 positions at G = 3: 2 + 2, not 3 + 1,
    // whose block of one is one latency-bound chain per vector); a position's sum does not depend on its block
    const int64_t blocks = (positions + G - 1) / G;
    const int64_t small = positions / blocks, larger = positions % blocks;  // ``larger`` blocks of small + 1
    for (int ob = 0; ob < QO; ob += OB) {
      int64_t oj = 0;
      for (int64_t k = 0; k < blocks; ++k) {
        const int64_t count = small + (k < larger ? 1 : 0);
        if (count == G && kWide && k == 0) {
          pointwise_block<CIN, COUT, OB, G, true>(a, yrow, drow, xb, oi, oj, ob);
        } else if (count == G) {
          pointwise_block<CIN, COUT, OB, G>(a, yrow, drow, xb, oi, oj, ob);
        } else if (kWide && k == 0) {
          pointwise_tail<CIN, COUT, OB, G, true>(a, yrow, drow, xb, oi, oj, ob, count);
        } else {
          pointwise_tail<CIN, COUT, OB, G>(a, yrow, drow, xb, oi, oj, ob, count);
        }
        oj += count;
      }
    }
    task += rows;
  }
}

bool fused_rows(int64_t cin, int64_t cout, const hmvfas::FusedArgs& a, int64_t begin, int64_t end, float* scratch) {
  switch (cin * 1000 + cout) {
    case 16016: fused_block_rows<16, 16>(a, begin, end, scratch); return true;
    case 16032: fused_block_rows<16, 32>(a, begin, end, scratch); return true;
    case 32032: fused_block_rows<32, 32>(a, begin, end, scratch); return true;
    case 32064: fused_block_rows<32, 64>(a, begin, end, scratch); return true;
    case 64064: fused_block_rows<64, 64>(a, begin, end, scratch); return true;
    case 64128: fused_block_rows<64, 128>(a, begin, end, scratch); return true;
    case 128128: fused_block_rows<128, 128>(a, begin, end, scratch); return true;
    default: return false;
  }
}

// ---- the 16-channel stem: 27 broadcast multiply-adds per position into NQ accumulators, G positions at once

// G interior columns from oj on (all three input columns inside the map) of one output row.
template <int G>
inline void stem_block(const hmvfas::StemArgs& a, const float* xb, float* yrow, int64_t oj, int64_t i0, int ki_lo,
                       int ki_hi) {
  constexpr int NQ = 16 / W;
  const int64_t size = a.size, stride = a.stride;
  const float* b = a.bias;
  const float* s = a.slope;
  vf acc[G][NQ];
  for (int g = 0; g < G; ++g) {
    for (int q = 0; q < NQ; ++q) acc[g][q] = ld(b + W * q);
  }
  const float* base = xb + (oj * stride - a.pad_before) * 3;
  for (int ki = ki_lo; ki < ki_hi; ++ki) {
    const float* row = base + (i0 + ki) * size * 3;
    for (int kj = 0; kj < 3; ++kj) {
      const float* wk = a.wt + (ki * 3 + kj) * 3 * 16;
      for (int c = 0; c < 3; ++c) {
        vf w[NQ];
        for (int q = 0; q < NQ; ++q) w[q] = ld(wk + c * 16 + W * q);
        for (int g = 0; g < G; ++g) {
          const float v = row[(g * stride + kj) * 3 + c];
          for (int q = 0; q < NQ; ++q) acc[g][q] += v * w[q];
        }
      }
    }
  }
  for (int g = 0; g < G; ++g) {
    for (int q = 0; q < NQ; ++q) st(yrow + (oj + g) * 16 + W * q, prelu(acc[g][q], ld(s + W * q)));
  }
}

// The interior columns [oj, j_last] in blocks of G, then G/2, ... (the row's last interior columns in blocks too:
// a position alone is one chain of 27 dependent multiply-adds per vector, latency-bound).
template <int G>
inline int64_t stem_interior(const hmvfas::StemArgs& a, const float* xb, float* yrow, int64_t oj, int64_t i0,
                             int ki_lo, int ki_hi) {
  for (; oj + G - 1 <= a.j_last; oj += G) stem_block<G>(a, xb, yrow, oj, i0, ki_lo, ki_hi);
  if constexpr (G > 1) oj = stem_interior<G / 2>(a, xb, yrow, oj, i0, ki_lo, ki_hi);
  return oj;
}

void stem_rows(const hmvfas::StemArgs& a, int64_t begin, int64_t end) {
  constexpr int NQ = 16 / W;
  constexpr int G = 8 / NQ;  // 8 accumulator vectors: two FMA pipes x four cycles of latency
  const int64_t size = a.size, out_size = a.out_size, stride = a.stride, pad_before = a.pad_before;
  // bias and slopes read where used (L1): kept in registers across the loop they would crowd out accumulators
  const float* b = a.bias;
  const float* s = a.slope;
  for (int64_t task = begin; task < end; ++task) {
    const int64_t bi = task / out_size;
    const int64_t oi = task % out_size;
    const float* xb = a.x + bi * size * size * 3;
    float* yrow = a.y + task * out_size * 16;
    const int64_t i0 = oi * stride - pad_before;
    int ki_lo = 0, ki_hi = 3;
    while (i0 + ki_lo < 0) ++ki_lo;
    while (i0 + ki_hi - 1 >= size) --ki_hi;
    auto one = [&](int64_t oj) {
      const int64_t j0 = oj * stride - pad_before;
      vf acc[NQ];
      for (int q = 0; q < NQ; ++q) acc[q] = ld(b + W * q);
      for (int ki = ki_lo; ki < ki_hi; ++ki) {
        for (int kj = 0; kj < 3; ++kj) {
          const int64_t j = j0 + kj;
          if (j < 0 || j >= size) continue;
          const float* src = xb + ((i0 + ki) * size + j) * 3;
          const float* wk = a.wt + (ki * 3 + kj) * 3 * 16;
          for (int c = 0; c < 3; ++c) {
            for (int q = 0; q < NQ; ++q) acc[q] += src[c] * ld(wk + c * 16 + W * q);
          }
        }
      }
      for (int q = 0; q < NQ; ++q) st(yrow + oj * 16 + W * q, prelu(acc[q], ld(s + W * q)));
    };
    int64_t oj = 0;
    for (; oj < a.j_first && oj < out_size; ++oj) one(oj);
    oj = stem_interior<G>(a, xb, yrow, oj, i0, ki_lo, ki_hi);
    for (; oj < out_size; ++oj) one(oj);
  }
}

// ---- y = act(bias + x @ wt) on rows: blocks of G rows x OB output vectors, the inputs in ascending order

template <int OB, int G>
inline void linear_block(const hmvfas::LinearArgs& a, int64_t r, int64_t o0) {
  vf acc[G][OB];
  for (int g = 0; g < G; ++g) {
    for (int q = 0; q < OB; ++q) acc[g][q] = ld(a.bias + o0 + W * q);
  }
  const float* x = a.x + r * a.ldx;
  for (int64_t k = 0; k < a.k; ++k) multiply_add<OB, G>(acc, a.wt + k * a.o + o0, x + k, a.ldx);
  for (int g = 0; g < G; ++g) {
    float* yo = a.y + (r + g) * a.ldy + o0;
    for (int q = 0; q < OB; ++q) st(yo + W * q, prelu(acc[g][q], ld(a.slope + o0 + W * q)));
  }
}

template <int OB>
inline void linear_columns(const hmvfas::LinearArgs& a, int64_t begin, int64_t end, int64_t o0) {
  constexpr int G = cmin(HV_PW_GMAX, HV_PW_ACC / OB);
  int64_t r = begin;
  for (; r + G <= end; r += G) linear_block<OB, G>(a, r, o0);
  for (; r < end; ++r) linear_block<OB, 1>(a, r, o0);
}

// One row, OB output vectors at o0: OB independent accumulator chains, the weight read in runs of OB vectors per
// input and prefetched a few inputs ahead (a full-frame head's weight, ~1.6 MB, streams from L3 or memory).
template <int OB>
inline void linear_strip(const hmvfas::LinearArgs& a, int64_t r, int64_t o0) {
  constexpr int64_t kAhead = 24;  // inputs
  vf acc[OB];
  for (int q = 0; q < OB; ++q) acc[q] = ld(a.bias + o0 + W * q);
  const float* x = a.x + r * a.ldx;
  for (int64_t k = 0; k < a.k; ++k) {
    const float* pf = a.wt + (k + kAhead) * a.o + o0;
    for (int l = 0; l < OB * W; l += 16) __builtin_prefetch(pf + l);
    const float v = x[k];
    const float* w = a.wt + k * a.o + o0;
    for (int q = 0; q < OB; ++q) acc[q] += v * ld(w + W * q);
  }
  float* yo = a.y + r * a.ldy + o0;
  for (int q = 0; q < OB; ++q) st(yo + W * q, prelu(acc[q], ld(a.slope + o0 + W * q)));
}

void linear_rows(const hmvfas::LinearArgs& a, int64_t begin, int64_t end) {
  int64_t o0 = 0;
  if (end - begin < cmin(HV_PW_GMAX, HV_PW_ACC / 4)) {
    // fewer rows than a register block (a sample's full-frame heads): each row alone in wide column strips, the
    // same order per output (bias, then the inputs ascending) as the blocks below
    constexpr int OB = HV_PW_ACC;
    for (; o0 + OB * W <= a.o; o0 += OB * W) {
      for (int64_t r = begin; r < end; ++r) linear_strip<OB>(a, r, o0);
    }
    for (; o0 + 4 * W <= a.o; o0 += 4 * W) {
      for (int64_t r = begin; r < end; ++r) linear_strip<4>(a, r, o0);
    }
    for (; o0 + W <= a.o; o0 += W) {
      for (int64_t r = begin; r < end; ++r) linear_strip<1>(a, r, o0);
    }
  }
  for (; o0 + 4 * W <= a.o; o0 += 4 * W) linear_columns<4>(a, begin, end, o0);
  for (; o0 + W <= a.o; o0 += W) linear_columns<1>(a, begin, end, o0);
  for (; o0 < a.o; ++o0) {  // scalar tail, the same order
    for (int64_t r = begin; r < end; ++r) {
      float acc = a.bias[o0];
      for (int64_t k = 0; k < a.k; ++k) acc += a.x[r * a.ldx + k] * a.wt[k * a.o + o0];
      a.y[r * a.ldy + o0] = prelu1(acc, a.slope[o0]);
    }
  }
}

// ---- the attention crops (kernels.h): per output point its taps (pointer, weight) in the fixed order, then the
// channels W at a time. No contraction (optimize attribute): the points and the sums are the same bits on every
// level (the baseline has no FMA), and the border test sees the same coordinates as the eager module's.

__attribute__((optimize("fp-contract=off"))) void crop_rows(const hmvfas::CropArgs& a, int64_t begin,
                                                             int64_t end) {
  const int64_t c = a.c, size = a.in_size, out = a.out_size, regions = a.regions;
  const int64_t ldy = regions * c;
  const float hi = static_cast<float>(size - 1);
  for (int64_t task = begin; task < end; ++task) {
    const int64_t v = task % out;
    const int64_t r = (task / out) % regions;
    const int64_t b = task / (out * regions);
    const float* m = a.matrices + (b * regions + r) * 6;
    const float* xb = a.x + b * size * size * c;
    float* yrow = a.y + (b * out + v) * out * ldy + r * c;
    const float fv = static_cast<float>(v) + 0.5f;
    for (int64_t u = 0; u < out; ++u) {
      const float fu = static_cast<float>(u) + 0.5f;
      const float tx = m[0] * fu + m[1] * fv + m[2] - 0.5f;
      const float ty = m[3] * fu + m[4] * fv + m[5] - 0.5f;
      float* yo = yrow + u * ldy;
      const float* src[4];
      float w[4];
      int k = 0;
      if (tx >= 0 && tx <= hi && ty >= 0 && ty <= hi) {
        const int64_t x0 = static_cast<int64_t>(tx);  // tx >= 0: truncation is the floor
        const int64_t y0 = static_cast<int64_t>(ty);
        const float fx = tx - static_cast<float>(x0);
        const float fy = ty - static_cast<float>(y0);
        const float wq[4] = {(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy};
        for (int q = 0; q < 4; ++q) {
          const int64_t xq = x0 + (q & 1), yq = y0 + (q >> 1);
          if (xq >= size || yq >= size || wq[q] == 0.0f) continue;
          src[k] = xb + (yq * size + xq) * c;
          w[k] = wq[q];
          ++k;
        }
      }
      int64_t ch = 0;
      for (; ch + W <= c; ch += W) {
        vf acc = zero_v();
        for (int t = 0; t < k; ++t) acc += w[t] * ld(src[t] + ch);
        st(yo + ch, acc);
      }
      for (; ch < c; ++ch) {
        float acc = 0.0f;
        for (int t = 0; t < k; ++t) acc += w[t] * src[t][ch];
        yo[ch] = acc;
      }
    }
  }
}

const hmvfas::Kernels kTable = {HV_LEVEL, depthwise_rows, bias_act_rows, fused_rows, stem_rows, linear_rows, crop_rows};

}  // namespace

namespace hmvfas {
const Kernels& HV_TABLE() { return kTable; }
}  // namespace hmvfas
