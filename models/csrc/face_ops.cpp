// Native CPU kernels of the face networks, registered as torch operators (TORCH_LIBRARY; the eager networks call
// them through torch.ops.hmvfas like any aten op):
//
// hmvfas::depthwise3x3 - the 3x3 depthwise convolution on NHWC rows. On one core a oneDNN depthwise call
//   costs ~35-60 us of fixed overhead whatever the map size, which is most of the time of these small networks
//   (FaceMesh runs 20 such layers per frame). This loop does the arithmetic only: every output position sums
//   its (up to) 9 taps in SIMD registers, 16 or 8 channels at a time, and writes its row once.
// hmvfas::bias_prelu_ - x = PReLU(x + bias) in place on (M, C) rows, per-channel slopes (zeros = ReLU): one
//   pass instead of torch's add_ + prelu (two passes, two dispatches, one allocation).
//
// Layout: rows (N*S*S, C) float32 row-major = NHWC; taps (9, C), tap t = (ki, kj) with t = 3*ki + kj;
// bias (C). Output (N*O*O, C). Input row i, column j of a sample is read for output (oi, oj) and tap (ki, kj)
// when i = oi*stride - pad_before + ki and j = oj*stride - pad_before + kj fall inside the map; taps outside
// are the zero padding (TFLite 'SAME': pad_before = total // 2, the rest after).
//
// hmvfas::blaze_block, hmvfas::iris_block - a whole residual block of BlazeFace/FaceMesh or of the iris net in one
//   dispatch (depthwise, GEMM through ATen, skip, bias + activation): the eager networks' per-operator Python cost
//   was most of their time on one core. Bit-identical to the same steps done one operator at a time.
//
// Built on the user's machine by models/native.py (torch.utils.cpp_extension, -O3 -march=<ISA level>, e.g.
// x86-64-v4: never -march=native, so the library runs on any CPU of its level).

#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <c10/util/Exception.h>
#include <torch/library.h>

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <vector>

