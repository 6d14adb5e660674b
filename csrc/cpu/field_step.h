// The CPU step with multi-field contact (docs/physics.md, "Multi-field contact"):
// its passes in field_passes.h, compiled in step_cpu_fields.cpp (why there:
// step_passes.h), so the step without fields keeps its own code. Arguments as
// forward_batch / backward_batch of step_passes.h, after dim (2 or 3) and
// viscous (whether the step has a Kelvin-Voigt viscosity), plus the fields; the
// impulses (null: not summed) and their cotangents as the impulse step's.
#pragma once

#include <cstdint>

#include "../step_host.h"
#include "torchmpm/multi_field.h"

namespace torchmpm {
namespace cpu {

// The fields of a step: each particle's field index [B*N] in [0, contact.count),
// and the contact between them (contact.count >= 2).
template <typename T>
struct FieldInputs {
  const int32_t* field;
  FieldContact<T> contact;
};

template <typename T>
void fields_forward_batch(int dim, bool viscous, const StepParams<T>& p, const StepArgs& a, const StepInputs<T>& in,
                          const FieldInputs<T>& fields, T* xo, T* vo, T* Co, T* Fo, T* F_trial, T* Jp_out,
                          T* impulse, bool by_element);

// gfriction: dL/dc [K, K] (entries k < l; the rest 0), null when not wanted.
template <typename T>
void fields_backward_batch(int dim, bool viscous, const StepParams<T>& p, const StepArgs& a, const GradMask& need,
                           const StepInputs<T>& in, const FieldInputs<T>& fields, const T* gxo, const T* gvo,
                           const T* gCo, const T* gFo, T* gx, T* gv, T* gC, T* gF, T* gmass, T* gvol, T* gmu,
                           T* glam, T* gS, T* gcolliders, T* gq, T* gJp, T* geta, const T* gimpulse, T* gfriction,
                           bool by_element);

}  // namespace cpu
}  // namespace torchmpm
