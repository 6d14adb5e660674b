// Portability macros: every header under csrc/include is compiled by g++ for the
// CPU kernels and by nvcc for the CUDA kernels, so device math is written once.
#pragma once

#if defined(__CUDACC__) || defined(__HIPCC__)
#define TORCHMPM_HOST_DEVICE __host__ __device__
#define TORCHMPM_INLINE __forceinline__
#else
#define TORCHMPM_HOST_DEVICE
#define TORCHMPM_INLINE inline
#endif

#define TMPM_HD TORCHMPM_HOST_DEVICE TORCHMPM_INLINE

// Full unrolling of the stencil loops on the device, where a rolled loop indexes
// the weights through local memory. g++ unrolls these at -O3 by itself.
#if defined(__CUDACC__)
#define TMPM_UNROLL _Pragma("unroll")
#else
#define TMPM_UNROLL
#endif

#include <cmath>

namespace torchmpm {
// Overloads for float and double on host and device; plain ::log(float) would
// silently compute in double on the host.
using std::fabs;
using std::floor;
using std::log;
using std::sqrt;
}  // namespace torchmpm
