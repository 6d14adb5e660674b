// The CPU step with multi-field contact (docs/physics.md, "Multi-field contact"):
// the ops of step_cpu.cpp check the arguments and make the outputs for every
// step, and hand the passes of a step with two fields or more to these batch
// runners in step_cpu_fields.cpp (over field_passes.h), so that step_cpu.cpp
// keeps the code of the step without fields (its comment says why).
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

// The backward's 14th output, dL/d field_friction (field_friction_grad_output): zero
// where the step has at most one field, summed by fields_backward_batch otherwise.
at::Tensor one_field_friction_grad(const c10::List<bool>& needs_grad, const at::Tensor& x,
                                   const c10::optional<at::Tensor>& field_friction);

// The passes of a step with two fields or more over the batch (fields_forward_all and
// fields_backward_all of field_passes.h). Arguments as impulse_step.h's, with the fields'
// tensors (field [N] int32, field_friction, the contact distance) after the inputs, and in
// the backward gfriction, dL/d field_friction (null: not wanted).
template <typename T>
void fields_forward_batch(int dim, bool viscous, const StepParams<T>& p, const StepArgs& a, const StepInputs<T>& in,
                          const at::Tensor& field, const at::Tensor& field_friction,
                          c10::optional<double> field_contact_distance, T* xo, T* vo, T* Co, T* Fo, T* F_trial,
                          T* Jp_out, T* impulse, bool by_element);

template <typename T>
void fields_backward_batch(int dim, bool viscous, const StepParams<T>& p, const StepArgs& a, const GradMask& need,
                           const StepInputs<T>& in, const at::Tensor& field, const at::Tensor& field_friction,
                           c10::optional<double> field_contact_distance, const T* gxo, const T* gvo, const T* gCo,
                           const T* gFo, T* gx, T* gv, T* gC, T* gF, T* gmass, T* gvol, T* gmu, T* glam, T* gS,
                           T* gcolliders, T* gq, T* gJp, T* geta, const T* gimpulse, T* gfriction, bool by_element);

}  // namespace cpu
}  // namespace torchmpm