namespace {

typedef float v16 __attribute__((vector_size(64)));
typedef float v8 __attribute__((vector_size(32)));

template <typename V>
inline V load_v(const float* p) {
  V v;
  std::memcpy(&v, p, sizeof(V));
  return v;
}

template <typename V>
inline void store_v(float* p, V v) {
  std::memcpy(p, &v, sizeof(V));
}

// Output row yo (c channels) = bias + sum over the k taps of src[t] * wt[t] (each c contiguous floats).
inline void sum_taps(float* yo, const float* const* src, const float* const* wt, int k, const float* b, int64_t c) {
  int64_t ch = 0;
  for (; ch + 16 <= c; ch += 16) {
    v16 acc = load_v<v16>(b + ch);
    for (int t = 0; t < k; ++t) acc += load_v<v16>(src[t] + ch) * load_v<v16>(wt[t] + ch);
    store_v(yo + ch, acc);
  }
  for (; ch + 8 <= c; ch += 8) {
    v8 acc = load_v<v8>(b + ch);
    for (int t = 0; t < k; ++t) acc += load_v<v8>(src[t] + ch) * load_v<v8>(wt[t] + ch);
    store_v(yo + ch, acc);
  }
  for (; ch < c; ++ch) {
    float acc = b[ch];
    for (int t = 0; t < k; ++t) acc += src[t][ch] * wt[t][ch];
    yo[ch] = acc;
  }
}

// Interior position (all 9 taps inside the map) with a channel count known at compile time (multiple of 16).
template <int C>
inline void interior(float* yo, const float* base, const int64_t* offset, const float* w, const float* b) {
  for (int ch = 0; ch < C; ch += 16) {
    v16 acc = load_v<v16>(b + ch);
#pragma GCC unroll 9
    for (int t = 0; t < 9; ++t) acc += load_v<v16>(base + offset[t] + ch) * load_v<v16>(w + t * C + ch);
    store_v(yo + ch, acc);
  }
}

at::Tensor depthwise3x3(const at::Tensor& rows, const at::Tensor& taps, const at::Tensor& bias, int64_t size,
                        int64_t stride, int64_t pad_before, int64_t out_size) {
  TORCH_CHECK(rows.device().is_cpu() && taps.device().is_cpu() && bias.device().is_cpu(),
              "hmvfas::depthwise3x3: CPU tensors only");
  TORCH_CHECK(rows.scalar_type() == at::kFloat && taps.scalar_type() == at::kFloat &&
                  bias.scalar_type() == at::kFloat,
              "hmvfas::depthwise3x3: float32 tensors only");
  TORCH_CHECK(rows.dim() == 2 && rows.is_contiguous(), "hmvfas::depthwise3x3: rows must be contiguous (N*S*S, C)");
  const int64_t c = rows.size(1);
  TORCH_CHECK(taps.dim() == 2 && taps.size(0) == 9 && taps.size(1) == c && taps.is_contiguous(),
              "hmvfas::depthwise3x3: taps must be contiguous (9, C)");
  TORCH_CHECK(bias.dim() == 1 && bias.size(0) == c && bias.is_contiguous(), "hmvfas::depthwise3x3: bias must be (C,)");
  TORCH_CHECK(size > 0 && rows.size(0) % (size * size) == 0, "hmvfas::depthwise3x3: rows are not N maps of size^2");
  TORCH_CHECK(stride == 1 || stride == 2, "hmvfas::depthwise3x3: stride must be 1 or 2");
  TORCH_CHECK(pad_before >= 0 && pad_before <= 1, "hmvfas::depthwise3x3: pad_before must be 0 or 1");
  TORCH_CHECK(out_size > 0 && (out_size - 1) * stride - pad_before < size,
              "hmvfas::depthwise3x3: out_size does not fit the map");

  const int64_t n = rows.size(0) / (size * size);
  at::Tensor out = at::empty({n * out_size * out_size, c}, rows.options());
  const float* x = rows.data_ptr<float>();
  const float* w = taps.data_ptr<float>();
  const float* b = bias.data_ptr<float>();
  float* y = out.data_ptr<float>();
  int64_t offset[9];
  for (int ki = 0; ki < 3; ++ki) {
    for (int kj = 0; kj < 3; ++kj) offset[3 * ki + kj] = (ki * size + kj) * c;
  }
  const bool fixed_c = c == 16 || c == 32 || c == 64 || c == 128;
  // one task = one output row of one sample; about 16k output values per task before threads are used
  const int64_t grain = std::max<int64_t>(1, 16384 / std::max<int64_t>(1, out_size * c));
  at::parallel_for(0, n * out_size, grain, [&](int64_t begin, int64_t end) {
    for (int64_t task = begin; task < end; ++task) {
      const int64_t bi = task / out_size;
      const int64_t oi = task % out_size;
      const float* xb = x + bi * size * size * c;
      float* yrow = y + (bi * out_size + oi) * out_size * c;
      const int64_t i0 = oi * stride - pad_before;
      const bool rows_inside = i0 >= 0 && i0 + 2 < size;
      for (int64_t oj = 0; oj < out_size; ++oj) {
        const int64_t j0 = oj * stride - pad_before;
        float* yo = yrow + oj * c;
        if (fixed_c && rows_inside && j0 >= 0 && j0 + 2 < size) {
          const float* base = xb + (i0 * size + j0) * c;
          switch (c) {
            case 16: interior<16>(yo, base, offset, w, b); break;
            case 32: interior<32>(yo, base, offset, w, b); break;
            case 64: interior<64>(yo, base, offset, w, b); break;
            default: interior<128>(yo, base, offset, w, b); break;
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
            wt[k] = w + (3 * ki + kj) * c;
            ++k;
          }
        }
        sum_taps(yo, src, wt, k, b, c);
      }
    }
  });
  return out;
}

// x = PReLU(x + bias) in place; an empty ``slope`` is ReLU (slope 0).
void bias_act_inplace(at::Tensor& x, const at::Tensor& bias, const at::Tensor& slope) {
  float* p = x.data_ptr<float>();
  const float* b = bias.data_ptr<float>();
  const int64_t c = x.size(1);
  const bool relu = slope.numel() == 0;
  std::vector<float> zeros(relu ? c : 0, 0.0f);
  const float* a = relu ? zeros.data() : slope.data_ptr<float>();
  const int64_t m = x.size(0);
  const v16 zero16 = {};
  const v8 zero8 = {};
  const int64_t grain = std::max<int64_t>(1, 32768 / std::max<int64_t>(1, c));
  at::parallel_for(0, m, grain, [&](int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) {
      float* row = p + r * c;
      int64_t ch = 0;
      for (; ch + 16 <= c; ch += 16) {
        const v16 v = load_v<v16>(row + ch) + load_v<v16>(b + ch);
        store_v(row + ch, v > zero16 ? v : v * load_v<v16>(a + ch));
      }
      for (; ch + 8 <= c; ch += 8) {
        const v8 v = load_v<v8>(row + ch) + load_v<v8>(b + ch);
        store_v(row + ch, v > zero8 ? v : v * load_v<v8>(a + ch));
      }
      for (; ch < c; ++ch) {
        const float v = row[ch] + b[ch];
        row[ch] = v > 0.0f ? v : v * a[ch];
      }
    }
  });
}

