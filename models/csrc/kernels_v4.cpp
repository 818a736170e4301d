// The kernels for x86-64-v4 (AVX-512: 16-float vectors, 32 zmm registers); see kernels.h.
#include "kernels.h"

#if defined(__x86_64__)
#define HV_WIDTH 16
#define HV_DW_CHUNK 8
#define HV_DW_POS 4
#define HV_DW_ACC 24
#define HV_PW_ACC 16
#define HV_PW_GMAX 8
#define HV_LEVEL "x86-64-v4"
#define HV_TABLE kernels_x86_64_v4
#pragma GCC target("arch=x86-64-v4")
#include "kernels_impl.h"
#endif
