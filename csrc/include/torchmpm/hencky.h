// St. Venant-Kirchhoff in Hencky strain, the stress of sand and von Mises
// (docs/physics.md): P = U diag((2 mu e_i + lam sum_j e_j) / s_i) V^T with
// e = ln s, and its VJP through isotropic_vjp (derivation in isotropic.md).
// Needs all s_i > 0; an inverted F gives NaN.
#pragma once

#include <cmath>

#include "isotropic.h"
#include "linalg.h"
#include "svd.h"

namespace torchmpm {

// p_i = (2 mu e_i + lam tr e) / s_i, with e and tr e.
template <typename T, int D>
TMPM_HD Vec<T, D> hencky_singular_stress(const Vec<T, D>& s, T mu, T lam, Vec<T, D>& e, T& tr) {
  tr = T(0);
  for (int i = 0; i < D; ++i) {
    e[i] = log(s[i]);
    tr += e[i];
  }
  Vec<T, D> p;
  for (int i = 0; i < D; ++i) p[i] = (T(2) * mu * e[i] + lam * tr) / s[i];
  return p;
}

// `known`: F's SVD where the caller has it (the CPU lanes compute it for a
// batch of particles at once), else null.
template <typename T, int D>
TMPM_HD Mat<T, D> hencky_pk1(const Mat<T, D>& F, T mu, T lam, const Svd<T, D>* known = nullptr) {
  const Svd<T, D> f = known != nullptr ? *known : svd(F);
  Vec<T, D> e;
  T tr;
  return svd_compose(f, hencky_singular_stress(f.s, mu, lam, e, tr));
}

// Adds the VJP of hencky_pk1 with cotangent gP into gF, gmu, glam.
template <typename T, int D>
TMPM_HD void hencky_pk1_vjp(const Mat<T, D>& F, T mu, T lam, const Mat<T, D>& gP, Mat<T, D>& gF, T& gmu,
                            T& glam, const Svd<T, D>* known = nullptr) {
  const Svd<T, D> f = known != nullptr ? *known : svd(F);
  const Vec<T, D>& s = f.s;
  Vec<T, D> e;
  T tr;
  const Vec<T, D> p = hencky_singular_stress(s, mu, lam, e, tr);
  const Mat<T, D> G = singular_frame(f, gP);
  T gp_s = T(0), gp_es = T(0);  // sum gp_i / s_i, sum gp_i e_i / s_i
  for (int i = 0; i < D; ++i) {
    gp_s += G(i, i) / s[i];
    gp_es += G(i, i) * e[i] / s[i];
  }
  Vec<T, D> gs;
  for (int k = 0; k < D; ++k)
    gs[k] = T(2) * mu * G(k, k) / (s[k] * s[k]) + lam * gp_s / s[k] - G(k, k) * p[k] / s[k];
  gmu += T(2) * gp_es;
  glam += tr * gp_s;
  Mat<T, D> sym = Mat<T, D>::zero(), anti = Mat<T, D>::zero();
  for (int i = 0; i < D; ++i)
    for (int j = i + 1; j < D; ++j) {
      sym(i, j) = (T(2) * mu * (s[j] * divided_log(s[i], s[j]) - e[j]) - lam * tr) / (s[i] * s[j]);
      anti(i, j) = (p[i] + p[j]) / (s[i] + s[j]);
    }
  gF = gF + isotropic_vjp(f, G, gs, sym, anti);
}

}  // namespace torchmpm