at::Tensor& bias_prelu_(at::Tensor& x, const at::Tensor& bias, const at::Tensor& slope) {
  TORCH_CHECK(x.device().is_cpu() && bias.device().is_cpu() && slope.device().is_cpu(),
              "hmvfas::bias_prelu_: CPU tensors only");
  TORCH_CHECK(x.scalar_type() == at::kFloat && bias.scalar_type() == at::kFloat && slope.scalar_type() == at::kFloat,
              "hmvfas::bias_prelu_: float32 tensors only");
  TORCH_CHECK(x.dim() == 2 && x.is_contiguous(), "hmvfas::bias_prelu_: x must be contiguous (M, C)");
  const int64_t c = x.size(1);
  TORCH_CHECK(bias.dim() == 1 && bias.size(0) == c && bias.is_contiguous() && slope.dim() == 1 &&
                  slope.size(0) == c && slope.is_contiguous(),
              "hmvfas::bias_prelu_: bias and slope must be (C,)");
  bias_act_inplace(x, bias, slope);
  return x;
}

// ---- fused blocks: one dispatch per block instead of ~6 operators and their Python glue. Every step is the
// same call (same kernel, same order) as the Python native path in models/layers.py and models/irisnet.py, so
// the outputs are bit-identical to it. ``positions`` > 0: the GEMM runs per sample (bmm over the batch) with
// that many rows per sample (models.layers.per_sample_gemm); 0: one GEMM over all rows.

// x @ weight^T for (M, K) rows and a (O, K) weight.
at::Tensor product(const at::Tensor& x, const at::Tensor& weight, int64_t positions) {
  const at::Tensor wt = weight.t();
  if (positions > 0) {
    const at::Tensor x3 = x.reshape({-1, positions, x.size(1)});
    return at::bmm(x3, wt.expand({x3.size(0), -1, -1})).view({-1, weight.size(0)});
  }
  return at::mm(x, wt);
}

// acc += x @ weight^T in place.
void accumulate_product(at::Tensor& acc, const at::Tensor& x, const at::Tensor& weight, int64_t positions) {
  const at::Tensor wt = weight.t();
  if (positions > 0) {
    const at::Tensor x3 = x.reshape({-1, positions, x.size(1)});
    acc.view({-1, positions, weight.size(0)}).baddbmm_(x3, wt.expand({x3.size(0), -1, -1}));
  } else {
    acc.addmm_(x, wt);
  }
}

// act(h @ W^T + bias + skip), the skip zero-padded in channels when W is wider; ``accumulate``: into ``skip``.
at::Tensor residual(const at::Tensor& h, at::Tensor skip, const at::Tensor& weight, const at::Tensor& bias,
                    const at::Tensor& slope, int64_t positions, bool accumulate) {
  at::Tensor out;
  if (accumulate) {
    out = skip;
    accumulate_product(out, h, weight, positions);
  } else {
    out = product(h, weight, positions);
    if (weight.size(0) > skip.size(1)) {
      out.narrow(1, 0, skip.size(1)).add_(skip);
    } else {
      out.add_(skip);
    }
  }
  bias_act_inplace(out, bias, slope);
  return out;
}

// 2x2/2 max-pool of (N*S*S, C) NHWC rows (S even) -> (N*(S/2)^2, C) rows.
at::Tensor max_pool_rows(const at::Tensor& x, int64_t size) {
  const int64_t c = x.size(1);
  const int64_t half = size / 2;
  const int64_t n = x.size(0) / (size * size);
  at::Tensor out = at::empty({n * half * half, c}, x.options());
  const float* src = x.data_ptr<float>();
  float* dst = out.data_ptr<float>();
  for (int64_t bi = 0; bi < n; ++bi) {
    for (int64_t oi = 0; oi < half; ++oi) {
      for (int64_t oj = 0; oj < half; ++oj) {
        const float* a = src + ((bi * size + 2 * oi) * size + 2 * oj) * c;
        const float* b = a + c;
        const float* d = a + size * c;
        const float* e = d + c;
        float* y = dst + ((bi * half + oi) * half + oj) * c;
        for (int64_t ch = 0; ch < c; ++ch) y[ch] = std::max(std::max(a[ch], b[ch]), std::max(d[ch], e[ch]));
      }
    }
  }
  return out;
}

void check_rows(const at::Tensor& rows, int64_t size, const char* op) {
  TORCH_CHECK(rows.device().is_cpu() && rows.scalar_type() == at::kFloat && rows.dim() == 2, op,
              ": rows must be float32 CPU (N*S*S, C)");
  TORCH_CHECK(size > 0 && rows.size(0) % (size * size) == 0, op, ": rows are not N maps of size^2");
}

