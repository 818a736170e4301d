// hmvfas::blazeface - the BlazeFace short-range detector (models/blazeface.py) in one dispatch from a packed
// program (models/blazeface_native.py): the 5x5/2 stem, the 16 BlazeBlocks and the four 1x1 heads, each layer on
// the detector kernels of the active ISA level (detector.h: the level the other native kernels run at,
// ``select_isa``), one sample at a time (its maps stay in L2), so the per-operator Python and dispatch cost of
// the eager module (~60 operators) is paid once. Same arithmetic as the eager module up to float summation order
// (tests/test_blazeface_native.py); a sample's outputs never depend on its batch.
//
// Program (version 1): one float32 tensor of weights (one argument instead of ~70: the dispatcher boxes each
// tensor of a list) holding the arrays below one after another, each starting on a 64-byte boundary (its size
// rounded up to kAlign floats), and a list of ints, both read in order: ints version, lane (kDetectorLane), input
// size, block count; arrays stem weight (75, 24) in (ki, kj, c) x out order and bias (24); per block arrays
// depthwise taps (9, cinp), depthwise bias (cinp), 1x1 weight (cinp, coutp), 1x1 bias (coutp) and ints cin,
// cinp, coutp, size, stride, pad before; then ints head count and per head ints the block it reads, its input
// channels, anchors per cell, the first anchor's index and arrays weight (cin, coutp), bias (coutp), whose
// columns are the regressors (anchors x 16) then the classifier logits (anchors), zero-padded to coutp.

#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <ATen/Parallel.h>
#include <c10/util/Exception.h>

#include <algorithm>
#include <cstdint>
#ifdef HMVFAS_DETECTOR_PROFILE
#include <chrono>
#include <cstdio>
#endif
#include <string>
#include <tuple>
#include <vector>

#include "detector.h"
#include "ops.h"

