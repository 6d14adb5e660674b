// The op functions of the CUDA backend, argument handling only: the same checks,
// output allocation and needs_grad handling as mpm_step_forward_cpu /
// mpm_step_backward_cpu (cpu/step_cpu.cpp), then Backend::forward<T, D> /
// Backend::backward<T, D>. Templated on the backend so that the CPU emulation
// of the CUDA kernels (.ci/cuda_emu) goes through exactly this code too.
//
// Backend provides: a Guard type constructible from a c10::Device,
// check_device(x), and static templates forward<T, D>(p, args, ForwardIO, opts)
// and backward<T, D>(p, args, BackwardIO, opts).
#pragma once

#include <ATen/Dispatch.h>
#include <ATen/core/List.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/empty_like.h>
#include <c10/util/Exception.h>

#include <climits>
#include <tuple>
#include <vector>

#include "../step_host.h"
#include "io.h"

namespace torchmpm {
namespace gpu {

inline void check_sizes(int64_t B, int64_t N) {
  TORCH_CHECK(B * N < INT_MAX, "torchmpm: the CUDA kernels take fewer than 2^31 particles in all, got B*N = ",
              B * N);
}

template <typename Backend>
ForwardOutputs step_forward(const at::Tensor& x, const at::Tensor& v, const at::Tensor& C, const at::Tensor& F,
                            const at::Tensor& mass, const at::Tensor& volume, const at::Tensor& mu,
                            const at::Tensor& lam, const c10::optional<at::Tensor>& actuation, double dx, double dt,
                            at::IntArrayRef grid_res, at::ArrayRef<double> gravity, int64_t bound, double friction,
                            int64_t material, const c10::optional<at::Tensor>& collider_params,
                            const c10::optional<at::Tensor>& collider_data,
                            const c10::optional<at::Tensor>& material_id, const c10::optional<at::Tensor>& plastic,
                            const c10::optional<at::Tensor>& Jp, const c10::optional<at::Tensor>& viscosity,
                            bool collider_impulse, const c10::optional<at::Tensor>& field,
                            const c10::optional<at::Tensor>& field_friction,
                            c10::optional<double> field_contact_distance) {
  const int D = check_step_inputs(x, v, C, F, mass, volume, mu, lam, actuation);
  check_colliders(collider_params, collider_data, x);
  check_material_inputs(x, material, material_id, plastic, Jp);
  check_viscosity(x, viscosity);
  const int K = check_fields(x, field, field_friction, field_contact_distance);
  const DenseParameters dense(mass, volume, mu, lam, material_id, plastic, Jp, viscosity);
  Backend::check_device(x);
  typename Backend::Guard guard(x.device());
  const StepArgs a = step_args(dx, dt, grid_res, gravity, bound, friction, material);
  ForwardOutputs out = forward_outputs(x, v, C, F, dense.Jp, material_path(material),
                                       impulse_colliders(collider_impulse, collider_params));
  if (x.size(1) == 0) return out;
  check_sizes(x.size(0), x.size(1));
  const bool has_act = actuation.has_value() && actuation->defined();
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "mpm_step_forward_cuda", [&] {
    auto p = make_params<scalar_t>(a, D, x.size(0), x.size(1), has_act, given(viscosity));
    p.colliders = collider_set<scalar_t>(collider_params, collider_data);
    ForwardIO<scalar_t> io;
    io.in = step_inputs<scalar_t>(x, v, C, F, dense.mass, dense.volume, dense.mu, dense.lam, actuation,
                                  dense.material_id, dense.plastic, dense.Jp, dense.viscosity);
    auto ptr = [](at::Tensor& t) { return t.numel() ? t.data_ptr<scalar_t>() : nullptr; };
    io.out = StateOut<scalar_t>{ptr(std::get<0>(out)), ptr(std::get<1>(out)), ptr(std::get<2>(out)),
                                ptr(std::get<3>(out)), ptr(std::get<5>(out)), ptr(std::get<4>(out))};
    io.impulse = ptr(std::get<6>(out));
    if (K > 1)
      io.fields = FieldsIO<scalar_t>{field->data_ptr<int32_t>(),
                                     field_contact<scalar_t>(*field_friction, field_contact_distance)};
    if (D == 2)
      Backend::template forward<scalar_t, 2>(p, a, io, x.options());
    else
      Backend::template forward<scalar_t, 3>(p, a, io, x.options());
  });
  return out;
}

template <typename Backend>
std::vector<at::Tensor> step_backward(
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
  const int D = check_step_inputs(x, v, C, F, mass, volume, mu, lam, actuation);
  check_colliders(collider_params, collider_data, x);
  const int K = check_fields(x, field, field_friction, field_contact_distance);
  const bool with_grad_impulse = check_grad_impulse(grad_impulse, collider_params, x);
  Backend::check_device(x);
  typename Backend::Guard guard(x.device());
  const int64_t B = x.size(0), N = x.size(1);
  const bool has_act = actuation.has_value() && actuation->defined();
  const GradMask need = backward_mask(grad_x, grad_v, grad_C, grad_F, x, actuation, material, material_id, plastic,
                                      Jp, F_trial, grad_Jp, needs_grad, viscosity);
  const DenseParameters dense(mass, volume, mu, lam, material_id, plastic, Jp, viscosity);
  const StepArgs a = step_args(dx, dt, grid_res, gravity, bound, friction, material);
  const bool need_colliders = collider_grad_needed(needs_grad, collider_params);
  std::vector<at::Tensor> out =
      backward_outputs(need, x, v, C, F, dense.mass, dense.volume, dense.mu, dense.lam, actuation, collider_params,
                       need_colliders, dense.plastic, dense.Jp, dense.viscosity);
  if (needs_grad.size() == 14)
    out.push_back(field_friction_grad_output(needs_grad, x, field_friction, plain_empty_like));
  at::Tensor &gx = out[0], &gv = out[1], &gC = out[2], &gF = out[3], &gm = out[4], &gV = out[5], &gmu = out[6],
             &glam = out[7], &gS = out[8], &gcol = out[9], &gq = out[10], &gJp = out[11], &geta = out[12];
  if (N == 0) return out;
  check_sizes(B, N);
  const bool with_grad_Jp = given(grad_Jp) && grad_Jp->numel() > 0;
  const bool on_material_path = material_path(material);
  if (!on_material_path && need.Jp && with_grad_Jp) copy_on_calling_thread(gJp, *grad_Jp);  // Jp' = Jp
  at::Tensor gF_star = on_material_path ? at::empty_like(grad_F) : at::Tensor();
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "mpm_step_backward_cuda", [&] {
    auto p = make_params<scalar_t>(a, D, B, N, has_act, given(viscosity));
    p.colliders = collider_set<scalar_t>(collider_params, collider_data);
    auto ptr = [](at::Tensor& t) { return t.defined() && t.numel() ? t.data_ptr<scalar_t>() : nullptr; };
    BackwardIO<scalar_t> io;
    io.in = step_inputs<scalar_t>(x, v, C, F, dense.mass, dense.volume, dense.mu, dense.lam, actuation,
                                  dense.material_id, dense.plastic, dense.Jp, dense.viscosity);
    io.gout = Cotangents<scalar_t>{grad_x.data_ptr<scalar_t>(), grad_v.data_ptr<scalar_t>(),
                                   grad_C.data_ptr<scalar_t>(), grad_F.data_ptr<scalar_t>(),
                                   with_grad_Jp ? grad_Jp->data_ptr<scalar_t>() : nullptr};
    io.grads = GradsOut<scalar_t>{ptr(gx),  ptr(gv),   ptr(gC), ptr(gF),   ptr(gm), ptr(gV),
                                  ptr(gmu), ptr(glam), ptr(gS), ptr(gcol), ptr(gq), ptr(gJp), ptr(geta)};
    io.need = need;
    io.F_trial = on_material_path ? F_trial->data_ptr<scalar_t>() : nullptr;
    io.gF_star = ptr(gF_star);
    io.g_impulse = with_grad_impulse ? grad_impulse->data_ptr<scalar_t>() : nullptr;
    if (K > 1) {
      io.fields = FieldsIO<scalar_t>{field->data_ptr<int32_t>(),
                                     field_contact<scalar_t>(*field_friction, field_contact_distance)};
      if (out.size() == 14) io.g_friction = ptr(out[13]);
    }
    if (D == 2)
      Backend::template backward<scalar_t, 2>(p, a, io, x.options());
    else
      Backend::template backward<scalar_t, 3>(p, a, io, x.options());
  });
  return out;
}

}  // namespace gpu
}  // namespace torchmpm
