// The CPU step with multi-field contact (field_step.h): the passes of
// field_passes.h for each dim, with and without a viscosity.
#include "field_step.h"

#include "field_passes.h"

namespace torchmpm {
namespace cpu {

template <typename T>
void fields_forward_batch(int dim, bool viscous, const StepParams<T>& p, const StepArgs& a, const StepInputs<T>& in,
                          const FieldInputs<T>& fields, T* xo, T* vo, T* Co, T* Fo, T* F_trial, T* Jp_out,
                          T* impulse, bool by_element) {
  auto run = viscous ? (dim == 2 ? fields_forward_all<T, 2, true> : fields_forward_all<T, 3, true>)
                     : (dim == 2 ? fields_forward_all<T, 2, false> : fields_forward_all<T, 3, false>);
  run(p, a, in, fields, xo, vo, Co, Fo, F_trial, Jp_out, impulse, by_element);
}

template <typename T>
void fields_backward_batch(int dim, bool viscous, const StepParams<T>& p, const StepArgs& a, const GradMask& need,
                           const StepInputs<T>& in, const FieldInputs<T>& fields, const T* gxo, const T* gvo,
                           const T* gCo, const T* gFo, T* gx, T* gv, T* gC, T* gF, T* gmass, T* gvol, T* gmu,
                           T* glam, T* gS, T* gcolliders, T* gq, T* gJp, T* geta, const T* gimpulse, T* gfriction,
                           bool by_element) {
  auto run = viscous ? (dim == 2 ? fields_backward_all<T, 2, true> : fields_backward_all<T, 3, true>)
                     : (dim == 2 ? fields_backward_all<T, 2, false> : fields_backward_all<T, 3, false>);
  run(p, a, need, in, fields, gxo, gvo, gCo, gFo, gx, gv, gC, gF, gmass, gvol, gmu, glam, gS, gcolliders, gq, gJp,
      geta, gimpulse, gfriction, by_element);
}

#define TORCHMPM_FIELDS_INSTANTIATE(T)                                                                            \
  template void fields_forward_batch<T>(int, bool, const StepParams<T>&, const StepArgs&, const StepInputs<T>&,   \
                                        const FieldInputs<T>&, T*, T*, T*, T*, T*, T*, T*, bool);                 \
  template void fields_backward_batch<T>(int, bool, const StepParams<T>&, const StepArgs&, const GradMask&,       \
                                         const StepInputs<T>&, const FieldInputs<T>&, const T*, const T*,         \
                                         const T*, const T*, T*, T*, T*, T*, T*, T*, T*, T*, T*, T*, T*, T*, T*, \
                                         const T*, T*, bool);
TORCHMPM_FIELDS_INSTANTIATE(float)
TORCHMPM_FIELDS_INSTANTIATE(double)
#undef TORCHMPM_FIELDS_INSTANTIATE

}  // namespace cpu
}  // namespace torchmpm