// BlazeBlock (models/layers.py): dw3x3(stride) -> 1x1 -> + skip (max-pool on stride 2) -> PReLU/ReLU.
at::Tensor blaze_block(at::Tensor& rows, const at::Tensor& taps, const at::Tensor& dw_bias,
                       const at::Tensor& pw_weight, const at::Tensor& pw_bias, const at::Tensor& slope, int64_t size,
                       int64_t stride, int64_t pad_before, int64_t positions, bool accumulate) {
  check_rows(rows, size, "hmvfas::blaze_block");
  TORCH_CHECK(size % stride == 0, "hmvfas::blaze_block: size must be a multiple of stride");
  const int64_t cin = rows.size(1);
  const int64_t cout = pw_weight.size(0);
  const int64_t out_size = size / stride;
  at::Tensor x = rows.contiguous();
  const at::Tensor h = depthwise3x3(x, taps, dw_bias, size, stride, pad_before, out_size);
  at::Tensor skip = stride == 2 ? max_pool_rows(x, size) : x;
  return residual(h, skip, pw_weight.reshape({cout, cin}), pw_bias, slope, positions, accumulate);
}

// IrisBlock (models/irisnet.py): 1x1 reduce (2x2/2 on ``down``) + PReLU -> dw3x3 -> 1x1 expand -> + skip
// (2x2/2 max-pool on ``down``) -> PReLU.
at::Tensor iris_block(at::Tensor& rows, const at::Tensor& reduce_weight, const at::Tensor& reduce_bias,
                      const at::Tensor& reduce_slope, const at::Tensor& taps, const at::Tensor& dw_bias,
                      const at::Tensor& expand_weight, const at::Tensor& expand_bias, const at::Tensor& slope,
                      int64_t size, bool down, int64_t reduce_positions, int64_t expand_positions, bool accumulate) {
  check_rows(rows, size, "hmvfas::iris_block");
  const int64_t cin = rows.size(1);
  const int64_t mid = reduce_weight.size(0);
  const int64_t cout = expand_weight.size(0);
  const int64_t out_size = down ? size / 2 : size;
  at::Tensor x = rows.contiguous();
  at::Tensor h;
  at::Tensor skip;
  if (down) {
    const int64_t half = size / 2;
    const at::Tensor windows = x.view({-1, half, 2, half, 2, cin}).permute({0, 1, 3, 2, 4, 5}).reshape({-1, 2, 2, cin});
    const at::Tensor weight = reduce_weight.permute({0, 2, 3, 1}).reshape({mid, -1});
    h = product(windows.reshape({windows.size(0), -1}), weight, reduce_positions);
    skip = windows.amax({1, 2});
  } else {
    h = product(x, reduce_weight.reshape({mid, cin}), reduce_positions);
    skip = x;
  }
  bias_act_inplace(h, reduce_bias, reduce_slope);
  const at::Tensor d = depthwise3x3(h, taps, dw_bias, out_size, 1, 1, out_size);
  return residual(d, skip, expand_weight.reshape({cout, mid}), expand_bias, slope, expand_positions, accumulate);
}

}  // namespace

TORCH_LIBRARY(hmvfas, m) {
  m.def("depthwise3x3(Tensor rows, Tensor taps, Tensor bias, int size, int stride, int pad_before, int out_size)"
        " -> Tensor");
  m.def("bias_prelu_(Tensor(a!) x, Tensor bias, Tensor slope) -> Tensor(a!)");
  // rows: overwritten (the result is written into it) when ``accumulate`` on a stride-1 block
  m.def("blaze_block(Tensor(a!) rows, Tensor taps, Tensor dw_bias, Tensor pw_weight, Tensor pw_bias, Tensor slope,"
        " int size, int stride, int pad_before, int positions, bool accumulate) -> Tensor");
  m.def("iris_block(Tensor(a!) rows, Tensor reduce_weight, Tensor reduce_bias, Tensor reduce_slope, Tensor taps,"
        " Tensor dw_bias, Tensor expand_weight, Tensor expand_bias, Tensor slope, int size, bool down,"
        " int reduce_positions, int expand_positions, bool accumulate) -> Tensor");
}

TORCH_LIBRARY_IMPL(hmvfas, CPU, m) {
  m.impl("depthwise3x3", &depthwise3x3);
  m.impl("bias_prelu_", &bias_prelu_);
  m.impl("blaze_block", &blaze_block);
  m.impl("iris_block", &iris_block);
}
