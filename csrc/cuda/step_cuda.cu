// CUDA kernels of torchmpm::mpm_step_forward / mpm_step_backward (schemas in
// ops.cpp), registered for the CUDA dispatch key. This file is the op glue only
// (argument checks, outputs, device guard, dtype/dim dispatch: glue.h); the
// kernels are in kernels.cuh, their sequence in pipeline.cuh, compiled per dtype
// in step_cuda_float.cu / step_cuda_double.cu.
//
// Per step: bin particles by tile (keys + histogram, cub exclusive scan, the
// occupied-tile list, a stable cub radix sort), one device->host copy of the
// out-of-grid count (the only sync; skipped during CUDA-graph capture or with
// TORCHMPM_CUDA_SKIP_GRID_CHECK=1), then P2G as a per-tile gather into halo
// buffers and G2P from the halos rebuilt in shared memory: deterministic, no
// atomics in P2G. Everything runs on the current stream, scratch comes from the
// caching allocator.
#include <c10/cuda/CUDAGuard.h>
#include <torch/library.h>

#include "glue.h"
#include "step_cuda.h"

namespace torchmpm {
namespace gpu {
namespace {

struct CudaBackend {
  using Guard = c10::cuda::CUDAGuard;

  static void check_device(const at::Tensor& x) {
    TORCH_CHECK(x.is_cuda(), "torchmpm: the CUDA kernels got tensors on ", x.device());
  }

  template <typename T, int D>
  static void forward(const StepParams<T>& p, const StepArgs& a, const ForwardIO<T>& io,
                      const at::TensorOptions& opts) {
    cuda_forward<T, D>(p, a, io, opts);
  }

  template <typename T, int D>
  static void backward(const StepParams<T>& p, const StepArgs& a, const BackwardIO<T>& io,
                       const at::TensorOptions& opts) {
    cuda_backward<T, D>(p, a, io, opts);
  }
};

}  // namespace
}  // namespace gpu
}  // namespace torchmpm

// The glue's templates themselves are the kernels: their parameters are the schemas'.
TORCH_LIBRARY_IMPL(torchmpm, CUDA, m) {
  m.impl("mpm_step_forward", &torchmpm::gpu::step_forward<torchmpm::gpu::CudaBackend>);
  m.impl("mpm_step_backward", &torchmpm::gpu::step_backward<torchmpm::gpu::CudaBackend>);
}
