// The CPU step's passes with a Kelvin-Voigt viscosity (docs/physics.md):
// forward_batch and backward_batch of step_passes.h with kViscous, compiled in
// step_cpu_viscous.cpp (why there: step_passes.h). Arguments as theirs, after
// dim (2 or 3).
#pragma once

#include "../step_host.h"

namespace torchmpm {
namespace cpu {

template <typename T>
void viscous_forward_batch(int dim, const StepParams<T>& p, const StepArgs& a, const StepInputs<T>& in, T* xo,
                           T* vo, T* Co, T* Fo, T* F_trial, T* Jp_out, bool by_element);

template <typename T>
void viscous_backward_batch(int dim, const StepParams<T>& p, const StepArgs& a, const GradMask& need,
                            const StepInputs<T>& in, const T* gxo, const T* gvo, const T* gCo, const T* gFo, T* gx,
                            T* gv, T* gC, T* gF, T* gmass, T* gvol, T* gmu, T* glam, T* gS, T* gcolliders, T* gq,
                            T* gJp, T* geta, bool by_element);

}  // namespace cpu
}  // namespace torchmpm
