// A particle's material (docs/physics.md, "Material per particle"): which
// model it follows, read from the step's inputs, and its stress and stress VJP
// for every model (ids 0-6). The return maps are in plasticity.h.
#pragma once

#include <cmath>
#include <cstdint>

#include "hencky.h"
#include "linalg.h"
#include "materials.h"
#include "plasticity.h"
#include "step_params.h"

namespace torchmpm {

// Whether a step needs the per-particle material path: materials per particle,
// one model with a return map, or one without a lane path (materials.h). The
// others keep their own (SIMD) paths.
TMPM_HD bool material_path_of(int material) {
  return material < 0 || has_return_map(material) || !has_lane_path(material);
}

template <typename T>
TMPM_HD bool uses_material_path(const StepParams<T>& p) {
  return material_path_of(p.material);
}

// The factorizations of a particle's F that its model's stress works on: the
// one complete switch over the models here (-Werror=switch), so that the CPU
// lanes, which compute them for a batch at once, compute what each model reads.
enum StressFactorization : int { kNoFactorization, kPolarFactorization, kSvdFactorization };

TMPM_HD constexpr StressFactorization stress_factorization(int id) {
  switch (static_cast<Material>(id)) {
    case kNeoHookean:
    case kLinear:
    case kFluid:
    case kNumMaterials:
      break;
    case kFixedCorotated:
    case kSnow:
      return kPolarFactorization;
    case kSand:
    case kVonMises:
      return kSvdFactorization;
  }
  return kNoFactorization;
}

// Factorizations of one particle's F that the caller computed already; null
// members are computed where they are needed.
template <typename T, int D>
struct Factorization {
  const Svd<T, D>* svd = nullptr;
  const Polar<T, D>* polar = nullptr;
};

// The model of particle i: the step's one model, or the particle's own.
template <typename T>
TMPM_HD int particle_model(const StepParams<T>& p, const StepInputs<T>& in, int64_t i) {
  return p.material >= 0 ? p.material : in.material_id[i];
}

template <typename T>
TMPM_HD ParticleMaterial<T> particle_material(const StepParams<T>& p, const StepInputs<T>& in, int64_t i) {
  ParticleMaterial<T> m;
  m.id = particle_model(p, in, i);
  m.mu = in.mu[i];
  m.lam = in.lam[i];
  m.q = in.plastic != nullptr ? PlasticParams<T>::load(in.plastic + i * PlasticParams<T>::kSize)
                              : PlasticParams<T>::zero();
  m.Jp = in.Jp != nullptr ? in.Jp[i] : T(1);
  return m;
}

// Snow's hardening h = exp(xi (1 - Jp)), scaling mu and lam.
template <typename T>
TMPM_HD T snow_hardening(const ParticleMaterial<T>& m) {
  return exp(m.q.xi * (T(1) - m.Jp));
}

template <typename T, int D>
TMPM_HD Mat<T, D> material_pk1(const ParticleMaterial<T>& m, const Mat<T, D>& F,
                               const Factorization<T, D>& known = {}) {
  switch (static_cast<Material>(m.id)) {
    case kNeoHookean:
    case kFixedCorotated:
    case kLinear:
      return pk1<T, D>(m.id, F, m.mu, m.lam, known.polar);
    case kFluid:
      return volumetric_pk1(F, m.lam);
    case kSnow: {
      const T h = snow_hardening(m);
      return fixed_corotated_pk1(F, m.mu * h, m.lam * h, known.polar);
    }
    case kSand:
    case kVonMises:
      return hencky_pk1(F, m.mu, m.lam, known.svd);
    case kNumMaterials:
      break;
  }
  return nan_matrix<T, D>();
}

// Adds the VJP of material_pk1 with cotangent gP into gF and g.
template <typename T, int D>
TMPM_HD void material_pk1_vjp(const ParticleMaterial<T>& m, const Mat<T, D>& F, const Mat<T, D>& gP,
                              Mat<T, D>& gF, MaterialGrads<T>& g, const Factorization<T, D>& known = {}) {
  switch (static_cast<Material>(m.id)) {
    case kNeoHookean:
    case kFixedCorotated:
    case kLinear:
      pk1_vjp<T, D>(m.id, F, m.mu, m.lam, gP, gF, g.mu, g.lam, known.polar);
      return;
    case kFluid:
      volumetric_pk1_vjp(F, m.lam, gP, gF, g.lam);
      return;
    case kSnow: {
      const T h = snow_hardening(m);
      T gmu = T(0), glam = T(0);  // of mu h, lam h
      fixed_corotated_pk1_vjp(F, m.mu * h, m.lam * h, gP, gF, gmu, glam, known.polar);
      g.mu += h * gmu;
      g.lam += h * glam;
      const T gh = (m.mu * gmu + m.lam * glam) * h;  // dL/dh times h
      g.q.xi += gh * (T(1) - m.Jp);
      g.Jp -= gh * m.q.xi;
      return;
    }
    case kSand:
    case kVonMises:
      hencky_pk1_vjp(F, m.mu, m.lam, gP, gF, g.mu, g.lam, known.svd);
      return;
    case kNumMaterials:
      break;
  }
  gF = gF + nan_matrix<T, D>();
}

// Stress including actuation, P = P_mat(F) + F S, of particle material m.
template <typename T, int D>
TMPM_HD Mat<T, D> total_pk1(const ParticleMaterial<T>& m, const Mat<T, D>& F, const T* S,
                            const Factorization<T, D>& known = {}) {
  Mat<T, D> P = material_pk1(m, F, known);
  if (S != nullptr) P = P + matmul(F, Mat<T, D>::load(S));
  return P;
}

}  // namespace torchmpm
