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
// hmvfas::fused_blaze_block - a narrow BlazeBlock (16-64 channels) fused per output row in registers and L1.
// hmvfas::attention_mesh - the whole attention face mesh in one dispatch from a packed program (see there).
//
// Built on the user's machine by models/native.py (torch.utils.cpp_extension): this file, register.cpp (the
// TORCH_LIBRARY registration) and the kernels of each ISA level (kernels.h: x86-64-v4, x86-64-v3 and the portable
// baseline, chosen at load from the CPU's features) compile in parallel into one library for the architecture's
// baseline (-march=x86-64: never -march=native), so the library runs well on any CPU it is copied to.

#include <ATen/core/Tensor.h>
#include <ATen/ops/baddbmm.h>
#include <ATen/ops/bmm.h>
#include <ATen/ops/constant_pad_nd.h>
#include <ATen/ops/conv2d.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/mm.h>
#include <ATen/ops/zeros.h>
#include <ATen/Parallel.h>
#include <ATen/core/grad_mode.h>
#include <c10/util/Exception.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <string>
#include <tuple>
#include <vector>

#include "kernels.h"
#include "ops.h"

#if defined(HMVFAS_PROFILE)
#include <chrono>
#include <cstdio>
#endif

namespace {

// HMVFAS_PROFILE (off; a developer's build with -DHMVFAS_PROFILE): the attention mesh's phases timed in order
// (HV_MARK closes the phase since the previous mark), each phase's median over the calls printed to stderr at
// exit. Off, the marks compile to nothing.
#if defined(HMVFAS_PROFILE)
struct PhaseProfile {
  static constexpr int kMax = 96;
  static constexpr int kCalls = 2048;
  char name[kMax][48] = {};
  std::vector<float> us = std::vector<float>(kMax * kCalls);  // [phase][call]
  int64_t calls = 0;
  int at = 0;
  std::chrono::steady_clock::time_point last;
  void start() { ++calls; at = 0; last = std::chrono::steady_clock::now(); }
  void mark(const char* label, int64_t size = 0, int64_t cin = 0, int64_t cout = 0) {
    const auto now = std::chrono::steady_clock::now();
    if (at < kMax) {
      if (size) {
        std::snprintf(name[at], 48, "%s %lldx%lld %lld->%lld", label, static_cast<long long>(size),
                      static_cast<long long>(size), static_cast<long long>(cin), static_cast<long long>(cout));
      } else {
        std::snprintf(name[at], 48, "%s", label);
      }
      if (calls <= kCalls) {
        us[at * kCalls + calls - 1] = std::chrono::duration<float, std::micro>(now - last).count();
      }
      ++at;
    }
    last = std::chrono::steady_clock::now();
  }
  ~PhaseProfile() {  // medians over the calls
    const int64_t m = std::min<int64_t>(calls, kCalls);
    if (m == 0) return;
    double sum = 0;
    for (int k = 0; k < kMax && name[k][0]; ++k) {
      std::vector<float> v(us.begin() + k * kCalls, us.begin() + k * kCalls + m);
      std::nth_element(v.begin(), v.begin() + m / 2, v.end());
      sum += v[m / 2];
      std::fprintf(stderr, "phase %2d %-28s %8.1f us\n", k, name[k], v[m / 2]);
    }
    std::fprintf(stderr, "phase sum of medians %8.1f us over %lld calls\n", sum, static_cast<long long>(calls));
  }
};
PhaseProfile g_profile;
#define HV_PROFILE_START() g_profile.start()
#define HV_MARK(...) g_profile.mark(__VA_ARGS__)
#else
#define HV_PROFILE_START() (void)0
#define HV_MARK(...) (void)0
#endif

// The kernel table this process runs (kernels.h): the best level this CPU supports unless ``select_isa`` or
// models/native.py (HMVFAS_ISA) chose another it can run.
std::vector<const hmvfas::Kernels*> runnable_tables() {
  std::vector<const hmvfas::Kernels*> out;
#if defined(__x86_64__)
  __builtin_cpu_init();
#if !defined(__clang__) && __GNUC__ >= 12
  const bool v3 = __builtin_cpu_supports("x86-64-v3");
  const bool v4 = __builtin_cpu_supports("x86-64-v4");
#else  // older GCC and clang: the levels' vector features one by one (each checked with the OS's register state)
  const bool v3 = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") &&
                  __builtin_cpu_supports("bmi") && __builtin_cpu_supports("bmi2");
  const bool v4 = v3 && __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
                  __builtin_cpu_supports("avx512cd") && __builtin_cpu_supports("avx512dq") &&
                  __builtin_cpu_supports("avx512vl");
#endif
  if (v4) out.push_back(&hmvfas::kernels_x86_64_v4());
  if (v3) out.push_back(&hmvfas::kernels_x86_64_v3());
#endif
  out.push_back(&hmvfas::kernels_portable());
  return out;
}

std::atomic<const hmvfas::Kernels*> g_active{nullptr};

const hmvfas::Kernels& K() {
  const hmvfas::Kernels* k = g_active.load(std::memory_order_acquire);
  if (k == nullptr) {
    k = runnable_tables().front();
    g_active.store(k, std::memory_order_release);
  }
  return *k;
}

// The levels this library carries and this CPU runs, best first, comma-separated.
std::string runnable_isas() {
  std::string out;
  for (const hmvfas::Kernels* k : runnable_tables()) out += (out.empty() ? "" : ",") + std::string(k->level);
  return out;
}

// Switch to ``level`` (one of ``runnable_isas``; "" keeps the current one); returns the level in use.
std::string select_isa(const std::string& level) {
  if (!level.empty()) {
    const hmvfas::Kernels* chosen = nullptr;
    for (const hmvfas::Kernels* k : runnable_tables()) {
      if (level == k->level) chosen = k;
    }
    TORCH_CHECK(chosen != nullptr, "hmvfas::select_isa: ", level,
                " is not a level this library has that this CPU runs (", runnable_isas(), ")");
    g_active.store(chosen, std::memory_order_release);
  }
  return K().level;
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
  const hmvfas::DepthwiseArgs args{rows.data_ptr<float>(), taps.data_ptr<float>(), bias.data_ptr<float>(),
                                   out.data_ptr<float>(), c, size, stride, pad_before, out_size};
  const hmvfas::Kernels& k = K();
  // one task = one output row of one sample; about 16k output values per task before threads are used
  const int64_t grain = std::max<int64_t>(1, 16384 / std::max<int64_t>(1, out_size * c));
  at::parallel_for(0, n * out_size, grain, [&](int64_t begin, int64_t end) { k.depthwise_rows(args, begin, end); });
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
  const hmvfas::Kernels& k = K();
  const int64_t grain = std::max<int64_t>(1, 32768 / std::max<int64_t>(1, c));
  at::parallel_for(0, x.size(0), grain, [&](int64_t begin, int64_t end) { k.bias_act_rows(p, b, a, c, begin, end); });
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



// ---- a BlazeBlock fused per output row (the attention mesh's blocks, where the separate depthwise pass, GEMM and
// activation pass were bound by memory traffic and per-call overhead): an output row's depthwise sums go to an
// L1-resident buffer, then the 1x1 product, the skip (max-pool on stride 2), bias and PReLU in registers, one
// write per output position (kernels.h: the loops of each ISA level). Same arithmetic as ``blaze_block`` up to
// float summation order; every position is computed alone in one fixed order, so the result never depends on
// the batch.

// The (cin, cout) with a fused form, as a key for ``fused_rows`` (0: none).
int64_t fused_key(int64_t cin, int64_t cout) {
  const int64_t key = cin * 1000 + cout;
  return key == 16016 || key == 16032 || key == 32032 || key == 32064 || key == 64064 || key == 64128 ||
                 key == 128128
             ? key
             : 0;
}

// The fused rows of ``n`` samples (tasks: sample, output row) on the active level; false for key 0.
bool fused_rows(int64_t key, const hmvfas::FusedArgs& args, int64_t n) {
  if (key == 0) return false;
  const int64_t cin = key / 1000, cout = key % 1000;
  const int64_t out_size = args.size / args.stride;
  const hmvfas::Kernels& k = K();
  const int64_t grain = std::max<int64_t>(1, 16384 / std::max<int64_t>(1, out_size * cout));
  at::parallel_for(0, n * out_size, grain, [&](int64_t begin, int64_t end) {
    // a row group's depthwise sums: one buffer per thread, kept between calls (no allocation per block)
    thread_local std::vector<float> scratch;
    const size_t need = static_cast<size_t>(std::max<int64_t>(out_size, 64) * cin + 16);
    if (scratch.size() < need) scratch.resize(need);
    k.fused_rows(cin, cout, args, begin, end, scratch.data());
  });
  return true;
}

// The 1x1 weight (cout, cin[, 1, 1]) as (cin, cout) contiguous.
at::Tensor transposed(const at::Tensor& pw_weight) {
  return pw_weight.reshape({pw_weight.size(0), -1}).t().contiguous();
}

// The fused form of ``blaze_block`` when its channel counts have one (PReLU; (cin, cout) = (16, 16), (16, 32),
// (32, 32), (32, 64), (64, 64), (64, 128) or (128, 128); returns an undefined tensor otherwise). ``wt``: the
// 1x1 weight as (cin, cout) (transposed here when undefined).
at::Tensor fused_blaze_block(const at::Tensor& rows, const at::Tensor& taps, const at::Tensor& dw_bias,
                             const at::Tensor& pw_weight, const at::Tensor& pw_bias, const at::Tensor& slope,
                             int64_t size, int64_t stride, int64_t pad_before, const at::Tensor& wt = at::Tensor()) {
  const int64_t cin = rows.size(1);
  const int64_t cout = pw_weight.size(0);
  const int64_t key = fused_key(cin, cout);
  if (key == 0 || slope.numel() != cout || !rows.is_contiguous() || size % stride != 0) return at::Tensor();
  const int64_t n = rows.size(0) / (size * size);
  const int64_t out_size = size / stride;
  const at::Tensor w = wt.defined() ? wt : transposed(pw_weight);
  at::Tensor out = at::empty({n * out_size * out_size, cout}, rows.options());
  const hmvfas::FusedArgs args{rows.data_ptr<float>(), out.data_ptr<float>(), size, stride, pad_before,
                               taps.data_ptr<float>(), dw_bias.data_ptr<float>(), w.data_ptr<float>(),
                               pw_bias.data_ptr<float>(), slope.data_ptr<float>(), cin, cout, cin};
  fused_rows(key, args, n);
  return out;
}

at::Tensor fused_blaze_block_op(const at::Tensor& rows, const at::Tensor& taps, const at::Tensor& dw_bias,
                                const at::Tensor& pw_weight, const at::Tensor& pw_bias, const at::Tensor& slope,
                                int64_t size, int64_t stride, int64_t pad_before) {
  check_rows(rows, size, "hmvfas::fused_blaze_block");
  at::Tensor out = fused_blaze_block(rows, taps, dw_bias, pw_weight, pw_bias, slope, size, stride, pad_before);
  TORCH_CHECK(out.defined(), "hmvfas::fused_blaze_block: no fused form for these channels");
  return out;
}

// ---- the stem of the face networks: a 3x3 convolution of (N, S, S, 3) NHWC pixels to 16 channels with TFLite
// 'SAME' padding, then bias + PReLU. oneDNN spends ~0.2 ms on the attention mesh's 192x192 stem on one core; here
// each output position is 27 broadcast multiply-adds into 16 lanes, several positions at a time (kernels.h).
// The stem's weight as (tap, input channel) -> 16 outputs, its output and its arguments; rows run by the caller.
struct Stem {
  alignas(64) float wt[27 * 16];
  at::Tensor x, out;
  hmvfas::StemArgs args;
  int64_t n, out_size;
};

void prepare_stem(Stem& st, const at::Tensor& x, const at::Tensor& weight, const at::Tensor& bias,
                  const at::Tensor& slope, int64_t stride, int64_t pad_before) {
  st.n = x.size(0);
  const int64_t size = x.size(1);
  st.out_size = (size + stride - 1) / stride;
  const at::Tensor w = weight.contiguous();
  const float* wp = w.data_ptr<float>();  // (16, 3, 3, 3)
  for (int64_t o = 0; o < 16; ++o) {
    for (int64_t c = 0; c < 3; ++c) {
      for (int64_t t = 0; t < 9; ++t) st.wt[(t * 3 + c) * 16 + o] = wp[(o * 3 + c) * 9 + t];
    }
  }
  st.out = at::empty({st.n * st.out_size * st.out_size, 16}, x.options());
  // output columns whose three input columns are all inside the map
  const int64_t j_first = pad_before == 0 ? 0 : 1;
  int64_t j_last = st.out_size - 1;
  while (j_last >= 0 && j_last * stride - pad_before + 2 >= size) --j_last;
  st.x = x.contiguous();
  st.args = hmvfas::StemArgs{st.x.data_ptr<float>(), st.wt, bias.data_ptr<float>(), slope.data_ptr<float>(),
                             st.out.data_ptr<float>(), size, st.out_size, stride, pad_before, j_first, j_last};
}

at::Tensor stem_rows(const at::Tensor& x, const at::Tensor& weight, const at::Tensor& bias, const at::Tensor& slope,
                     int64_t stride, int64_t pad_before) {
  Stem st;
  prepare_stem(st, x, weight, bias, slope, stride, pad_before);
  const hmvfas::Kernels& k = K();
  at::parallel_for(0, st.n * st.out_size, 8, [&](int64_t begin, int64_t end) { k.stem_rows(st.args, begin, end); });
  return st.out;
}

// act(x @ wt + bias) on (M, ldx-strided) rows into (M, ldy-strided) rows on the active level: wt (K, O)
// contiguous, ``slope`` (O) PReLU slopes. Each row alone, inputs in ascending order: independent of the batch.
void linear_rows(const float* x, int64_t ldx, int64_t m, const at::Tensor& wt, const float* bias, const float* slope,
                 float* y, int64_t ldy) {
  const hmvfas::LinearArgs args{x, wt.data_ptr<float>(), bias, slope, y, wt.size(0), wt.size(1), ldx, ldy};
  const hmvfas::Kernels& k = K();
  const int64_t grain = std::max<int64_t>(1, 16384 / std::max<int64_t>(1, wt.size(0) * wt.size(1) / 16));
  at::parallel_for(0, m, grain, [&](int64_t begin, int64_t end) { k.linear_rows(args, begin, end); });
}

// ---- the attention face mesh in one dispatch (hmvfas::attention_mesh): the whole network of
// models/attention_mesh.py (stem, backbone, mesh head, the three attention crops, the five sub-network streams
// and the refinement merge of models/attention.py) walked here from a packed program, so that one call replaces
// ~400 eager operators and their Python glue (on one core that glue was a third of the network's time). The
// program (models/attention_native.py packs it once from the eager module) is a list of tensors and a list of
// ints read in order by a cursor; each step does the same arithmetic as its eager form (equal up to float
// summation order, tests/test_attention_native.py).

struct Program {
  const std::vector<at::Tensor>& tensors;
  c10::ArrayRef<int64_t> ints;
  bool fused = true;  // blocks with a per-position fused form use it (``fused_blaze_block``)
  size_t ti = 0;
  size_t ii = 0;
  const at::Tensor& t() {
    TORCH_CHECK(ti < tensors.size(), "hmvfas::attention_mesh: program has too few tensors");
    return tensors[ti++];
  }
  int64_t i() {
    TORCH_CHECK(ii < ints.size(), "hmvfas::attention_mesh: program has too few ints");
    return ints[ii++];
  }
};

// One BlazeBlock record: 6 tensors (taps, dw bias, pw weight, pw bias, slope, pw weight as (cin, cout)) and 5
// ints (size, stride, pad_before, positions, accumulate).
struct BlockRecord {
  const at::Tensor* taps;
  const at::Tensor* dw_bias;
  const at::Tensor* pw_weight;
  const at::Tensor* pw_bias;
  const at::Tensor* slope;
  const at::Tensor* wt;
  int64_t size, stride, pad_before, positions;
  bool accumulate;
};

BlockRecord read_block(Program& p) {
  BlockRecord r;
  r.taps = &p.t();
  r.dw_bias = &p.t();
  r.pw_weight = &p.t();
  r.pw_bias = &p.t();
  r.slope = &p.t();
  r.wt = &p.t();
  r.size = p.i();
  r.stride = p.i();
  r.pad_before = p.i();
  r.positions = p.i();
  r.accumulate = p.i() != 0;
  return r;
}

at::Tensor run_block(const Program& p, const BlockRecord& r, at::Tensor rows) {
  if (p.fused) {
    at::Tensor out = fused_blaze_block(rows, *r.taps, *r.dw_bias, *r.pw_weight, *r.pw_bias, *r.slope, r.size,
                                       r.stride, r.pad_before, *r.wt);
    if (out.defined()) {
      HV_MARK(r.stride == 2 ? "block/2" : "block", r.size, rows.size(1), out.size(1));
      return out;
    }
  }
  at::Tensor out = blaze_block(rows, *r.taps, *r.dw_bias, *r.pw_weight, *r.pw_bias, *r.slope, r.size, r.stride,
                               r.pad_before, r.positions, r.accumulate);
  HV_MARK(r.stride == 2 ? "block/2 unfused" : "block unfused", r.size, rows.size(1), out.size(1));
  return out;
}

at::Tensor run_block(Program& p, at::Tensor rows) { return run_block(p, read_block(p), rows); }

// ``count`` blocks.
at::Tensor run_blocks(Program& p, at::Tensor rows) {
  const int64_t count = p.i();
  for (int64_t k = 0; k < count; ++k) rows = run_block(p, rows);
  return rows;
}

// act(rows @ W^T + bias) for a (O, K[, 1, 1]) weight: tensors weight, bias, slope, the weight as (K, O); int
// positions (per-sample rows of a per-sample product, 0 = one product). Fused: the rows one by one
// (``linear_rows``), else through ATen's product.
at::Tensor run_linear_act(Program& p, const at::Tensor& rows) {
  const at::Tensor& weight = p.t();
  const at::Tensor& bias = p.t();
  const at::Tensor& slope = p.t();
  const at::Tensor& wt = p.t();
  const int64_t positions = p.i();
  if (p.fused && slope.numel() == weight.size(0) && rows.is_contiguous()) {
    at::Tensor out = at::empty({rows.size(0), weight.size(0)}, rows.options());
    linear_rows(rows.data_ptr<float>(), rows.size(1), rows.size(0), wt, bias.data_ptr<float>(),
                slope.data_ptr<float>(), out.data_ptr<float>(), out.size(1));
    return out;
  }
  at::Tensor out = product(rows, weight.reshape({weight.size(0), -1}), positions);
  bias_act_inplace(out, bias, slope);
  return out;
}

// Few rows per sample (models.layers.per_sample_gemm): BLAS picks its kernel by the row count, so such products
// run one sample at a time and a sample's result does not depend on its batch.
constexpr int64_t kPerSampleMinRows = 16;
constexpr int64_t kPerSampleMaxOut = 8;

bool per_sample(int64_t positions, int64_t cout) {
  return positions < kPerSampleMinRows || cout < kPerSampleMaxOut;
}

// out[:, s*cout : (s+1)*cout] += x[:, s*cin : (s+1)*cin] @ w for every stream s, on strided column blocks (no
// stacking copies); one product per sample when ``positions`` rows per sample are few.
void stream_accumulate(at::Tensor& out, const at::Tensor& x, const at::Tensor& weights, int64_t positions) {
  const int64_t streams = weights.size(0);
  const int64_t cin = weights.size(1);
  const int64_t cout = weights.size(2);
  const int64_t m = x.size(0);
  const bool split = m > positions && per_sample(positions, cout);
  for (int64_t s = 0; s < streams; ++s) {
    const at::Tensor w = weights.select(0, s);
    at::Tensor o = out.narrow(1, s * cout, cout);
    const at::Tensor xs = x.narrow(1, s * cin, cin);
    if (!split) {
      o.addmm_(xs, w);
      continue;
    }
    for (int64_t r = 0; r < m; r += positions) {
      at::Tensor ob = o.narrow(0, r, positions);
      ob.addmm_(xs.narrow(0, r, positions), w);
    }
  }
}

// A k x k VALID convolution over a whole k x k map, one product per sample: (N*P, C) rows -> (N, O); tensors:
// the (O, P*C) weight in H, W, C order, the bias and the weight as (P*C, O). Fused: each sample's row alone
// through ``linear_rows`` (inputs in ascending order; the (P*C, O) weight read in rows, which streams from
// memory several times faster than BLAS's transposed product of the (O, P*C) one). Else each sample is its own
// (1, P*C) x (P*C, O) call, the call of a batch of one (a batched product over expanded weights is not: its sums
// depend on N).
at::Tensor run_full_frame(Program& p, const at::Tensor& rows, int64_t n) {
  const at::Tensor& weight = p.t();
  const at::Tensor& bias = p.t();
  const at::Tensor& weight_rows = p.t();
  const at::Tensor flat = rows.reshape({n, -1});
  if (p.fused && flat.is_contiguous() && weight_rows.size(0) == flat.size(1)) {
    at::Tensor out = at::empty({n, weight_rows.size(1)}, rows.options());
    const std::vector<float> identity(weight_rows.size(1), 1.0f);  // PReLU slope 1: no activation
    linear_rows(flat.data_ptr<float>(), flat.size(1), n, weight_rows, bias.data_ptr<float>(), identity.data(),
                out.data_ptr<float>(), out.size(1));
    return out;
  }
  const at::Tensor wt = weight.t();
  if (n == 1) return at::mm(flat, wt).add_(bias);
  at::Tensor out = at::empty({n, weight.size(0)}, rows.options());
  for (int64_t b = 0; b < n; ++b) out.narrow(0, b, 1).copy_(at::mm(flat.narrow(0, b, 1), wt));
  return out.add_(bias);
}

// The first column of each stream's ``cin`` input columns when ``select`` (the columns of the streams' input,
// S*cin indices) takes each stream's columns as one contiguous run of ``rows``; empty otherwise.
std::vector<int64_t> stream_columns(const at::Tensor& select, int64_t streams, int64_t cin, int64_t width) {
  if (select.scalar_type() != at::kLong || select.dim() != 1 || select.numel() != streams * cin) return {};
  const at::Tensor idx = select.contiguous();
  const int64_t* c = idx.data_ptr<int64_t>();
  std::vector<int64_t> first(streams);
  for (int64_t s = 0; s < streams; ++s) {
    first[s] = c[s * cin];
    if (first[s] < 0 || first[s] + cin > width) return {};
    for (int64_t k = 1; k < cin; ++k) {
      if (c[s * cin + k] != first[s] + k) return {};
    }
  }
  return first;
}

// S fused streams of one BlazeBlock each on (M, S*cin) rows: tensors (9, S*cin) taps, (S*cin) dw bias,
// (S, cin, cout) pw weights, (S*cout) pw bias and slopes; ints size, stride. The products run per stream on
// strided column blocks (no stacking copies); the skip (max-pool on stride 2) is added into the first cin
// channels of each stream. ``rows`` is consumed (a stride-1 block with cin == cout adds into it). ``select``
// (when given): the streams' input is ``rows.index_select(1, *select)``; the fused kernels read those columns in
// place when each stream's are one contiguous run.
at::Tensor run_stream_block(Program& p, const at::Tensor& rows_in, int64_t streams,
                            const at::Tensor* select = nullptr) {
  const at::Tensor& taps = p.t();
  const at::Tensor& dw_bias = p.t();
  const at::Tensor& pw = p.t();
  const at::Tensor& pw_bias = p.t();
  const at::Tensor& slope = p.t();
  const int64_t size = p.i();
  const int64_t stride = p.i();
  const int64_t cin = pw.size(1);
  const int64_t cout = pw.size(2);
  const int64_t out_size = size / stride;
  const int64_t key = p.fused ? fused_key(cin, cout) : 0;
  std::vector<int64_t> first;
  if (key != 0 && size % stride == 0) {
    if (select != nullptr) {
      first = stream_columns(*select, streams, cin, rows_in.size(1));
    } else {
      for (int64_t s = 0; s < streams; ++s) first.push_back(s * cin);
    }
  }
  if (!first.empty()) {
    // each stream through the fused block kernel on its column block (weights already (cin, cout) per stream)
    const int64_t n = rows_in.size(0) / (size * size);
    at::Tensor out = at::empty({n * out_size * out_size, streams * cout}, rows_in.options());
    const at::Tensor x = rows_in.contiguous();
    const at::Tensor w = pw.contiguous();
    for (int64_t s = 0; s < streams; ++s) {
      const hmvfas::FusedArgs args{x.data_ptr<float>() + first[s], out.data_ptr<float>() + s * cout, size, stride,
                                   stride == 2 ? 0 : 1, taps.data_ptr<float>() + s * cin,
                                   dw_bias.data_ptr<float>() + s * cin, w.data_ptr<float>() + s * cin * cout,
                                   pw_bias.data_ptr<float>() + s * cout, slope.data_ptr<float>() + s * cout,
                                   x.size(1), streams * cout, streams * cin};
      fused_rows(key, args, n);
    }
    HV_MARK(stride == 2 ? "streams/2" : "streams", size, cin, cout);
    return out;
  }
  const at::Tensor rows = select != nullptr ? rows_in.index_select(1, *select) : rows_in;
  const at::Tensor h = depthwise3x3(rows, taps, dw_bias, size, stride, stride == 2 ? 0 : 1, out_size);
  at::Tensor skip = stride == 2 ? max_pool_rows(rows, size) : rows;
  at::Tensor out;
  if (cin == cout) {
    out = skip;
  } else {
    const int64_t m = h.size(0);
    out = at::empty({m, streams * cout}, rows.options());
    at::Tensor out3 = out.view({m, streams, cout});
    out3.narrow(2, 0, cin).copy_(skip.view({m, streams, cin}));
    out3.narrow(2, cin, cout - cin).zero_();
  }
  stream_accumulate(out, h, pw, out_size * out_size);
  bias_act_inplace(out, pw_bias, slope);
  HV_MARK("streams unfused", size, cin, cout);
  return out;
}

// ``count`` stream blocks; ``select``: the first one's input columns (``run_stream_block``).
at::Tensor run_stream_blocks(Program& p, at::Tensor rows, int64_t streams, const at::Tensor* select = nullptr) {
  const int64_t count = p.i();
  if (count == 0 && select != nullptr) return rows.index_select(1, *select);
  for (int64_t k = 0; k < count; ++k) rows = run_stream_block(p, rows, streams, k == 0 ? select : nullptr);
  return rows;
}

// Landmarks2TransformMatrix v2 for every sample and region (models/mediapipe_ops.py): mesh (N, 468, 3) in
// 192-px crop units (scaled by ``to_feature``), subsets (R, K) int64, rotation landmark indices (R,) x 2 ->
// (N, R, 6) float: a00, a01, tx, a10, a11, ty (the first two rows of the 4x4 matrix without the z column).
at::Tensor crop_matrices(const at::Tensor& mesh, const at::Tensor& subsets, const at::Tensor& left,
                         const at::Tensor& right, float to_feature, float out_size, float scale) {
  const int64_t n = mesh.size(0);
  const int64_t points = mesh.size(1);
  const int64_t regions = subsets.size(0);
  const int64_t k = subsets.size(1);
  at::Tensor out = at::empty({n, regions, 6}, mesh.options());
  const float* lm = mesh.data_ptr<float>();
  const int64_t* sub = subsets.data_ptr<int64_t>();
  const int64_t* li = left.data_ptr<int64_t>();
  const int64_t* ri = right.data_ptr<int64_t>();
  float* m = out.data_ptr<float>();
  for (int64_t b = 0; b < n; ++b) {
    const float* xyz = lm + b * points * 3;
    for (int64_t r = 0; r < regions; ++r) {
      const float dx = xyz[ri[r] * 3] * to_feature - xyz[li[r] * 3] * to_feature;
      const float dy = xyz[ri[r] * 3 + 1] * to_feature - xyz[li[r] * 3 + 1] * to_feature;
      const float rot = 0.0f - std::atan2(dy, dx);
      const float c = std::cos(rot);
      const float s = std::sin(rot);
      float xmin = 0, xmax = 0, ymin = 0, ymax = 0;
      for (int64_t j = 0; j < k; ++j) {
        const int64_t idx = sub[r * k + j];
        const float x = xyz[idx * 3] * to_feature;
        const float y = xyz[idx * 3 + 1] * to_feature;
        const float rx = x * c - y * s;
        const float ry = x * s + y * c;
        if (j == 0 || rx < xmin) xmin = rx;
        if (j == 0 || rx > xmax) xmax = rx;
        if (j == 0 || ry < ymin) ymin = ry;
        if (j == 0 || ry > ymax) ymax = ry;
      }
      const float mx = (xmin + xmax) / 2;
      const float my = (ymin + ymax) / 2;
      const float cx = mx * c + my * s;
      const float cy = -mx * s + my * c;
      const float sx = scale * (xmax - xmin) / out_size;
      const float sy = scale * (ymax - ymin) / out_size;
      const float a00 = c * sx, a01 = s * sy, a10 = -s * sx, a11 = c * sy;
      float* o = m + (b * regions + r) * 6;
      o[0] = a00;
      o[1] = a01;
      o[2] = cx - a00 * (out_size / 2) - a01 * (out_size / 2);
      o[3] = a10;
      o[4] = a11;
      o[5] = cy - a10 * (out_size / 2) - a11 * (out_size / 2);
    }
  }
  return out;
}

// TransformTensorBilinear v2 (models/mediapipe_ops.py) of (N*H*W, C) rows through (N, R, 6) matrices ->
// (N*out*out, R*C) rows, the R crops side by side per output position: t = M (u + 1/2, v + 1/2) - 1/2, zero
// where t leaves [0, W-1] x [0, H-1], else bilinear between the four neighbours (zero outside the map): each
// level's ``crop_rows`` (kernels.h), tasks (sample, crop, output row).
at::Tensor bilinear_crops(const at::Tensor& rows, const at::Tensor& matrices, int64_t in_size, int64_t out_size) {
  const int64_t c = rows.size(1);
  const int64_t n = matrices.size(0);
  const int64_t regions = matrices.size(1);
  TORCH_CHECK(rows.is_contiguous() && matrices.is_contiguous() && rows.size(0) == n * in_size * in_size,
              "hmvfas::attention_mesh: bad crop input");
  at::Tensor out = at::empty({n * out_size * out_size, regions * c}, rows.options());
  const hmvfas::CropArgs args{rows.data_ptr<float>(), matrices.data_ptr<float>(), out.data_ptr<float>(), c, in_size,
                              out_size, regions};
  const hmvfas::Kernels& k = K();
  // one task = one output row of one crop of one sample
  const int64_t grain = std::max<int64_t>(1, 8192 / std::max<int64_t>(1, out_size * c));
  at::parallel_for(0, n * regions * out_size, grain,
                   [&](int64_t begin, int64_t end) { k.crop_rows(args, begin, end); });
  return out;
}

std::tuple<at::Tensor, at::Tensor> attention_mesh(const at::Tensor& input, at::TensorList params,
                                                  at::IntArrayRef ints, c10::ArrayRef<double> scalars) {
  TORCH_CHECK(input.device().is_cpu() && input.scalar_type() == at::kFloat && input.dim() == 4 &&
                  input.size(1) == 3,
              "hmvfas::attention_mesh: input must be float32 CPU (N, 3, H, W)");
  TORCH_CHECK(scalars.size() == 3, "hmvfas::attention_mesh: expected 3 scalars");
  const std::vector<at::Tensor> tensors = params.vec();
  Program p{tensors, ints};
  TORCH_CHECK(p.i() == 3, "hmvfas::attention_mesh: unknown program version");
  p.fused = p.i() != 0;
  const int64_t n = input.size(0);
  const float to_feature = static_cast<float>(scalars[0]);
  const float crop_scale = static_cast<float>(scalars[1]);
  const float point_scale = static_cast<float>(scalars[2]);
  at::NoGradGuard no_grad;
  HV_PROFILE_START();
  // stem: TFLite 'SAME' pad, unbiased convolution, bias + PReLU on NHWC rows
  const at::Tensor& stem_w = p.t();
  const at::Tensor& stem_b = p.t();
  const at::Tensor& stem_slope = p.t();
  const int64_t pad_before = p.i();
  const int64_t pad_after = p.i();
  const int64_t stem_stride = p.i();
  const at::Tensor x = input.contiguous(at::MemoryFormat::ChannelsLast);
  // backbone, the feature map tapped after block ``feature_after``
  const int64_t blocks = p.i();
  const int64_t feature_after = p.i();
  const int64_t feature_size = p.i();
  std::vector<BlockRecord> recs;
  for (int64_t k = 0; k < blocks; ++k) recs.push_back(read_block(p));
  const bool fused_stem = p.fused && stem_w.size(0) == 16 && stem_w.size(1) == 3 && stem_w.size(2) == 3 &&
                          stem_w.size(3) == 3 && input.size(2) == input.size(3) && pad_before <= 1;
  at::Tensor h;
  at::Tensor features;
  if (fused_stem) {
    h = stem_rows(x.permute({0, 2, 3, 1}), stem_w, stem_b, stem_slope, stem_stride, pad_before);
  } else {
    const at::Tensor conv = at::conv2d(
        at::constant_pad_nd(x, {pad_before, pad_after, pad_before, pad_after}, 0.0), stem_w, {}, stem_stride);
    h = conv.permute({0, 2, 3, 1}).reshape({-1, conv.size(1)}).contiguous();
    bias_act_inplace(h, stem_b, stem_slope);
  }
  HV_MARK("stem");
  for (int64_t k = 0; k < blocks; ++k) {
    h = run_block(p, recs[k], h);
    if (k == feature_after) features = h;
  }
  TORCH_CHECK(features.defined() && features.size(0) == n * feature_size * feature_size,
              "hmvfas::attention_mesh: bad feature tap");
  // mesh head: blocks, reduce + PReLU, a narrow block; the mesh and the face flag off the narrow map
  h = run_blocks(p, h);
  h = run_linear_act(p, h);
  HV_MARK("mesh reduce");
  const at::Tensor narrow = run_block(p, h);
  const at::Tensor mesh = run_full_frame(p, narrow, n).view({n, -1, 3});  // contiguous (N, 468, 3)
  HV_MARK("mesh full frame");
  const at::Tensor flag = run_full_frame(p, narrow, n).view({n});
  HV_MARK("flag full frame");
  // the attention crops
  const at::Tensor& subsets = p.t();
  const at::Tensor& rot_left = p.t();
  const at::Tensor& rot_right = p.t();
  const int64_t crop_size = p.i();
  const at::Tensor matrices = crop_matrices(mesh, subsets, rot_left, rot_right, to_feature,
                                            static_cast<float>(crop_size), crop_scale);
  const int64_t regions = subsets.size(0);
  HV_MARK("crop matrices");
  at::Tensor rows = bilinear_crops(features, matrices, feature_size, crop_size);  // (N*P, R*C)
  HV_MARK("bilinear crops");
  // the sub-networks: R trunks side by side, their channels regrouped into S branches, then the S heads
  rows = run_stream_blocks(p, rows, regions);
  const at::Tensor& branch_channels = p.t();
  const int64_t streams = p.i();
  rows = run_stream_blocks(p, rows, streams, &branch_channels);
  const at::Tensor& red_w = p.t();  // (S, width, 32)
  const at::Tensor& red_b = p.t();
  const at::Tensor& red_slope = p.t();
  const int64_t reduced_width = red_w.size(2);
  const int64_t head_positions = rows.size(0) / n;
  at::Tensor reduced;
  if (p.fused && rows.is_contiguous() && red_slope.numel() == streams * reduced_width) {
    // each stream's rows one by one (``linear_rows``) into its column block
    reduced = at::empty({rows.size(0), streams * reduced_width}, rows.options());
    const at::Tensor w = red_w.contiguous();
    const int64_t width = red_w.size(1);
    for (int64_t s = 0; s < streams; ++s) {
      linear_rows(rows.data_ptr<float>() + s * width, rows.size(1), rows.size(0), w.select(0, s),
                  red_b.data_ptr<float>() + s * reduced_width, red_slope.data_ptr<float>() + s * reduced_width,
                  reduced.data_ptr<float>() + s * reduced_width, reduced.size(1));
    }
  } else {
    reduced = at::zeros({rows.size(0), streams * reduced_width}, rows.options());
    stream_accumulate(reduced, rows, red_w, head_positions);
    bias_act_inplace(reduced, red_b, red_slope);
  }
  HV_MARK("heads reduce");
  const at::Tensor narrowed = run_stream_blocks(p, reduced, streams);  // (N*P, S*32)
  const at::Tensor& fin_w = p.t();  // (S, P*32, widest)
  const at::Tensor& fin_b = p.t();  // (S, 1, widest)
  const int64_t positions = fin_w.size(1) / reduced_width;
  const at::Tensor flat = narrowed.view({n, positions, streams, reduced_width})
                              .permute({2, 0, 1, 3})
                              .reshape({streams, n, positions * reduced_width});
  // (S, N, widest): one row per sample and stream, each sample through the call of a batch of one (fused: each
  // row alone through ``linear_rows``)
  at::Tensor heads;
  if (p.fused && fin_w.is_contiguous() && fin_b.is_contiguous()) {
    heads = at::empty({streams, n, fin_w.size(2)}, flat.options());
    const std::vector<float> identity(fin_w.size(2), 1.0f);  // PReLU slope 1: no activation
    for (int64_t s = 0; s < streams; ++s) {
      const at::Tensor xs = flat.select(0, s);
      linear_rows(xs.data_ptr<float>(), xs.size(1), n, fin_w.select(0, s), fin_b.data_ptr<float>() + s * fin_w.size(2),
                  identity.data(), heads.data_ptr<float>() + s * n * fin_w.size(2), fin_w.size(2));
    }
  } else if (n == 1) {
    heads = at::baddbmm(fin_b, flat, fin_w);
  } else {
    heads = at::empty({streams, n, fin_w.size(2)}, flat.options());
    for (int64_t b = 0; b < n; ++b) {
      heads.narrow(1, b, 1).copy_(at::baddbmm(fin_b, flat.narrow(1, b, 1).contiguous(), fin_w));
    }
  }
  HV_MARK("heads final");
  // each stream's points through its crop's matrix (TransformLandmarks, the translation scaled by
  // ``point_scale``) into the refined x, y table, then the merge: landmark j takes row sources[j]
  const at::Tensor& sources = p.t();  // (L,)
  const at::Tensor& lids = p.t();  // (2, K) mesh indices: z of the iris points
  const int64_t mesh_points = mesh.size(1);
  std::vector<int64_t> region_of(streams), points_of(streams), order(streams);
  for (int64_t s = 0; s < streams; ++s) region_of[s] = p.i();
  for (int64_t s = 0; s < streams; ++s) points_of[s] = p.i();
  for (int64_t s = 0; s < streams; ++s) order[s] = p.i();  // the streams' places in the x, y table
  TORCH_CHECK(p.ti == tensors.size() && p.ii == ints.size(), "hmvfas::attention_mesh: program not consumed");
  int64_t table_rows = mesh_points;
  std::vector<int64_t> offset(streams);
  for (int64_t q = 0; q < streams; ++q) {
    offset[order[q]] = table_rows;
    table_rows += points_of[order[q]];
  }
  const int64_t count = sources.size(0);
  const int64_t lid_count = lids.size(1);
  const int64_t widest = heads.size(2);
  at::Tensor landmarks = at::empty({n, count, 3}, input.options());
  std::vector<float> table(table_rows * 2);
  const float* mp = mesh.data_ptr<float>();  // contiguous: the head's product
  const float* hp = heads.data_ptr<float>();
  const float* mat = matrices.data_ptr<float>();
  const int64_t* src = sources.data_ptr<int64_t>();
  const int64_t* lid = lids.data_ptr<int64_t>();
  float* out = landmarks.data_ptr<float>();
  for (int64_t b = 0; b < n; ++b) {
    const float* mb = mp + b * mesh_points * 3;
    for (int64_t j = 0; j < mesh_points; ++j) {
      table[2 * j] = mb[3 * j];
      table[2 * j + 1] = mb[3 * j + 1];
    }
    for (int64_t s = 0; s < streams; ++s) {
      const float* m = mat + (b * regions + region_of[s]) * 6;
      const float* pts = hp + (s * n + b) * widest;
      float* t = table.data() + 2 * offset[s];
      for (int64_t j = 0; j < points_of[s]; ++j) {
        const float px = pts[2 * j];
        const float py = pts[2 * j + 1];
        t[2 * j] = m[0] * px + m[1] * py + m[2] * point_scale;
        t[2 * j + 1] = m[3] * px + m[4] * py + m[5] * point_scale;
      }
    }
    float iris_z[2];
    for (int e = 0; e < 2; ++e) {
      float sum = 0;
      for (int64_t j = 0; j < lid_count; ++j) sum += mb[3 * lid[e * lid_count + j] + 2];
      iris_z[e] = sum / static_cast<float>(lid_count);
    }
    const int64_t iris_points = (count - mesh_points) / 2;
    float* ob = out + b * count * 3;
    for (int64_t j = 0; j < count; ++j) {
      const int64_t row = src[j];
      ob[3 * j] = table[2 * row];
      ob[3 * j + 1] = table[2 * row + 1];
      ob[3 * j + 2] = j < mesh_points ? mb[3 * j + 2] : iris_z[(j - mesh_points) / iris_points];
    }
  }
  HV_MARK("merge");
  return {landmarks, flag};
}

}  // namespace

// ---- the operators' entry points (ops.h; registered in register.cpp)

namespace hmvfas {

at::Tensor op_depthwise3x3(const at::Tensor& rows, const at::Tensor& taps, const at::Tensor& bias, int64_t size,
                           int64_t stride, int64_t pad_before, int64_t out_size) {
  return depthwise3x3(rows, taps, bias, size, stride, pad_before, out_size);
}

at::Tensor& op_bias_prelu_(at::Tensor& x, const at::Tensor& bias, const at::Tensor& slope) {
  return bias_prelu_(x, bias, slope);
}

at::Tensor op_blaze_block(at::Tensor& rows, const at::Tensor& taps, const at::Tensor& dw_bias,
                          const at::Tensor& pw_weight, const at::Tensor& pw_bias, const at::Tensor& slope, int64_t size,
                          int64_t stride, int64_t pad_before, int64_t positions, bool accumulate) {
  return blaze_block(rows, taps, dw_bias, pw_weight, pw_bias, slope, size, stride, pad_before, positions, accumulate);
}

at::Tensor op_iris_block(at::Tensor& rows, const at::Tensor& reduce_weight, const at::Tensor& reduce_bias,
                         const at::Tensor& reduce_slope, const at::Tensor& taps, const at::Tensor& dw_bias,
                         const at::Tensor& expand_weight, const at::Tensor& expand_bias, const at::Tensor& slope,
                         int64_t size, bool down, int64_t reduce_positions, int64_t expand_positions, bool accumulate) {
  return iris_block(rows, reduce_weight, reduce_bias, reduce_slope, taps, dw_bias, expand_weight, expand_bias, slope,
                    size, down, reduce_positions, expand_positions, accumulate);
}

at::Tensor op_fused_blaze_block(const at::Tensor& rows, const at::Tensor& taps, const at::Tensor& dw_bias,
                                const at::Tensor& pw_weight, const at::Tensor& pw_bias, const at::Tensor& slope,
                                int64_t size, int64_t stride, int64_t pad_before) {
  return fused_blaze_block_op(rows, taps, dw_bias, pw_weight, pw_bias, slope, size, stride, pad_before);
}

std::tuple<at::Tensor, at::Tensor> op_attention_mesh(const at::Tensor& input, at::TensorList params,
                                                     at::IntArrayRef ints, c10::ArrayRef<double> scalars) {
  return attention_mesh(input, params, ints, scalars);
}

std::string op_runnable_isas() { return runnable_isas(); }

std::string op_select_isa(const std::string& level) { return select_isa(level); }

}  // namespace hmvfas
