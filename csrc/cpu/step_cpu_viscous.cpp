// The viscous instantiation of the CPU step's passes (viscous_step.h).
#include "viscous_step.h"

#include "step_passes.h"

namespace torchmpm {
namespace cpu {

template <typename T>
void viscous_forward_batch(int dim, const StepParams<T>& p, const StepArgs& a, const StepInputs<T>& in, T* xo,
                           T* vo, T* Co, T* Fo, T* F_trial, T* Jp_out, bool by_element) {
  auto run = dim == 2 ? forward_batch<T, 2, true> : forward_batch<T, 3, true>;
  run(p, a, in, xo, vo, Co, Fo, F_trial, Jp_out, by_element);
}

template <typename T>
void viscous_backward_batch(int dim, const StepParams<T>& p, const StepArgs& a, const GradMask& need,
                            const StepInputs<T>& in, const T* gxo, const T* gvo, const T* gCo, const T* gFo, T* gx,
                            T* gv, T* gC, T* gF, T* gmass, T* gvol, T* gmu, T* glam, T* gS, T* gcolliders, T* gq,
                            T* gJp, T* geta, bool by_element) {
  auto run = dim == 2 ? backward_batch<T, 2, true> : backward_batch<T, 3, true>;
  run(p, a, need, in, gxo, gvo, gCo, gFo, gx, gv, gC, gF, gmass, gvol, gmu, glam, gS, gcolliders, gq, gJp, geta,
      by_element, nullptr);
}

template void viscous_forward_batch<float>(int, const StepParams<float>&, const StepArgs&, const StepInputs<float>&,
                                           float*, float*, float*, float*, float*, float*, bool);
template void viscous_forward_batch<double>(int, const StepParams<double>&, const StepArgs&,
                                            const StepInputs<double>&, double*, double*, double*, double*, double*,
                                            double*, bool);
template void viscous_backward_batch<float>(int, const StepParams<float>&, const StepArgs&, const GradMask&,
                                            const StepInputs<float>&, const float*, const float*, const float*,
                                            const float*, float*, float*, float*, float*, float*, float*, float*,
                                            float*, float*, float*, float*, float*, float*, bool);
template void viscous_backward_batch<double>(int, const StepParams<double>&, const StepArgs&, const GradMask&,
                                             const StepInputs<double>&, const double*, const double*,
                                             const double*, const double*, double*, double*, double*, double*,
                                             double*, double*, double*, double*, double*, double*, double*,
                                             double*, double*, bool);

}  // namespace cpu
}  // namespace torchmpm
