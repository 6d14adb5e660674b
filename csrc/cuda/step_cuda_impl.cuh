// Definitions of cuda_forward / cuda_backward; included only by the
// per-dtype instantiation files.
#pragma once

#include <c10/cuda/CUDAGuard.h>

#include "cuda_dev.cuh"
#include "pipeline.cuh"
#include "step_cuda.h"

namespace torchmpm {
namespace gpu {

template <typename T, int D>
void cuda_forward(const StepParams<T>& p, const StepArgs& a, const ForwardIO<T>& io, const at::TensorOptions& opts) {
  CudaDev dev = CudaDev::current();
  run_forward<T, D>(dev, p, a, io, opts);
}

template <typename T, int D>
void cuda_backward(const StepParams<T>& p, const StepArgs& a, const BackwardIO<T>& io,
                   const at::TensorOptions& opts) {
  CudaDev dev = CudaDev::current();
  run_backward<T, D>(dev, p, a, io, opts);
}

}  // namespace gpu
}  // namespace torchmpm

#define TORCHMPM_INSTANTIATE_CUDA_STEP(T, D)                                                                 \
  template void torchmpm::gpu::cuda_forward<T, D>(const torchmpm::StepParams<T>&, const torchmpm::StepArgs&, \
                                                  const torchmpm::gpu::ForwardIO<T>&, const at::TensorOptions&); \
  template void torchmpm::gpu::cuda_backward<T, D>(const torchmpm::StepParams<T>&, const torchmpm::StepArgs&, \
                                                   const torchmpm::gpu::BackwardIO<T>&, const at::TensorOptions&);
