// Material models: first Piola-Kirchhoff stress P(F; mu, lam) and its
// vector-Jacobian product (docs/physics.md "Material models").
#pragma once

#include <cmath>
#include <limits>

#include "linalg.h"
#include "polar.h"

namespace torchmpm {

// The kernels' material table, in id order: X(enumerator, name, kind, number of
// own parameters, SIMD lane path). The Python home of the same table is
// torchmpm/materials/table.py; loading the extension checks that the two agree
// (torchmpm::material_names, material_kinds, material_param_counts,
// material_lane_paths in ops.cpp). kind kPlastic: a return map after G2P
// (plasticity.h). A model without a lane path runs the per-particle material
// path (particle_material.h), never another model's formula. Every switch over
// Material lists every enumerator and has no default (built with -Werror=switch).
#define TORCHMPM_MATERIALS(X)                               \
  X(kNeoHookean, "neo_hookean", kElastic, 0, true)          \
  X(kFixedCorotated, "fixed_corotated", kElastic, 0, true)  \
  X(kLinear, "linear", kElastic, 0, true)                   \
  X(kFluid, "fluid", kPlastic, 0, false)                    \
  X(kSnow, "snow", kPlastic, 3, false)                      \
  X(kSand, "sand", kPlastic, 1, false)                      \
  X(kVonMises, "von_mises", kPlastic, 1, false)

enum MaterialKind : int { kElastic = 0, kPlastic = 1 };

#define TORCHMPM_MATERIAL_ENUM(e, name, kind, n_params, lanes) e,
enum Material : int { TORCHMPM_MATERIALS(TORCHMPM_MATERIAL_ENUM) kNumMaterials };
#undef TORCHMPM_MATERIAL_ENUM

// Whether id is a model of the table (ids are validated where they enter the step).
TMPM_HD constexpr bool known_material(int id) { return id >= 0 && id < kNumMaterials; }

TMPM_HD constexpr MaterialKind material_kind(int id) {
#define TORCHMPM_MATERIAL_KIND(e, name, kind, n_params, lanes) id == e ? kind:
  return TORCHMPM_MATERIALS(TORCHMPM_MATERIAL_KIND) kElastic;
#undef TORCHMPM_MATERIAL_KIND
}

// The number of the model's own parameters in the op's packed `plastic` input.
TMPM_HD constexpr int material_param_count(int id) {
#define TORCHMPM_MATERIAL_PARAMS(e, name, kind, n_params, lanes) id == e ? n_params:
  return TORCHMPM_MATERIALS(TORCHMPM_MATERIAL_PARAMS) 0;
#undef TORCHMPM_MATERIAL_PARAMS
}

// Whether the CPU's SIMD lanes have the model's stress (lane_batch.h).
TMPM_HD constexpr bool has_lane_path(int id) {
#define TORCHMPM_MATERIAL_LANES(e, name, kind, n_params, lanes) id == e ? lanes:
  return TORCHMPM_MATERIALS(TORCHMPM_MATERIAL_LANES) false;
#undef TORCHMPM_MATERIAL_LANES
}

// Whether G2P's F* is replaced by a return map Z(F*) (plasticity.h).
TMPM_HD constexpr bool has_return_map(int id) { return known_material(id) && material_kind(id) == kPlastic; }

// A matrix of NaN: what a stress or map dispatch returns for an id outside the
// table (unreachable past validation), so that no other model's formula stands in.
template <typename T, int D>
TMPM_HD Mat<T, D> nan_matrix() {
  Mat<T, D> M;
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) M(i, j) = std::numeric_limits<T>::quiet_NaN();
  return M;
}

template <typename T, int D>
TMPM_HD Mat<T, D> neo_hookean_pk1(const Mat<T, D>& F, T mu, T lam) {
  const T J = determinant(F);
  const Mat<T, D> A = (T(1) / J) * cofactor(F);  // F^{-T}
  return mu * F + (lam * log(J) - mu) * A;
}

// Accumulates into gF, gmu, glam the VJP of neo_hookean_pk1 with cotangent gP:
// P = mu F + (lam lnJ - mu) A with A = F^{-T}, dA = -A dF^T A, d lnJ = <A, dF>.
template <typename T, int D>
TMPM_HD void neo_hookean_pk1_vjp(const Mat<T, D>& F, T mu, T lam, const Mat<T, D>& gP,
                                 Mat<T, D>& gF, T& gmu, T& glam) {
  const T J = determinant(F);
  const T lnJ = log(J);
  const Mat<T, D> A = (T(1) / J) * cofactor(F);
  const T gPA = ddot(gP, A);
  const Mat<T, D> AgtA = matmul(A, matmul_tn(gP, A));  // A gP^T A
  const T c = lam * lnJ - mu;
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) gF(i, j) += mu * gP(i, j) - c * AgtA(i, j) + lam * gPA * A(i, j);
  gmu += ddot(gP, F) - gPA;
  glam += lnJ * gPA;
}

