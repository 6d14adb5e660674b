// The material steps of one particle that every backend calls (docs/physics.md
// part 2), reading the material inputs from StepInputs: the stress, the return
// map after G2P and their VJPs. Scalar code: CUDA runs it per thread, the CPU
// lane by lane (cpu/lane_materials.h).
#pragma once

#include <cstdint>

#include "linalg.h"
#include "particle_material.h"
#include "plasticity.h"
#include "step_params.h"

namespace torchmpm {

// Where the cotangents of the material inputs go: mu, lam, Jp [B*N], plastic
// [B*N, 5]; null where GradMask does not ask for them.
template <typename T>
struct MaterialGradArrays {
  T *mu, *lam, *plastic, *Jp;
};

// P_mat(F) + F S of particle i (docs/physics.md step 2).
template <typename T, int D>
TMPM_HD Mat<T, D> particle_total_pk1(const StepParams<T>& p, const StepInputs<T>& in, int64_t i,
                                     const Mat<T, D>& F, const Factorization<T, D>& known = {}) {
  return total_pk1(particle_material(p, in, i), F, in.S != nullptr ? in.S + i * D * D : nullptr, known);
}

// After G2P: F* = Fn goes to F_trial (when not null), Fn becomes Z(F*), and
// snow's new Jp goes to Jp_out (when not null; other entries are left).
// `known`: the SVD of F* where the caller has it.
template <typename T, int D>
TMPM_HD void particle_return_map(const StepParams<T>& p, const StepInputs<T>& in, int64_t i, Mat<T, D>& Fn,
                                 T* F_trial, T* Jp_out, const Svd<T, D>* known = nullptr) {
  const ParticleMaterial<T> m = particle_material(p, in, i);
  const Mat<T, D> Fs = Fn;
  if (F_trial != nullptr) Fs.store(F_trial + i * D * D);
  T Jp = m.Jp;
  return_map(m, Fs, Fn, Jp, known);
  if (Jp_out != nullptr && m.id == kSnow) Jp_out[i] = Jp;
}

// The backward's first pass: gF_star[i] = dL/dF* from dL/dF' (gF_out) and
// dL/dJp' (gJp_out, may be null); the return map's parameter cotangents are
// written (not added) to a.
template <typename T, int D>
TMPM_HD void particle_return_map_vjp(const StepParams<T>& p, const GradMask& need, const StepInputs<T>& in,
                                     int64_t i, const T* F_trial, const T* gF_out, const T* gJp_out, T* gF_star,
                                     const MaterialGradArrays<T>& a, const Svd<T, D>* known = nullptr) {
  MaterialGrads<T> g = MaterialGrads<T>::zero();
  Mat<T, D> gFs;
  return_map_vjp(particle_material(p, in, i), Mat<T, D>::load(F_trial + i * D * D),
                 Mat<T, D>::load(gF_out + i * D * D), gJp_out != nullptr ? gJp_out[i] : T(0), gFs, g, known);
  gFs.store(gF_star + i * D * D);
  if (need.mu) a.mu[i] = g.mu;
  if (need.lam) a.lam[i] = g.lam;
  if (need.plastic) g.q.store(a.plastic + i * PlasticParams<T>::kSize);
  if (need.Jp) a.Jp[i] = g.Jp;
}

// Adds particle i's stress VJP (cotangent gP) into gF. gmu, glam: set to the
// totals, starting from the first pass's values in a.mu, a.lam (the caller
// stores them); the plastic and Jp cotangents are added into a.
template <typename T, int D>
TMPM_HD void particle_stress_vjp(const StepParams<T>& p, const GradMask& need, const StepInputs<T>& in, int64_t i,
                                 const Mat<T, D>& F, const Mat<T, D>& gP, Mat<T, D>& gF, T& gmu, T& glam,
                                 const MaterialGradArrays<T>& a, const Factorization<T, D>& known = {}) {
  constexpr int Q = PlasticParams<T>::kSize;
  MaterialGrads<T> g = MaterialGrads<T>::zero();
  if (need.mu) g.mu = a.mu[i];
  if (need.lam) g.lam = a.lam[i];
  if (need.plastic) g.q = PlasticParams<T>::load(a.plastic + i * Q);
  if (need.Jp) g.Jp = a.Jp[i];
  material_pk1_vjp(particle_material(p, in, i), F, gP, gF, g, known);
  gmu = g.mu;
  glam = g.lam;
  if (need.plastic) g.q.store(a.plastic + i * Q);
  if (need.Jp) a.Jp[i] = g.Jp;
}

}  // namespace torchmpm
