// The CPU step with multi-field contact (field_step.h): the batch runners that
// mpm_step_forward_cpu / mpm_step_backward_cpu (step_cpu.cpp) call for a step
// with two fields or more, over the passes of field_passes.h.
#include <ATen/Dispatch.h>
#include <ATen/ops/empty_like.h>

#include "field_step.h"

#include "field_passes.h"

namespace torchmpm {
namespace cpu {

int field_count(const at::Tensor& x, const c10::optional<at::Tensor>& field,
                const c10::optional<at::Tensor>& field_friction, c10::optional<double> field_contact_distance) {
  return check_fields(x, field, field_friction, field_contact_distance);
}

at::Tensor one_field_friction_grad(const c10::List<bool>& needs_grad, const at::Tensor& x,
                                   const c10::optional<at::Tensor>& field_friction) {
  return field_friction_grad_output(needs_grad, x, field_friction, empty_output);
}

namespace {

template <typename T>
FieldInputs<T> field_inputs(const at::Tensor& field, const at::Tensor& field_friction,
                            c10::optional<double> distance) {
  return FieldInputs<T>{field.data_ptr<int32_t>(), field_contact<T>(field_friction, distance)};
}

}  // namespace

template <typename T>
void fields_forward_batch(int dim, bool viscous, const StepParams<T>& p, const StepArgs& a, const StepInputs<T>& in,
                          const at::Tensor& field, const at::Tensor& field_friction,
                          c10::optional<double> field_contact_distance, T* xo, T* vo, T* Co, T* Fo, T* F_trial,
                          T* Jp_out, T* impulse, bool by_element) {
  const FieldInputs<T> fi = field_inputs<T>(field, field_friction, field_contact_distance);
  auto run = viscous ? (dim == 2 ? fields_forward_all<T, 2, true> : fields_forward_all<T, 3, true>)
                     : (dim == 2 ? fields_forward_all<T, 2, false> : fields_forward_all<T, 3, false>);
  run(p, a, in, fi, xo, vo, Co, Fo, F_trial, Jp_out, impulse, by_element);
}

template <typename T>
void fields_backward_batch(int dim, bool viscous, const StepParams<T>& p, const StepArgs& a, const GradMask& need,
                           const StepInputs<T>& in, const at::Tensor& field, const at::Tensor& field_friction,
                           c10::optional<double> field_contact_distance, const T* gxo, const T* gvo, const T* gCo,
                           const T* gFo, T* gx, T* gv, T* gC, T* gF, T* gmass, T* gvol, T* gmu, T* glam, T* gS,
                           T* gcolliders, T* gq, T* gJp, T* geta, const T* gimpulse, T* gfriction, bool by_element) {
  const FieldInputs<T> fi = field_inputs<T>(field, field_friction, field_contact_distance);
  auto run = viscous ? (dim == 2 ? fields_backward_all<T, 2, true> : fields_backward_all<T, 3, true>)
                     : (dim == 2 ? fields_backward_all<T, 2, false> : fields_backward_all<T, 3, false>);
  run(p, a, need, in, fi, gxo, gvo, gCo, gFo, gx, gv, gC, gF, gmass, gvol, gmu, glam, gS, gcolliders, gq, gJp, geta,
      gimpulse, gfriction, by_element);
}

#define TORCHMPM_FIELDS_INSTANTIATE(T)                                                                             \
  template void fields_forward_batch<T>(int, bool, const StepParams<T>&, const StepArgs&, const StepInputs<T>&,     \
                                        const at::Tensor&, const at::Tensor&, c10::optional<double>, T*, T*, T*, T*, \
                                        T*, T*, T*, bool);                                                          \
  template void fields_backward_batch<T>(int, bool, const StepParams<T>&, const StepArgs&, const GradMask&,         \
                                         const StepInputs<T>&, const at::Tensor&, const at::Tensor&,               \
                                         c10::optional<double>, const T*, const T*, const T*, const T*, T*, T*, T*, \
                                         T*, T*, T*, T*, T*, T*, T*, T*, T*, T*, const T*, T*, bool);
TORCHMPM_FIELDS_INSTANTIATE(float)
TORCHMPM_FIELDS_INSTANTIATE(double)
#undef TORCHMPM_FIELDS_INSTANTIATE

}  // namespace cpu
}  // namespace torchmpm
