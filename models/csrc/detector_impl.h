// The detector's loops, compiled once per instruction-set level (see detector.h). The including file defines
// DT_WIDTH (floats per vector), DT_ACC (accumulator vectors a 1x1 register block may keep live), DT_OBMAX
// (output vectors per block at most), DT_GMAX (positions per block at most), DT_DWP and DT_DWCHUNK (positions and
// channel vectors a depthwise block sums at once), DT_LEVEL and DT_TABLE, then sets its target. Internal linkage
// only.

#define HV_SIMD_WIDTH DT_WIDTH
#include "simd.h"

namespace {

static_assert(hmvfas::kDetectorLane % W == 0, "the vector must divide the channel lane");
inline vf relu(vf v) { return v > zero_v() ? v : zero_v(); }

// ---- 1x1 products on rows: acc[g][q] = bias (+ skip) + sum over k < cin, ascending, of x[g][k] * w[k][q]

struct Rows {
  const float* x;  // the product's input rows
  int64_t ldx, cin;
  const float* wt;  // (cinp, coutp)
  int64_t coutp;
  const float* bias;
  const float* skip;  // position 0's skip vector (SKIP 1: identity, 2: the top-left of its 2x2 window)
  int64_t skip_step, skip_row;  // floats to the next position's skip, to the window's second row
  int qi;  // skip vectors (the input's padded channels / W)
  float* y;
  int64_t ldy;
};

template <int OB, int G, int SKIP, bool RELU>
inline void rows_block(const Rows& r, int64_t p0, int ob) {
  vf acc[G][OB];
  for (int g = 0; g < G; ++g) {
    for (int q = 0; q < OB; ++q) {
      const int qa = ob + q;
      acc[g][q] = ld(r.bias + W * qa);
      if constexpr (SKIP != 0) {
        if (qa >= r.qi) continue;  // the skip is zero-padded in channels
        const float* s = r.skip + (p0 + g) * r.skip_step + W * qa;
        if constexpr (SKIP == 1) {
          acc[g][q] += ld(s);
        } else {
          const float* t = s + r.skip_row;
          acc[g][q] += vmax(vmax(ld(s), ld(s + r.qi * W)), vmax(ld(t), ld(t + r.qi * W)));
        }
      }
    }
  }
  const float* x = r.x + p0 * r.ldx;
  const float* wb = r.wt + W * ob;
  for (int64_t k = 0; k < r.cin; ++k) multiply_add<OB, G>(acc, wb + k * r.coutp, x + k, r.ldx);
  for (int g = 0; g < G; ++g) {
    float* yo = r.y + (p0 + g) * r.ldy + W * ob;
    for (int q = 0; q < OB; ++q) st(yo + W * q, RELU ? relu(acc[g][q]) : acc[g][q]);
  }
}

// The last ``count - p`` < H + 1 positions as one block of exactly that many (a block of one position would be
// bound by the FMA latency of its few chains).
template <int OB, int SKIP, bool RELU, int H>
inline void rows_rest(const Rows& r, int64_t p, int64_t count, int ob) {
  if constexpr (H > 0) {
    if (count - p == H) {
      rows_block<OB, H, SKIP, RELU>(r, p, ob);
    } else {
      rows_rest<OB, SKIP, RELU, H - 1>(r, p, count, ob);
    }
  }
}

// ``count`` positions x OB output vectors from vector ``ob``: blocks of G positions, then one of the rest.
template <int OB, int SKIP, bool RELU>
inline void rows_columns(const Rows& r, int64_t count, int ob) {
  constexpr int G = cmin(DT_GMAX, DT_ACC / OB);
  int64_t p = 0;
  for (; p + G <= count; p += G) rows_block<OB, G, SKIP, RELU>(r, p, ob);
  rows_rest<OB, SKIP, RELU, G - 1>(r, p, count, ob);
}

// All QO output vectors of ``count`` positions: blocks of OB vectors, then the remaining QO % OB.
template <int QO, int SKIP, bool RELU>
inline void rows_all(const Rows& r, int64_t count) {
  constexpr int OB = cmin(QO, DT_OBMAX);
  constexpr int TAIL = QO % OB;
  int ob = 0;
  for (; ob + OB <= QO; ob += OB) rows_columns<OB, SKIP, RELU>(r, count, ob);
  if constexpr (TAIL != 0) rows_columns<TAIL, SKIP, RELU>(r, count, ob);
}

// ---- 3x3 depthwise of one output row into ``drow`` (L1): every output = bias, then the taps 0..8 in order (those
// in the padding skipped: they add zero), one chain each. Inside the map P positions x DQ channel vectors at a
// time, so that each tap vector loaded serves P positions (the loop is otherwise bound by its loads).

template <int P, int DQ>
inline void depthwise_block(const hmvfas::DetBlockArgs& a, int64_t cinp, const float* base, int q0, float* out) {
  const int64_t size = a.size, step = a.stride * cinp;
  vf acc[P][DQ];
  for (int p = 0; p < P; ++p) {
    for (int q = 0; q < DQ; ++q) acc[p][q] = ld(a.dw_bias + W * (q0 + q));
  }
#pragma GCC unroll 9
  for (int t = 0; t < 9; ++t) {
    const float* src = base + ((t / 3) * size + t % 3) * cinp + W * q0;
    const float* w = a.taps + t * cinp + W * q0;
    for (int q = 0; q < DQ; ++q) {
      const vf wq = ld(w + W * q);
      for (int p = 0; p < P; ++p) acc[p][q] += ld(src + p * step + W * q) * wq;
    }
  }
  for (int p = 0; p < P; ++p) {
    for (int q = 0; q < DQ; ++q) st(out + p * cinp + W * (q0 + q), acc[p][q]);
  }
}

// P positions (all taps inside the map) from ``base``, every channel vector.
template <int CINP, int P>
inline void depthwise_positions(const hmvfas::DetBlockArgs& a, const float* base, float* out) {
  constexpr int QI = CINP / W;
  constexpr int DQ = cmin(QI, DT_DWCHUNK);
  constexpr int TAIL = QI % DQ;
  int q0 = 0;
  for (; q0 + DQ <= QI; q0 += DQ) depthwise_block<P, DQ>(a, CINP, base, q0, out);
  if constexpr (TAIL != 0) depthwise_block<P, TAIL>(a, CINP, base, q0, out);
}

template <int CINP, int H>
inline void depthwise_rest(const hmvfas::DetBlockArgs& a, const float* base, int64_t left, float* out) {
  if constexpr (H > 0) {
    if (left == H) {
      depthwise_positions<CINP, H>(a, base, out);
    } else {
      depthwise_rest<CINP, H - 1>(a, base, left, out);
    }
  }
}

// One position at the border: the taps inside the map, in order.
template <int CINP>
inline void depthwise_border(const hmvfas::DetBlockArgs& a, const float* xb, int64_t i0, int64_t j0, float* out) {
  const int64_t size = a.size;
  for (int q = 0; q < CINP / W; ++q) {
    vf acc = ld(a.dw_bias + W * q);
    for (int t = 0; t < 9; ++t) {
      const int64_t i = i0 + t / 3, j = j0 + t % 3;
      if (i < 0 || i >= size || j < 0 || j >= size) continue;
      acc += ld(xb + (i * size + j) * CINP + W * q) * ld(a.taps + t * CINP + W * q);
    }
    st(out + W * q, acc);
  }
}

template <int CINP>
inline void depthwise_row(const hmvfas::DetBlockArgs& a, const float* xb, int64_t i0, int64_t out_size, float* drow) {
  constexpr int P = DT_DWP;
  const int64_t size = a.size, stride = a.stride, pad = a.pad_before;
  int64_t first = 0, last = out_size - 1;  // the output columns whose three input columns are inside the map
  while (first < out_size && first * stride - pad < 0) ++first;
  while (last >= 0 && last * stride - pad + 2 >= size) --last;
  const bool rows_inside = i0 >= 0 && i0 + 2 < size;
  if (!rows_inside || first > last) {
    for (int64_t oj = 0; oj < out_size; ++oj) depthwise_border<CINP>(a, xb, i0, oj * stride - pad, drow + oj * CINP);
    return;
  }
  for (int64_t oj = 0; oj < first; ++oj) depthwise_border<CINP>(a, xb, i0, oj * stride - pad, drow + oj * CINP);
  const float* row = xb + i0 * size * CINP;
  int64_t oj = first;
  for (; oj + P - 1 <= last; oj += P) {
    depthwise_positions<CINP, P>(a, row + (oj * stride - pad) * CINP, drow + oj * CINP);
  }
  if (oj <= last) {
    depthwise_rest<CINP, P - 1>(a, row + (oj * stride - pad) * CINP, last + 1 - oj, drow + oj * CINP);
  }
  for (oj = last + 1; oj < out_size; ++oj) depthwise_border<CINP>(a, xb, i0, oj * stride - pad, drow + oj * CINP);
}

template <int CINP, int COUTP>
void block_rows_t(const hmvfas::DetBlockArgs& a, int64_t begin, int64_t end, float* drow) {
  static_assert(CINP % W == 0 && COUTP % W == 0 && COUTP >= CINP, "padded channels must fit the vectors");
  const int64_t out_size = a.size / a.stride;
  for (int64_t oi = begin; oi < end; ++oi) {
    depthwise_row<CINP>(a, a.x, oi * a.stride - a.pad_before, out_size, drow);
    Rows r{drow, CINP, a.cin, a.wt, COUTP, a.pw_bias, nullptr, 0, 0, CINP / W, a.y + oi * out_size * COUTP, COUTP};
    if (a.stride == 1) {
      r.skip = a.x + oi * a.size * CINP;
      r.skip_step = CINP;
      rows_all<COUTP / W, 1, true>(r, out_size);
    } else {
      r.skip = a.x + 2 * oi * a.size * CINP;
      r.skip_step = 2 * CINP;
      r.skip_row = a.size * CINP;
      rows_all<COUTP / W, 2, true>(r, out_size);
    }
  }
}

bool block_rows(int64_t cinp, int64_t coutp, const hmvfas::DetBlockArgs& a, int64_t begin, int64_t end,
                float* scratch) {
  switch (cinp * 1000 + coutp) {
    case 24024: block_rows_t<24, 24>(a, begin, end, scratch); return true;
    case 24032: block_rows_t<24, 32>(a, begin, end, scratch); return true;
    case 32032: block_rows_t<32, 32>(a, begin, end, scratch); return true;
    case 32040: block_rows_t<32, 40>(a, begin, end, scratch); return true;
    case 40048: block_rows_t<40, 48>(a, begin, end, scratch); return true;
    case 48048: block_rows_t<48, 48>(a, begin, end, scratch); return true;
    case 48056: block_rows_t<48, 56>(a, begin, end, scratch); return true;
    case 56064: block_rows_t<56, 64>(a, begin, end, scratch); return true;
    case 64072: block_rows_t<64, 72>(a, begin, end, scratch); return true;
    case 72080: block_rows_t<72, 80>(a, begin, end, scratch); return true;
    case 80088: block_rows_t<80, 88>(a, begin, end, scratch); return true;
    case 88096: block_rows_t<88, 96>(a, begin, end, scratch); return true;
    case 96096: block_rows_t<96, 96>(a, begin, end, scratch); return true;
    default: return false;
  }
}

// ---- the heads: y = bias + x @ wt on rows, no activation

template <int COUTP>
void linear_rows_t(const hmvfas::DetLinearArgs& a, int64_t begin, int64_t end) {
  const Rows r{a.x + begin * a.ldx, a.ldx, a.cin, a.wt, COUTP, a.bias, nullptr, 0, 0, 0, a.y + begin * COUTP, COUTP};
  rows_all<COUTP / W, 0, false>(r, end - begin);
}

bool linear_rows(const hmvfas::DetLinearArgs& a, int64_t begin, int64_t end) {
  switch (a.coutp) {
    case 40: linear_rows_t<40>(a, begin, end); return true;
    case 104: linear_rows_t<104>(a, begin, end); return true;
    default: return false;
  }
}

// ---- the 5x5/2 stem to 24 channels: 75 broadcast multiply-adds per position, G positions at once

constexpr int kStemQ = 24 / W;

// G interior positions from column oj of output row ``yrow`` (input rows ki_lo..ki_hi-1 of the window inside the
// map, every column inside): bias, then the taps in (ki, kj, c) order.
template <int G>
inline void stem_block(const hmvfas::DetStemArgs& a, const float* xb, float* yrow, int64_t oj, int ki_lo, int ki_hi) {
  vf acc[G][kStemQ];
  for (int g = 0; g < G; ++g) {
    for (int q = 0; q < kStemQ; ++q) acc[g][q] = ld(a.bias + W * q);
  }
  const float* base = xb + (2 * oj - a.pad_before) * 3;
  for (int ki = ki_lo; ki < ki_hi; ++ki) {
    const float* row = base + ki * a.size * 3;
    for (int t = 0; t < 15; ++t) {  // (kj, c): the row's 15 inputs of the first position, in order
      const float* wk = a.wt + (ki * 15 + t) * 24;
      vf w[kStemQ];
      for (int q = 0; q < kStemQ; ++q) w[q] = ld(wk + W * q);
      for (int g = 0; g < G; ++g) {
        const float v = row[g * 6 + t];
        for (int q = 0; q < kStemQ; ++q) acc[g][q] += v * w[q];
      }
    }
  }
  for (int g = 0; g < G; ++g) {
    for (int q = 0; q < kStemQ; ++q) st(yrow + (oj + g) * 24 + W * q, relu(acc[g][q]));
  }
}

template <int H>
inline void stem_rest(const hmvfas::DetStemArgs& a, const float* xb, float* yrow, int64_t oj, int64_t left, int ki_lo,
                      int ki_hi) {
  if constexpr (H > 0) {
    if (left == H) {
      stem_block<H>(a, xb, yrow, oj, ki_lo, ki_hi);
    } else {
      stem_rest<H - 1>(a, xb, yrow, oj, left, ki_lo, ki_hi);
    }
  }
}

void stem_rows(const hmvfas::DetStemArgs& a, int64_t begin, int64_t end) {
  constexpr int G = cmin(8, DT_ACC / kStemQ);
  const int64_t size = a.size, out_size = a.out_size, pad = a.pad_before;
  // output columns whose five input columns are all inside the map
  const int64_t j_first = (pad + 1) / 2;
  int64_t j_last = out_size - 1;
  while (j_last >= 0 && 2 * j_last - pad + 4 >= size) --j_last;
  for (int64_t oi = begin; oi < end; ++oi) {
    float* yrow = a.y + oi * out_size * 24;
    const int64_t i0 = 2 * oi - pad;
    const float* xb = a.x + i0 * size * 3;  // the window's first input row (may lie above the map: never read)
    int ki_lo = 0, ki_hi = 5;
    while (i0 + ki_lo < 0) ++ki_lo;
    while (i0 + ki_hi - 1 >= size) --ki_hi;
    auto one = [&](int64_t oj) {  // a border position: the taps outside the map skipped (they add zero)
      const int64_t j0 = 2 * oj - pad;
      vf acc[kStemQ];
      for (int q = 0; q < kStemQ; ++q) acc[q] = ld(a.bias + W * q);
      for (int ki = ki_lo; ki < ki_hi; ++ki) {
        for (int kj = 0; kj < 5; ++kj) {
          const int64_t j = j0 + kj;
          if (j < 0 || j >= size) continue;
          const float* src = a.x + ((i0 + ki) * size + j) * 3;
          const float* wk = a.wt + (ki * 5 + kj) * 3 * 24;
          for (int c = 0; c < 3; ++c) {
            for (int q = 0; q < kStemQ; ++q) acc[q] += src[c] * ld(wk + c * 24 + W * q);
          }
        }
      }
      for (int q = 0; q < kStemQ; ++q) st(yrow + oj * 24 + W * q, relu(acc[q]));
    };
    int64_t oj = 0;
    for (; oj < j_first && oj < out_size; ++oj) one(oj);
    for (; oj + G - 1 <= j_last; oj += G) stem_block<G>(a, xb, yrow, oj, ki_lo, ki_hi);
    if (oj <= j_last) {
      stem_rest<G - 1>(a, xb, yrow, oj, j_last + 1 - oj, ki_lo, ki_hi);
      oj = j_last + 1;
    }
    for (; oj < out_size; ++oj) one(oj);
  }
}

const hmvfas::DetectorKernels kTable = {DT_LEVEL, block_rows, stem_rows, linear_rows};

}  // namespace

namespace hmvfas {
const DetectorKernels& DT_TABLE() { return kTable; }
}  // namespace hmvfas