namespace {

constexpr int64_t kVersion = 1;
constexpr int64_t kAlign = 16;  // floats
constexpr int64_t kCoords = 16;

const hmvfas::DetectorKernels& detector_table() {
  const std::string level = hmvfas::op_select_isa("");
#if defined(__x86_64__)
  if (level == hmvfas::detector_x86_64_v4().level) return hmvfas::detector_x86_64_v4();
  if (level == hmvfas::detector_x86_64_v3().level) return hmvfas::detector_x86_64_v3();
#endif
  return hmvfas::detector_portable();
}

struct Reader {
  const float* weights;
  int64_t size;
  at::IntArrayRef ints;
  int64_t wi = 0;
  size_t ii = 0;
  const float* t(int64_t numel) {
    TORCH_CHECK(wi + numel <= size, "hmvfas::blazeface: program has too few weights");
    const float* out = weights + wi;
    wi += (numel + kAlign - 1) / kAlign * kAlign;
    return out;
  }
  int64_t i() {
    TORCH_CHECK(ii < ints.size(), "hmvfas::blazeface: program has too few ints");
    return ints[ii++];
  }
};

struct Block {
  hmvfas::DetBlockArgs args;
  int64_t cinp, coutp, out_size;
};

struct Head {
  int64_t after, cin, anchors, first, coutp;
  const float* wt;
  const float* bias;
};

#ifdef HMVFAS_DETECTOR_PROFILE
// A debug build's wall time per phase (g++ -DHMVFAS_DETECTOR_PROFILE; never in a shipped build): 0 setup, 1 the
// stem, 2 + b block b, 2 + blocks + h head h, in us per sample, printed to stderr at exit.
struct Profile {
  static constexpr int kPhases = 24;
  double ns[kPhases] = {};
  int64_t samples = 0;
  ~Profile() {
    if (samples == 0) return;
    double total = 0;
    for (double v : ns) total += v;
    std::fprintf(stderr, "hmvfas::blazeface profile, %lld samples, us per sample:", static_cast<long long>(samples));
    for (int i = 0; i < kPhases; ++i) std::fprintf(stderr, " %d:%.1f", i, ns[i] / 1e3 / samples);
    std::fprintf(stderr, " total %.1f\n", total / 1e3 / samples);
  }
};
Profile g_profile;
struct Tick {
  std::chrono::steady_clock::time_point t = std::chrono::steady_clock::now();
  void lap(int phase) {
    const auto now = std::chrono::steady_clock::now();
    g_profile.ns[std::min(phase, Profile::kPhases - 1)] += std::chrono::duration<double, std::nano>(now - t).count();
    t = now;
  }
};
#define DET_TICK Tick tick
#define DET_LAP(i) tick.lap(i)
#else
#define DET_TICK
#define DET_LAP(i)
#endif

// Scratch that lives with its thread across calls, grown and never shrunk, 64-byte aligned (every value read is
// written first in the call): no ~1 MB allocation per frame, whose pages the kernel would fault in and zero
// again whenever the allocator has given them back (in the per_frame face step, between the other networks'
// allocations: ~15-40 page faults per frame).
float* thread_scratch(int64_t floats) {
  thread_local std::vector<float> buffer;
  if (static_cast<int64_t>(buffer.size()) < floats + kAlign) buffer.resize(floats + kAlign);
  const auto address = reinterpret_cast<std::uintptr_t>(buffer.data());
  return reinterpret_cast<float*>((address + 63) & ~static_cast<std::uintptr_t>(63));
}

int64_t padded(int64_t c) { return (c + hmvfas::kDetectorLane - 1) / hmvfas::kDetectorLane * hmvfas::kDetectorLane; }

std::tuple<at::Tensor, at::Tensor> blazeface(const at::Tensor& input, const at::Tensor& weights,
                                             at::IntArrayRef ints) {
  DET_TICK;
  TORCH_CHECK(weights.device().is_cpu() && weights.scalar_type() == at::kFloat && weights.dim() == 1 &&
                  weights.is_contiguous(),
              "hmvfas::blazeface: weights must be one contiguous float32 CPU vector");
  Reader p{weights.data_ptr<float>(), weights.numel(), ints};
  TORCH_CHECK(p.i() == kVersion, "hmvfas::blazeface: unknown program version");
  TORCH_CHECK(p.i() == hmvfas::kDetectorLane, "hmvfas::blazeface: program packed for another channel lane");
  const int64_t size = p.i();
  TORCH_CHECK(input.device().is_cpu() && input.scalar_type() == at::kFloat && input.dim() == 4 &&
                  input.size(1) == 3 && input.size(2) == size && input.size(3) == size && size % 2 == 0,
              "hmvfas::blazeface: input must be float32 CPU (N, 3, ", size, ", ", size, ")");
  const hmvfas::DetectorKernels& k = detector_table();
  const int64_t stem_out = size / 2;
  const float* stem_w = p.t(75 * 24);
  const float* stem_b = p.t(24);
  const int64_t count = p.i();
  TORCH_CHECK(count > 0, "hmvfas::blazeface: no blocks");
  std::vector<Block> blocks;
  int64_t map_size = stem_out, channels = 24, biggest = stem_out * stem_out * 24, scratch = 0;
  for (int64_t b = 0; b < count; ++b) {
    Block blk{};
    const int64_t cin = p.i();
    blk.cinp = p.i();
    blk.coutp = p.i();
    const int64_t bsize = p.i();
    const int64_t stride = p.i();
    const int64_t pad_before = p.i();
    TORCH_CHECK(blk.cinp == padded(cin) && blk.cinp == channels && bsize == map_size && (stride == 1 || stride == 2) &&
                    bsize % stride == 0 && pad_before >= 0 && pad_before <= 1 && blk.coutp % hmvfas::kDetectorLane == 0,
                "hmvfas::blazeface: block ", b, " does not fit the previous one");
    const float* taps = p.t(9 * blk.cinp);
    const float* dw_bias = p.t(blk.cinp);
    const float* wt = p.t(blk.cinp * blk.coutp);
    const float* pw_bias = p.t(blk.coutp);
    blk.args = hmvfas::DetBlockArgs{nullptr, nullptr, bsize, stride, pad_before, cin, taps, dw_bias, wt, pw_bias};
    blk.out_size = bsize / stride;
    map_size = blk.out_size;
    channels = blk.coutp;
    biggest = std::max(biggest, map_size * map_size * channels);
    scratch = std::max(scratch, blk.out_size * blk.cinp);
    blocks.push_back(blk);
  }
  const int64_t heads_count = p.i();
  std::vector<Head> heads;
  int64_t anchors_total = 0, head_scratch = 0;
  for (int64_t h = 0; h < heads_count; ++h) {
    Head hd{};
    hd.after = p.i();
    hd.cin = p.i();
    hd.anchors = p.i();
    hd.first = p.i();
    TORCH_CHECK(hd.after >= 0 && hd.after < count && hd.cin <= blocks[hd.after].coutp && hd.anchors > 0 &&
                    hd.first == anchors_total,
                "hmvfas::blazeface: bad head ", h);
    hd.coutp = padded(hd.anchors * (kCoords + 1));
    hd.wt = p.t(hd.cin * hd.coutp);
    hd.bias = p.t(hd.coutp);
    const int64_t side = blocks[hd.after].out_size;
    anchors_total += side * side * hd.anchors;
    head_scratch = std::max(head_scratch, side * side * hd.coutp);
    heads.push_back(hd);
  }
  TORCH_CHECK(p.wi == p.size && p.ii == ints.size(), "hmvfas::blazeface: program not consumed");

  const int64_t n = input.size(0);
  const at::Tensor x = input.contiguous(at::MemoryFormat::ChannelsLast);  // NHWC memory
  at::Tensor regressors = at::empty({n, anchors_total, kCoords}, input.options());
  at::Tensor logits = at::empty({n, anchors_total, 1}, input.options());
  // the maps of one sample (two ping-pong maps, the heads' rows) and each thread's depthwise row, uninitialised
  const int64_t threads = at::get_num_threads();
  float* ping = thread_scratch(2 * biggest + head_scratch + threads * scratch);
  float* pong = ping + biggest;
  float* head_out = pong + biggest;
  float* rows_scratch = head_out + head_scratch;
  const float* xp = x.data_ptr<float>();
  float* reg = regressors.data_ptr<float>();
  float* logit = logits.data_ptr<float>();
#ifdef HMVFAS_DETECTOR_PROFILE
  g_profile.samples += n;
#endif
  DET_LAP(0);
  for (int64_t s = 0; s < n; ++s) {
    const hmvfas::DetStemArgs stem{xp + s * size * size * 3, stem_w, stem_b, ping, size, stem_out, 1};
    at::parallel_for(0, stem_out, 4, [&](int64_t begin, int64_t end) { k.stem_rows(stem, begin, end); });
    DET_LAP(1);
    float* cur = ping;
    float* next = pong;
    for (int64_t b = 0; b < count; ++b) {
      Block& blk = blocks[b];
      blk.args.x = cur;
      blk.args.y = next;
      at::parallel_for(0, blk.out_size, 4, [&](int64_t begin, int64_t end) {
        float* drow = rows_scratch + at::get_thread_num() * scratch;
        const bool ok = k.block_rows(blk.cinp, blk.coutp, blk.args, begin, end, drow);
        TORCH_CHECK(ok, "hmvfas::blazeface: no kernel for block ", b, " (", blk.cinp, ", ", blk.coutp, ")");
      });
      std::swap(cur, next);
      DET_LAP(2 + static_cast<int>(b));
      for (const Head& hd : heads) {
        if (hd.after != b) continue;
        const int64_t positions = blk.out_size * blk.out_size;
        const hmvfas::DetLinearArgs lin{cur, hd.wt, hd.bias, head_out, hd.cin, blk.coutp, hd.coutp};
        at::parallel_for(0, positions, 16, [&](int64_t begin, int64_t end) {
          TORCH_CHECK(k.linear_rows(lin, begin, end), "hmvfas::blazeface: no kernel for a head of ", hd.coutp);
        });
        // anchor (position, a): regressors from columns a*16.., the logit from column anchors*16 + a
        float* rs = reg + (s * anchors_total + hd.first) * kCoords;
        float* ls = logit + s * anchors_total + hd.first;
        for (int64_t q = 0; q < positions; ++q) {
          const float* row = head_out + q * hd.coutp;
          std::copy(row, row + hd.anchors * kCoords, rs + q * hd.anchors * kCoords);
          std::copy(row + hd.anchors * kCoords, row + hd.anchors * (kCoords + 1), ls + q * hd.anchors);
        }
        DET_LAP(2 + static_cast<int>(count + (&hd - heads.data())));
      }
    }
  }
  return {regressors, logits};
}

}  // namespace

namespace hmvfas {

std::tuple<at::Tensor, at::Tensor> op_blazeface(const at::Tensor& input, const at::Tensor& weights,
                                                at::IntArrayRef ints) {
  return blazeface(input, weights, ints);
}

}  // namespace hmvfas
