// The CPU step with multi-field contact (docs/physics.md, "Multi-field contact"):
// the ops of step_cpu.cpp hand a step with two fields or more to these, whole,
// in step_cpu_fields.cpp (over the passes of field_passes.h), so that
// step_cpu.cpp keeps the code of the step without fields (its comment says why).
// Arguments as the ops' (schemas.h), the fields given.
#pragma once

#include <ATen/core/List.h>
#include <ATen/core/Tensor.h>

#include <vector>

#include "../step_host.h"

namespace torchmpm {
namespace cpu {

// check_fields (step_host.h): the number of fields K, 1 without fields.
int field_count(const at::Tensor& x, const c10::optional<at::Tensor>& field,
                const c10::optional<at::Tensor>& field_friction, c10::optional<double> field_contact_distance);

// The backward's 14th output where the step has at most one field: dL/d field_friction
// is zero (field_friction_grad_output).
at::Tensor one_field_friction_grad(const c10::List<bool>& needs_grad, const at::Tensor& x,
                                   const c10::optional<at::Tensor>& field_friction);

ForwardOutputs fields_forward_cpu(const at::Tensor& x, const at::Tensor& v, const at::Tensor& C, const at::Tensor& F,
                                  const at::Tensor& mass, const at::Tensor& volume, const at::Tensor& mu,
                                  const at::Tensor& lam, const c10::optional<at::Tensor>& actuation, double dx,
                                  double dt, at::IntArrayRef grid_res, at::ArrayRef<double> gravity, int64_t bound,
                                  double friction, int64_t material, const c10::optional<at::Tensor>& collider_params,
                                  const c10::optional<at::Tensor>& collider_data,
                                  const c10::optional<at::Tensor>& material_id,
                                  const c10::optional<at::Tensor>& plastic, const c10::optional<at::Tensor>& Jp,
                                  const c10::optional<at::Tensor>& viscosity, bool collider_impulse,
                                  const at::Tensor& field, const at::Tensor& field_friction,
                                  c10::optional<double> field_contact_distance);

std::vector<at::Tensor> fields_backward_cpu(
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
    const at::Tensor& field, const at::Tensor& field_friction, c10::optional<double> field_contact_distance);

}  // namespace cpu
}  // namespace torchmpm
