// The impulse-summing instantiations of the CPU step's passes (impulse_step.h).
#include "impulse_step.h"

#include "step_passes.h"

namespace torchmpm {
namespace cpu {

template <typename T>
void impulse_forward_batch(int dim, bool viscous, const StepParams<T>& p, const StepArgs& a,
                           const StepInputs<T>& in, T* xo, T* vo, T* Co, T* Fo, T* F_trial, T* Jp_out, T* impulse,
                           bool by_element) {
  auto run = viscous ? (dim == 2 ? forward_batch_impulse<T, 2, true> : forward_batch_impulse<T, 3, true>)
                     : (dim == 2 ? forward_batch_impulse<T, 2, false> : forward_batch_impulse<T, 3, false>);
  run(p, a, in, xo, vo, Co, Fo, F_trial, Jp_out, impulse, by_element);
}

template <typename T>
void impulse_backward_batch(int dim, bool viscous, const StepParams<T>& p, const StepArgs& a, const GradMask& need,
                            const StepInputs<T>& in, const T* gxo, const T* gvo, const T* gCo, const T* gFo, T* gx,
                            T* gv, T* gC, T* gF, T* gmass, T* gvol, T* gmu, T* glam, T* gS, T* gcolliders, T* gq,
                            T* gJp, T* geta, const T* gimpulse, bool by_element) {
  auto run = viscous ? (dim == 2 ? backward_batch<T, 2, true, true> : backward_batch<T, 3, true, true>)
                     : (dim == 2 ? backward_batch<T, 2, false, true> : backward_batch<T, 3, false, true>);
  run(p, a, need, in, gxo, gvo, gCo, gFo, gx, gv, gC, gF, gmass, gvol, gmu, glam, gS, gcolliders, gq, gJp, geta,
      by_element, gimpulse);
}

#define TORCHMPM_IMPULSE_INSTANTIATE(T)                                                                         \
  template void impulse_forward_batch<T>(int, bool, const StepParams<T>&, const StepArgs&, const StepInputs<T>&, \
                                         T*, T*, T*, T*, T*, T*, T*, bool);                                      \
  template void impulse_backward_batch<T>(int, bool, const StepParams<T>&, const StepArgs&, const GradMask&,     \
                                          const StepInputs<T>&, const T*, const T*, const T*, const T*, T*, T*,  \
                                          T*, T*, T*, T*, T*, T*, T*, T*, T*, T*, T*, const T*, bool);
TORCHMPM_IMPULSE_INSTANTIATE(float)
TORCHMPM_IMPULSE_INSTANTIATE(double)
#undef TORCHMPM_IMPULSE_INSTANTIATE

}  // namespace cpu
}  // namespace torchmpm
