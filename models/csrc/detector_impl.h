// The detector's loops, compiled once per instruction-set level (see detector.h). The including file defines
// DT_WIDTH (floats per vector), DT_ACC (accumulator vectors a 1x1 register block may keep live), DT_OBMAX
// (output vectors per block at most), DT_GMAX (positions per block at most), DT_DWCHUNK (channel vectors a
// depthwise position sums at once), DT_LEVEL and DT_TABLE, then sets its target. Internal linkage only.

namespace {

constexpr int W = DT_WIDTH;
static_assert(hmvfas::kDetectorLane % W == 0, "the vector must divide the channel lane");
typedef float vf __attribute__((vector_size(W * 4)));

inline vf ld(const float* p) {
  vf v;
  __builtin_memcpy(&v, p, sizeof(vf));
  return v;
}
inline void st(float* p, vf v) { __builtin_memcpy(p, &v, sizeof(vf)); }
inline vf zero_v() { return vf{}; }
inline vf relu(vf v) { return v > zero_v() ? v : zero_v(); }
inline vf vmax(vf a, vf b) { return a > b ? a : b; }
constexpr int cmin(int a, int b) { return a < b ? a : b; }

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

template <int OB, int G>
inline void multiply_add(vf (&acc)[G][OB], const float* w, const float* x, int64_t ldx) {
  if constexpr (G > OB) {
    vf wq[OB];
    for (int q = 0; q < OB; ++q) wq[q] = ld(w + W * q);
    for (int g = 0; g < G; ++g) {
      const float v = x[g * ldx];
      for (int q = 0; q < OB; ++q) acc[g][q] += v * wq[q];
    }
  } else {
    for (int q = 0; q < OB; ++q) {
      const vf wq = ld(w + W * q);
      for (int g = 0; g < G; ++g) acc[g][q] += x[g * ldx] * wq;
    }
  }
}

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

// ``count`` positions x OB output vectors from vector ``ob``: blocks of G positions, then one at a time.
template <int OB, int SKIP, bool RELU>
inline void rows_columns(const Rows& r, int64_t count, int ob) {
  constexpr int G = cmin(DT_GMAX, DT_ACC / OB);
  int64_t p = 0;
  for (; p + G <= count; p += G) rows_block<OB, G, SKIP, RELU>(r, p, ob);
  for (; p < count; ++p) rows_block<OB, 1, SKIP, RELU>(r, p, ob);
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

// ---- 3x3 depthwise of one output row into ``drow`` (L1): DQ channel vectors at a time, one chain per kernel row

template <int DQ>
inline void depthwise_chunk(const hmvfas::DetBlockArgs& a, int64_t cinp, const float* xb, int64_t i0, int64_t j0,
                            int q0, float* out) {
  const int64_t size = a.size;
  vf dv[DQ];
  for (int q = 0; q < DQ; ++q) dv[q] = ld(a.dw_bias + W * (q0 + q));
  if (i0 >= 0 && i0 + 2 < size && j0 >= 0 && j0 + 2 < size) {
    const float* base = xb + (i0 * size + j0) * cinp + W * q0;
    const float* tp = a.taps + W * q0;
    vf r1[DQ], r2[DQ];
    for (int q = 0; q < DQ; ++q) r1[q] = r2[q] = zero_v();
#pragma GCC unroll 3
    for (int kj = 0; kj < 3; ++kj) {
      const float* s0 = base + kj * cinp;
      const float* s1 = s0 + size * cinp;
      const float* s2 = s1 + size * cinp;
      for (int q = 0; q < DQ; ++q) {
        dv[q] += ld(s0 + W * q) * ld(tp + kj * cinp + W * q);
        r1[q] += ld(s1 + W * q) * ld(tp + (3 + kj) * cinp + W * q);
        r2[q] += ld(s2 + W * q) * ld(tp + (6 + kj) * cinp + W * q);
      }
    }
    for (int q = 0; q < DQ; ++q) st(out + W * (q0 + q), dv[q] + (r1[q] + r2[q]));
    return;
  }
  // at the border: the same three chains, the taps in the padding skipped (they add zero)
  vf r[3][DQ];
  for (int q = 0; q < DQ; ++q) {
    r[0][q] = dv[q];
    r[1][q] = r[2][q] = zero_v();
  }
  for (int ki = 0; ki < 3; ++ki) {
    const int64_t i = i0 + ki;
    if (i < 0 || i >= size) continue;
    for (int kj = 0; kj < 3; ++kj) {
      const int64_t j = j0 + kj;
      if (j < 0 || j >= size) continue;
      const float* src = xb + (i * size + j) * cinp + W * q0;
      const float* w = a.taps + (3 * ki + kj) * cinp + W * q0;
      for (int q = 0; q < DQ; ++q) r[ki][q] += ld(src + W * q) * ld(w + W * q);
    }
  }
  for (int q = 0; q < DQ; ++q) st(out + W * (q0 + q), r[0][q] + (r[1][q] + r[2][q]));
}

template <int CINP>
inline void depthwise_row(const hmvfas::DetBlockArgs& a, const float* xb, int64_t i0, int64_t out_size, float* drow) {
  constexpr int QI = CINP / W;
  constexpr int DQ = cmin(QI, DT_DWCHUNK);
  constexpr int TAIL = QI % DQ;
  for (int64_t oj = 0; oj < out_size; ++oj) {
    const int64_t j0 = oj * a.stride - a.pad_before;
    float* out = drow + oj * CINP;
    int q0 = 0;
    for (; q0 + DQ <= QI; q0 += DQ) depthwise_chunk<DQ>(a, CINP, xb, i0, j0, q0, out);
    if constexpr (TAIL != 0) depthwise_chunk<TAIL>(a, CINP, xb, i0, j0, q0, out);
  }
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

void stem_rows(const hmvfas::DetStemArgs& a, int64_t begin, int64_t end) {
  constexpr int NQ = 24 / W;
  constexpr int G = cmin(8, DT_ACC / NQ);
  const int64_t size = a.size, out_size = a.out_size, pad = a.pad_before;
  // output columns whose five input columns are all inside the map
  const int64_t j_first = (pad + 1) / 2;
  int64_t j_last = out_size - 1;
  while (j_last >= 0 && 2 * j_last - pad + 4 >= size) --j_last;
  for (int64_t oi = begin; oi < end; ++oi) {
    float* yrow = a.y + oi * out_size * 24;
    const int64_t i0 = 2 * oi - pad;
    int ki_lo = 0, ki_hi = 5;
    while (i0 + ki_lo < 0) ++ki_lo;
    while (i0 + ki_hi - 1 >= size) --ki_hi;
    auto one = [&](int64_t oj) {
      const int64_t j0 = 2 * oj - pad;
      vf acc[NQ];
      for (int q = 0; q < NQ; ++q) acc[q] = ld(a.bias + W * q);
      for (int ki = ki_lo; ki < ki_hi; ++ki) {
        for (int kj = 0; kj < 5; ++kj) {
          const int64_t j = j0 + kj;
          if (j < 0 || j >= size) continue;
          const float* src = a.x + ((i0 + ki) * size + j) * 3;
          const float* wk = a.wt + (ki * 5 + kj) * 3 * 24;
          for (int c = 0; c < 3; ++c) {
            for (int q = 0; q < NQ; ++q) acc[q] += src[c] * ld(wk + c * 24 + W * q);
          }
        }
      }
      for (int q = 0; q < NQ; ++q) st(yrow + oj * 24 + W * q, relu(acc[q]));
    };
    int64_t oj = 0;
    for (; oj < j_first && oj < out_size; ++oj) one(oj);
    for (; oj + G - 1 <= j_last; oj += G) {
      vf acc[G][NQ];
      for (int g = 0; g < G; ++g) {
        for (int q = 0; q < NQ; ++q) acc[g][q] = ld(a.bias + W * q);
      }
      const float* base = a.x + (2 * oj - pad) * 3;
      for (int ki = ki_lo; ki < ki_hi; ++ki) {
        const float* row = base + (i0 + ki) * size * 3;
        for (int t = 0; t < 15; ++t) {  // (kj, c): the row's 15 inputs of the first position, in order
          const float* wk = a.wt + (ki * 15 + t) * 24;
          vf w[NQ];
          for (int q = 0; q < NQ; ++q) w[q] = ld(wk + W * q);
          for (int g = 0; g < G; ++g) {
            const float v = row[g * 6 + t];
            for (int q = 0; q < NQ; ++q) acc[g][q] += v * w[q];
          }
        }
      }
      for (int g = 0; g < G; ++g) {
        for (int q = 0; q < NQ; ++q) st(yrow + (oj + g) * 24 + W * q, relu(acc[g][q]));
      }
    }
    for (; oj < out_size; ++oj) one(oj);
  }
}

const hmvfas::DetectorKernels kTable = {DT_LEVEL, block_rows, stem_rows, linear_rows};

}  // namespace

namespace hmvfas {
const DetectorKernels& DT_TABLE() { return kTable; }
}  // namespace hmvfas
