// Native CPU kernels of the face networks, registered as torch operators (so traced TorchScript graphs call
// them like any aten op):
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
// Built on the user's machine by models/native.py (torch.utils.cpp_extension, -O3 -march=native).

#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <c10/util/Exception.h>
#include <torch/library.h>

#include <algorithm>
#include <cstdint>
#include <cstring>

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
  float* p = x.data_ptr<float>();
  const float* b = bias.data_ptr<float>();
  const float* a = slope.data_ptr<float>();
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
  return x;
}

}  // namespace

TORCH_LIBRARY(hmvfas, m) {
  m.def("depthwise3x3(Tensor rows, Tensor taps, Tensor bias, int size, int stride, int pad_before, int out_size)"
        " -> Tensor");
  m.def("bias_prelu_(Tensor(a!) x, Tensor bias, Tensor slope) -> Tensor(a!)");
}

TORCH_LIBRARY_IMPL(hmvfas, CPU, m) {
  m.impl("depthwise3x3", &depthwise3x3);
  m.impl("bias_prelu_", &bias_prelu_);
}