// lam (J - 1) cof(F) = lam (J - 1) J F^{-T}: fixed corotated's volumetric term,
// and the whole stress of the fluid (docs/physics.md).
template <typename T, int D>
TMPM_HD Mat<T, D> volumetric_pk1(const Mat<T, D>& F, T lam) {
  return (lam * (determinant(F) - T(1))) * cofactor(F);
}

// dJ = <cof F, dF>.
template <typename T, int D>
TMPM_HD void volumetric_pk1_vjp(const Mat<T, D>& F, T lam, const Mat<T, D>& gP, Mat<T, D>& gF, T& glam) {
  const T J = determinant(F);
  const Mat<T, D> cof = cofactor(F);
  const Mat<T, D> gcof = cofactor_vjp(F, gP);
  const T gPc = ddot(gP, cof);
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) gF(i, j) += lam * (gPc * cof(i, j) + (J - T(1)) * gcof(i, j));
  glam += (J - T(1)) * gPc;
}

// `known`: F's polar decomposition where the caller has it (the CPU lanes
// compute it for a batch of particles at once), else null.
template <typename T, int D>
TMPM_HD Mat<T, D> fixed_corotated_pk1(const Mat<T, D>& F, T mu, T lam, const Polar<T, D>* known = nullptr) {
  const Mat<T, D> R = known != nullptr ? known->R : polar(F).R;
  return (T(2) * mu) * (F - R) + volumetric_pk1(F, lam);
}

// P = 2 mu (F - R) + lam (J - 1) cof(F).
template <typename T, int D>
TMPM_HD void fixed_corotated_pk1_vjp(const Mat<T, D>& F, T mu, T lam, const Mat<T, D>& gP,
                                     Mat<T, D>& gF, T& gmu, T& glam, const Polar<T, D>* known = nullptr) {
  const Polar<T, D> pd = known != nullptr ? *known : polar(F);
  const Mat<T, D>& R = pd.R;
  const Mat<T, D> gR = polar_rotation_vjp(F, R, pd.tr_s, gP);  // VJP of R with cotangent gP
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) gF(i, j) += T(2) * mu * (gP(i, j) - gR(i, j));
  gmu += T(2) * ddot(gP, F - R);
  volumetric_pk1_vjp(F, lam, gP, gF, glam);
}

template <typename T, int D>
TMPM_HD Mat<T, D> linear_pk1(const Mat<T, D>& F, T mu, T lam) {
  const T tr = trace(F) - T(D);
  Mat<T, D> P;
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j)
      P(i, j) = mu * (F(i, j) + F(j, i) - (i == j ? T(2) : T(0))) + (i == j ? lam * tr : T(0));
  return P;
}

template <typename T, int D>
TMPM_HD void linear_pk1_vjp(const Mat<T, D>& F, T mu, T lam, const Mat<T, D>& gP, Mat<T, D>& gF,
                            T& gmu, T& glam) {
  const T trg = trace(gP);
  T gm = T(0);
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) {
      gF(i, j) += mu * (gP(i, j) + gP(j, i)) + (i == j ? lam * trg : T(0));
      gm += gP(i, j) * (F(i, j) + F(j, i) - (i == j ? T(2) : T(0)));
    }
  gmu += gm;
  glam += (trace(F) - T(D)) * trg;
}

// The stress of an elastic model (the models with a lane path and the scalar
// elastic path); the others' stress is material_pk1 (particle_material.h).
template <typename T, int D>
TMPM_HD Mat<T, D> pk1(int material, const Mat<T, D>& F, T mu, T lam, const Polar<T, D>* known = nullptr) {
  switch (static_cast<Material>(material)) {
    case kNeoHookean:
      return neo_hookean_pk1(F, mu, lam);
    case kFixedCorotated:
      return fixed_corotated_pk1(F, mu, lam, known);
    case kLinear:
      return linear_pk1(F, mu, lam);
    case kFluid:
    case kSnow:
    case kSand:
    case kVonMises:
    case kNumMaterials:
      break;  // not elastic: the material path computes these
  }
  return nan_matrix<T, D>();
}

template <typename T, int D>
TMPM_HD void pk1_vjp(int material, const Mat<T, D>& F, T mu, T lam, const Mat<T, D>& gP,
                     Mat<T, D>& gF, T& gmu, T& glam, const Polar<T, D>* known = nullptr) {
  switch (static_cast<Material>(material)) {
    case kNeoHookean:
      neo_hookean_pk1_vjp(F, mu, lam, gP, gF, gmu, glam);
      return;
    case kFixedCorotated:
      fixed_corotated_pk1_vjp(F, mu, lam, gP, gF, gmu, glam, known);
      return;
    case kLinear:
      linear_pk1_vjp(F, mu, lam, gP, gF, gmu, glam);
      return;
    case kFluid:
    case kSnow:
    case kSand:
    case kVonMises:
    case kNumMaterials:
      break;
  }
  gF = gF + nan_matrix<T, D>();  // not elastic: the material path computes these
}

}  // namespace torchmpm
