// The CPU step's passes that also sum the impulse each collider receives from
// the grid (free bodies, docs/physics.md): forward_batch_impulse and
// backward_batch<..., kImpulse> of step_passes.h, compiled in
// step_cpu_impulse.cpp (why there: step_passes.h). Arguments as theirs, after
// dim (2 or 3) and viscous (whether the step has a Kelvin-Voigt viscosity).
#pragma once

#include "../step_host.h"

namespace torchmpm {
namespace cpu {

template <typename T>
void impulse_forward_batch(int dim, bool viscous, const StepParams<T>& p, const StepArgs& a,
                           const StepInputs<T>& in, T* xo, T* vo, T* Co, T* Fo, T* F_trial, T* Jp_out, T* impulse,
                           bool by_element);

template <typename T>
void impulse_backward_batch(int dim, bool viscous, const StepParams<T>& p, const StepArgs& a, const GradMask& need,
                            const StepInputs<T>& in, const T* gxo, const T* gvo, const T* gCo, const T* gFo, T* gx,
                            T* gv, T* gC, T* gF, T* gmass, T* gvol, T* gmu, T* glam, T* gS, T* gcolliders, T* gq,
                            T* gJp, T* geta, const T* gimpulse, bool by_element);

}  // namespace cpu
}  // namespace torchmpm
