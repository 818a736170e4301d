// The BlazeFace detector's kernels on raw float pointers, one table per instruction-set level (like kernels.h;
// detector_impl.h holds the loops once, detector_v4.cpp / detector_v3.cpp / detector_base.cpp compile them for
// their level). blazeface.cpp (the ``hmvfas::blazeface`` program) picks the table of the level the mesh kernels
// run at (``select_isa``).
//
// Every activation map is NHWC with its channels zero-padded to a multiple of ``kDetectorLane`` (8: BlazeFace's
// 24-96 channels need at most 4 pad channels then, and every level's vector, 8 or 4 floats, divides it; padded
// weights, biases and taps are zero, so padded channels stay exactly zero through ReLU). Each output element
// is summed in one fixed order (bias, skip, then the taps or the input channels in ascending order), whatever
// the batch, the position's place in a register block or the thread: a sample's outputs are the same bits alone
// and in a batch, on each level.

#pragma once

#include <cstdint>

namespace hmvfas {

constexpr int64_t kDetectorLane = 8;

// A BlazeBlock (3x3 depthwise, 1x1 product, skip: identity or 2x2/2 max-pool, zero-padded in channels, bias,
// ReLU) fused per output row of one sample: tasks = output rows [begin, end).
struct DetBlockArgs {
  const float* x;  // (size*size, cinp)
  float* y;  // (out*out, coutp)
  int64_t size, stride, pad_before;
  int64_t cin;  // real input channels: the 1x1 product's sum runs over these
  const float* taps;  // (9, cinp)
  const float* dw_bias;  // (cinp)
  const float* wt;  // (cinp, coutp): the 1x1 weight transposed, zero-padded
  const float* pw_bias;  // (coutp)
};

// The 5x5/2 stem of one (S, S, 3) NHWC sample to 24 channels (TFLite 'SAME': pad 1 before, 2 after), bias +
// ReLU: tasks = output rows.
struct DetStemArgs {
  const float* x;
  const float* wt;  // (75, 24): (ki, kj, input channel) -> outputs
  const float* bias;  // (24)
  float* y;  // (out*out, 24)
  int64_t size, out_size, pad_before;
};

// y[r] = bias + x[r] @ wt for rows r in [begin, end) (no activation): wt (cinp, coutp), the sum over ``cin``.
struct DetLinearArgs {
  const float* x;
  const float* wt;
  const float* bias;
  float* y;
  int64_t cin, ldx, coutp;
};

struct DetectorKernels {
  const char* level;
  // false when (cinp, coutp) has no kernel; ``scratch``: out_size * cinp floats
  bool (*block_rows)(int64_t cinp, int64_t coutp, const DetBlockArgs&, int64_t begin, int64_t end, float* scratch);
  void (*stem_rows)(const DetStemArgs&, int64_t begin, int64_t end);
  // false when coutp has no kernel
  bool (*linear_rows)(const DetLinearArgs&, int64_t begin, int64_t end);
};

const DetectorKernels& detector_portable();
#if defined(__x86_64__)
const DetectorKernels& detector_x86_64_v3();
const DetectorKernels& detector_x86_64_v4();
#endif

}  // namespace hmvfas
