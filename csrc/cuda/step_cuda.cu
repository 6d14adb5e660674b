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

ForwardOutputs mpm_step_forward_cuda(const at::Tensor& x, const at::Tensor& v, const at::Tensor& C,
                                     const at::Tensor& F, const at::Tensor& mass, const at::Tensor& volume,
                                     const at::Tensor& mu, const at::Tensor& lam,
                                     const c10::optional<at::Tensor>& actuation, double dx, double dt,
                                     at::IntArrayRef grid_res, at::ArrayRef<double> gravity, int64_t bound,
                                     double friction, int64_t material,
                                     const c10::optional<at::Tensor>& collider_params,
                                     const c10::optional<at::Tensor>& collider_data,
                                     const c10::optional<at::Tensor>& material_id,
                                     const c10::optional<at::Tensor>& plastic, const c10::optional<at::Tensor>& Jp,
                                     const c10::optional<at::Tensor>& viscosity, bool collider_impulse,
                                     const c10::optional<at::Tensor>& field,
                                     const c10::optional<at::Tensor>& field_friction,
                                     c10::optional<double> field_contact_distance) {
  return step_forward<CudaBackend>(x, v, C, F, mass, volume, mu, lam, actuation, dx, dt, grid_res, gravity, bound,
                                   friction, material, collider_params, collider_data, material_id, plastic, Jp,
                                   viscosity, collider_impulse, field, field_friction, field_contact_distance);
}

std::vector<at::Tensor> mpm_step_backward_cuda(
    const at::Tensor& grad_x, const at::Tensor& grad_v, const at::Tensor& grad_C, const at::Tensor& grad_F,
    const at::Tensor& x, const at::Tensor& v, const at::Tensor& C, const at::Tensor& F, const at::Tensor& mass,
    const at::Tensor& volume, const at::Tensor& mu, const at::Tensor& lam,
    const c10::optional<at::Tensor>& actuation, double dx, double dt, at::IntArrayRef grid_res,
    at::ArrayRef<double> gravity, int64_t bound, double friction, int64_t material,
    const c10::optional<at::Tensor>& collider_params, const c10::optional<at::Tensor>& collider_data,
    const c10::optional<at::Tensor>& material_id, const c10::optional<at::Tensor>& plastic,
    const c10::optional<at::Tensor>& Jp, const c10::optional<at::Tensor>& F_trial,
    const c10::optional<at::Tensor>& grad_Jp, const c10::List<bool>& needs_grad,
    const c10::optional<at::Tensor>& viscosity, const c10::optional<at::Tensor>& grad_impulse,
    const c10::optional<at::Tensor>& field, const c10::optional<at::Tensor>& field_friction,
    c10::optional<double> field_contact_distance) {
  return step_backward<CudaBackend>(grad_x, grad_v, grad_C, grad_F, x, v, C, F, mass, volume, mu, lam, actuation, dx,
                                    dt, grid_res, gravity, bound, friction, material, collider_params, collider_data,
                                    material_id, plastic, Jp, F_trial, grad_Jp, needs_grad, viscosity,
                                    grad_impulse, field, field_friction, field_contact_distance);
}

}  // namespace
}  // namespace gpu
}  // namespace torchmpm

TORCH_LIBRARY_IMPL(torchmpm, CUDA, m) {
  m.impl("mpm_step_forward", &torchmpm::gpu::mpm_step_forward_cuda);
  m.impl("mpm_step_backward", &torchmpm::gpu::mpm_step_backward_cuda);
}
