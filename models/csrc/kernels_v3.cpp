// The kernels for x86-64-v3 (AVX2 + FMA: 8-float vectors, 16 ymm registers: at most 12 accumulators live, so
// that the broadcasts and weight vectors fit beside them without spilling); see kernels.h.
#include "kernels.h"

#if defined(__x86_64__)
#define HV_WIDTH 8
#define HV_DW_CHUNK 4
#define HV_DW_POS 2
#define HV_DW_ACC 6  // two interior positions x three chains of one vector (12 spilled the tap pointers)
#define HV_PW_ACC 12
#define HV_PW_GMAX 6
#define HV_LEVEL "x86-64-v3"
#define HV_TABLE kernels_x86_64_v3
#pragma GCC target("arch=x86-64-v3")
#include "kernels_impl.h"
#endif
