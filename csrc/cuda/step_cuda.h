// Entry points of the CUDA step, one explicit instantiation per dtype in
// step_cuda_float.cu / step_cuda_double.cu (so nvcc compiles them in parallel
// and step_cuda.cu, the op glue, has no device code).
#pragma once

#include <ATen/core/Tensor.h>

#include "../step_host.h"
#include "io.h"

namespace torchmpm {
namespace gpu {

template <typename T, int D>
void cuda_forward(const StepParams<T>& p, const StepArgs& a, const ForwardIO<T>& io, const at::TensorOptions& opts);

template <typename T, int D>
void cuda_backward(const StepParams<T>& p, const StepArgs& a, const BackwardIO<T>& io,
                   const at::TensorOptions& opts);

}  // namespace gpu
}  // namespace torchmpm
