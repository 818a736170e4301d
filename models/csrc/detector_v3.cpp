// The detector's kernels for x86-64-v3 (AVX2 + FMA: 8-float vectors, 16 ymm registers: at most 12 accumulators
// live beside the weight vectors and the broadcast); see detector.h.
#include "detector.h"

#if defined(__x86_64__)
#define DT_WIDTH 8
#define DT_ACC 12
#define DT_OBMAX 4
#define DT_GMAX 6
#define DT_DWP 4
#define DT_DWCHUNK 3
#define DT_LEVEL "x86-64-v3"
#define DT_TABLE detector_x86_64_v3
#pragma GCC target("arch=x86-64-v3")
#include "detector_impl.h"
#endif
