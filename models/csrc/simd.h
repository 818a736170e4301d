// The vector type and the helpers both kernel families share (kernels_impl.h: the meshes' loops; detector_impl.h:
// BlazeFace's), compiled into each level's translation unit: the including header defines HV_SIMD_WIDTH (floats
// per vector) before including it, after its .cpp has set the level's target. Internal linkage only, as the
// loops that use it (no function compiled for a wider level can reach a narrower one through the linker).
#pragma once

#include <cstdint>

namespace {

constexpr int W = HV_SIMD_WIDTH;
typedef float vf __attribute__((vector_size(W * 4)));

inline vf ld(const float* p) {
  vf v;
  __builtin_memcpy(&v, p, sizeof(vf));
  return v;
}
inline void st(float* p, vf v) { __builtin_memcpy(p, &v, sizeof(vf)); }
inline vf zero_v() { return vf{}; }
inline vf vmax(vf a, vf b) { return a > b ? a : b; }
constexpr int cmin(int a, int b) { return a < b ? a : b; }

// acc[g][q] += x[g * ldx] * w[q] for one input channel: G broadcasts x OB weight vectors. The loop nest keeps
// the fewer of the two live beside the G x OB accumulators (G broadcasts and one weight vector, or OB weight
// vectors and one broadcast), so that a block fits the register file (16 ymm on x86-64-v3: 12 + 3 + 1).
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

}  // namespace
