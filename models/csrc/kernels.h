// The inner loops of the native face kernels on raw float pointers, one table per instruction-set level.
//
// kernels_impl.h holds the loops once, written on GCC vector types of HV_WIDTH floats with register blocking
// sized by HV_ACC (accumulator vectors a loop may keep live); kernels_v4.cpp (AVX-512: 16 floats, 32 zmm),
// kernels_v3.cpp (AVX2 + FMA: 8 floats, 16 ymm) and kernels_base.cpp (the portable baseline: 4 floats, SSE2 on
// x86-64, NEON on aarch64) compile it each for their level (a ``#pragma GCC target`` after the includes), so one
// library carries every level. face_ops.cpp (ATen, the operators, threading, baseline flags) picks a table at
// load from the CPU's features (``__builtin_cpu_supports``) and never calls a level the CPU cannot run; the
// tables hold only functions of their own translation unit (anonymous namespace: no inline function compiled
// for a wider level can be shared with a narrower one through the linker).
//
// Every output element is summed in one fixed order (bias, skip, then the taps or the input channels in
// ascending order), whatever the batch, the position's place in a register block or the thread: a sample's
// result is the same bits alone and in a batch, on each level.

#pragma once

#include <cstdint>

namespace hmvfas {

// 3x3 depthwise convolution on NHWC rows: tasks (sample, output row) in [begin, end).
struct DepthwiseArgs {
  const float* x;  // (N*size*size, c)
  const float* taps;  // (9, c)
  const float* bias;  // (c)
  float* y;  // (N*out*out, c)
  int64_t c, size, stride, pad_before, out_size;
};

// A BlazeBlock fused per output row (depthwise 3x3, 1x1 product, skip, bias, PReLU): tasks (sample, output row).
struct FusedArgs {
  const float* x;
  float* y;
  int64_t size, stride, pad_before;
  const float* taps;  // (9, ldt)
  const float* dw_bias;
  const float* wt;  // (cin, cout): the 1x1 weight transposed
  const float* pw_bias;
  const float* slope;
  int64_t ldx, ldy, ldt;  // row strides in floats
};

// The 16-channel 3x3 stem of (N, S, S, 3) NHWC pixels, bias + PReLU: tasks (sample, output row).
struct StemArgs {
  const float* x;
  const float* wt;  // (27, 16): (tap, input channel) -> 16 outputs
  const float* bias;  // (16)
  const float* slope;  // (16)
  float* y;
  int64_t size, out_size, stride, pad_before, j_first, j_last;
};

// y[r] = act(bias + x[r] @ wt) for rows r in [begin, end): wt (k, o) row-major, ``slope`` per output (PReLU).
struct LinearArgs {
  const float* x;
  const float* wt;
  const float* bias;
  const float* slope;
  float* y;
  int64_t k, o, ldx, ldy;
};

// The attention crops (TransformTensorBilinear v2) of (N*S*S, c) NHWC maps through (N, R, 6) affine matrices into
// (N*out*out, R*c) rows, the R crops side by side per output position: tasks (sample, region, output row). A
// crop point t = M (u + 1/2, v + 1/2) - 1/2 is zero outside [0, S-1]^2, else the bilinear sum of its (up to) four
// neighbours inside the map, in the order (x0, y0), (x0 + 1, y0), (x0, y0 + 1), (x0 + 1, y0 + 1). Compiled
// without contracted multiply-adds: every level samples the same points and writes the same bits.
struct CropArgs {
  const float* x;
  const float* matrices;  // (N, R, 6): a00, a01, tx, a10, a11, ty
  float* y;
  int64_t c, in_size, out_size, regions;
};

struct Kernels {
  const char* level;  // "x86-64-v4", "x86-64-v3", "x86-64" (or "armv8-a", "generic": the portable one)
  void (*depthwise_rows)(const DepthwiseArgs&, int64_t begin, int64_t end);
  // x = PReLU(x + bias) in place on rows [begin, end) of (M, c)
  void (*bias_act_rows)(float* x, const float* bias, const float* slope, int64_t c, int64_t begin, int64_t end);
  // false when (cin, cout) has no fused form; ``scratch``: max(out_size, 64) * cin floats
  bool (*fused_rows)(int64_t cin, int64_t cout, const FusedArgs&, int64_t begin, int64_t end, float* scratch);
  void (*stem_rows)(const StemArgs&, int64_t begin, int64_t end);
  void (*linear_rows)(const LinearArgs&, int64_t begin, int64_t end);
  void (*crop_rows)(const CropArgs&, int64_t begin, int64_t end);
};

const Kernels& kernels_portable();
#if defined(__x86_64__)
const Kernels& kernels_x86_64_v3();
const Kernels& kernels_x86_64_v4();
#endif

}  // namespace hmvfas
