// Vector-Jacobian product of an isotropic matrix function Z(F) = U diag(z(s)) V^T
// (the return maps of plasticity.h, the Hencky stress of hencky.h), written with
// divided differences so that it stays finite at repeated singular values and
// at F = I, where a naive SVD backward divides by s_i^2 - s_j^2. Derivation:
// isotropic.md beside this file.
#pragma once

#include <cmath>

#include "linalg.h"
#include "select.h"
#include "svd.h"

namespace torchmpm {

using std::expm1;
using std::exp;
using std::log1p;

// (ln x - ln y) / (x - y) for x, y > 0; 1 / x at x = y. Both sides are
// computed and one is selected (select.h), so that lanes share the code.
template <typename T>
TMPM_HD T divided_log(T x, T y) {
  return select(x == y, T(1) / x, log1p((x - y) / y) / (x - y));
}

// (e^a - e^b) / (a - b); e^a at a = b.
template <typename T>
TMPM_HD T divided_exp(T a, T b) {
  return select(a == b, exp(a), exp(b) * expm1(a - b) / (a - b));
}

// U^T gZ V: the cotangent of Z in the singular frames. Its diagonal is the
// cotangent of z.
template <typename T, int D>
TMPM_HD Mat<T, D> singular_frame(const Svd<T, D>& f, const Mat<T, D>& gZ) {
  return matmul(matmul_tn(f.U, gZ), f.V);
}

// dL/dF of Z(F) = U diag(z(s)) V^T, given G = singular_frame(f, dL/dZ), gs =
// dL/ds through the diagonal (J_z^T diag(G), plus whatever else depends on s),
// and for each pair i < j the divided differences
//   sym(i, j)  = (z_i - z_j) / (s_i - s_j)   (its limit where s_i = s_j),
//   anti(i, j) = (z_i + z_j) / (s_i + s_j).
template <typename T, int D>
TMPM_HD Mat<T, D> isotropic_vjp(const Svd<T, D>& f, const Mat<T, D>& G, const Vec<T, D>& gs,
                                const Mat<T, D>& sym, const Mat<T, D>& anti) {
  Mat<T, D> K;
  for (int i = 0; i < D; ++i) {
    K(i, i) = gs[i];
    for (int j = i + 1; j < D; ++j) {
      const T ps = T(0.5) * sym(i, j) * (G(i, j) + G(j, i));
      const T pa = T(0.5) * anti(i, j) * (G(i, j) - G(j, i));
      K(i, j) = ps + pa;
      K(j, i) = ps - pa;
    }
  }
  return matmul_nt(matmul(f.U, K), f.V);
}

}  // namespace torchmpm
