// Kelvin-Voigt viscous damping (docs/physics.md, "Viscous damping"): the
// viscous Kirchhoff stress of a particle and its VJP. Step 3's bracket becomes
// P F^T + tau_v (step_math.h, affine_momentum). Written over a value type V
// (the scalar T, or the CPU's SIMD lanes of T): only products and sums.
#pragma once

#include "linalg.h"
#include "macros.h"

namespace torchmpm {

// tau_v = 2 eta J D with D = (C + C^T) / 2 (C: the step's input affine
// velocity, the velocity gradient of the previous step) and J = det F.
template <typename V, int D>
TMPM_HD Mat<V, D> viscous_kirchhoff(const Mat<V, D>& F, const Mat<V, D>& C, V eta) {
  // 2 eta J (C + C^T) / 2 = (eta J) (C + C^T).
  const V s = eta * determinant(F);
  Mat<V, D> tau;
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) tau(i, j) = s * (C(i, j) + C(j, i));
  return tau;
}

// VJP of viscous_kirchhoff with cotangent g = dL/dtau_v: adds dL/dF (through
// J, dJ = cof F : dF) into gF and dL/dC (through D) into gC, and returns
// dL/deta. The caller skips an addend it does not need (with_F, with_C).
template <typename V, int D>
TMPM_HD V viscous_kirchhoff_vjp(const Mat<V, D>& F, const Mat<V, D>& C, V eta, const Mat<V, D>& g, bool with_F,
                                bool with_C, Mat<V, D>& gF, Mat<V, D>& gC) {
  const V J = determinant(F);
  V gs = V(0);  // dL/d(eta J)
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) gs += g(i, j) * (C(i, j) + C(j, i));
  if (with_F) {
    const Mat<V, D> cof = cofactor(F);
    const V gJ = gs * eta;
    for (int i = 0; i < D; ++i)
      for (int j = 0; j < D; ++j) gF(i, j) += gJ * cof(i, j);
  }
  if (with_C) {
    const V s = eta * J;
    for (int i = 0; i < D; ++i)
      for (int j = 0; j < D; ++j) gC(i, j) += s * (g(i, j) + g(j, i));
  }
  return gs * J;
}

}  // namespace torchmpm
