// What the kernels need from CUDA beyond the shared headers, in one place, so
// that kernels.cuh also compiles as plain C++ under the CPU emulation used by
// .ci/cuda_emu (which pre-includes its emu.h and defines
// TORCHMPM_CUDA_EMULATION: __global__, threadIdx, __syncthreads, atomicAdd ...
// become std::thread / std::barrier / std::atomic_ref equivalents).
#pragma once

#if defined(TORCHMPM_CUDA_EMULATION)
#ifndef TORCHMPM_CUDA_EMU_H
#error "the CUDA emulation build must pre-include .ci/cuda_emu/emu.h"
#endif
// Dynamic shared memory of the running block.
#define TMPM_SHARED_BYTES(name) unsigned char* name = ::tmpm_emu::shared_bytes()
#else
#include <cuda_runtime.h>
#define TMPM_SHARED_BYTES(name) extern __shared__ __align__(16) unsigned char name[]
#endif
