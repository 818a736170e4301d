// The portable kernels: 4-float vectors (SSE2 on the x86-64 baseline, NEON on aarch64, scalar code from the
// compiler elsewhere), the compiler's default target; see kernels.h.
#include "kernels.h"

#define HV_WIDTH 4
#define HV_DW_CHUNK 4
#define HV_DW_POS 1
#define HV_DW_ACC 12
#define HV_PW_ACC 12
#define HV_PW_GMAX 6
#if defined(__x86_64__)
#define HV_LEVEL "x86-64"
#elif defined(__aarch64__)
#define HV_LEVEL "armv8-a"
#else
#define HV_LEVEL "generic"
#endif
#define HV_TABLE kernels_portable
#include "kernels_impl.h"
