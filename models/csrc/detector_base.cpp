// The detector's portable kernels: 4-float vectors (SSE2 on the x86-64 baseline, NEON on aarch64), the
// compiler's default target; see detector.h.
#include "detector.h"

#define DT_WIDTH 4
#define DT_ACC 12
#define DT_OBMAX 4
#define DT_GMAX 6
#define DT_DWP 2
#define DT_DWCHUNK 4
#if defined(__x86_64__)
#define DT_LEVEL "x86-64"
#elif defined(__aarch64__)
#define DT_LEVEL "armv8-a"
#else
#define DT_LEVEL "generic"
#endif
#define DT_TABLE detector_portable
#include "detector_impl.h"
