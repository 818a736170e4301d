// The detector's kernels for x86-64-v4 (AVX-512VL on 8-float ymm vectors with 32 registers: BlazeFace's channel
// counts are multiples of 8, not of 16, and on Zen 4 a 16-float FMA costs two 8-float ones; the 32 registers
// give larger register blocks than x86-64-v3's 16); see detector.h.
#include "detector.h"

#if defined(__x86_64__)
#define DT_WIDTH 8
#define DT_ACC 24
#define DT_OBMAX 6
#define DT_GMAX 8
#define DT_DWP 4
#define DT_DWCHUNK 6
#define DT_LEVEL "x86-64-v4"
#define DT_TABLE detector_x86_64_v4
#pragma GCC target("arch=x86-64-v4")
#include "detector_impl.h"
#endif
