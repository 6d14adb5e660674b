// Materials per particle on the CPU lanes (docs/physics.md): the stress, the
// return map after G2P and their VJPs for batches whose particles may follow
// different models, or one model with a return map. Lane by lane through the
// shared scalar code of material_step.h, since the SVDs branch. The elastic
// models alone keep the SIMD paths of lane_batch.h.
#pragma once

#include "lane_batch.h"
#include "lanes.h"
#include "parallel.h"
#include "torchmpm/material_step.h"
#include "torchmpm/step_math.h"

namespace torchmpm {
namespace cpu {

// P_mat(F) + F S of a batch (F: its particles' F, gathered).
template <typename T, int D, int L = kLanes<T>>
Mat<Lanes<T, L>, D> lane_material_total_pk1(const StepParams<T>& p, const StepInputs<T>& in,
                                            const LaneBatch<T, D>& lb, const Mat<Lanes<T, L>, D>& F) {
  Mat<Lanes<T, L>, D> P;
  for (int l = 0; l < L; ++l) {
    T Fl[D * D], Pl[D * D];
    get_lane(F, l, Fl);
    particle_total_pk1<T, D>(p, in, lb.i.v[l], Mat<T, D>::load(Fl)).store(Pl);
    set_lane(P, l, Pl);
  }
  return P;
}

// particle_return_map of a batch; padding lanes repeat a particle: same values, same stores.
template <typename T, int D, int L = kLanes<T>>
void lane_return_map(const StepParams<T>& p, const StepInputs<T>& in, const LaneBatch<T, D>& lb,
                     Mat<Lanes<T, L>, D>& Fn, T* F_trial, T* Jp_out) {
  for (int l = 0; l < L; ++l) {
    T Fl[D * D];
    get_lane(Fn, l, Fl);
    Mat<T, D> F = Mat<T, D>::load(Fl);
    particle_return_map<T, D>(p, in, lb.i.v[l], F, F_trial, Jp_out);
    F.store(Fl);
    set_lane(Fn, l, Fl);
  }
}

// The backward's first pass over all particles (particle_return_map_vjp).
template <typename T, int D>
void return_map_backward(const StepParams<T>& p, const GradMask& need, const StepInputs<T>& in, const T* F_trial,
                         const T* gF_out, const T* gJp_out, T* gF_star, const MaterialGradArrays<T>& a) {
  step_parallel_for(0, p.batch * p.n_particles, 4096, [&](int64_t lo, int64_t hi) {
    for (int64_t i = lo; i < hi; ++i) particle_return_map_vjp<T, D>(p, need, in, i, F_trial, gF_out, gJp_out, gF_star, a);
  });
}

// particle_stress_vjp of a batch into g.F, g.mu, g.lam and a. Real lanes only,
// as it adds into arrays; the padding lanes then copy the last real one.
template <typename T, int D, int L = kLanes<T>>
void lane_material_pk1_vjp(const StepParams<T>& p, const GradMask& need, const StepInputs<T>& in,
                           const LaneBatch<T, D>& lb, const Mat<Lanes<T, L>, D>& F, const Mat<Lanes<T, L>, D>& gP,
                           ParticleGrads<Lanes<T, L>, D>& g, const MaterialGradArrays<T>& a) {
  T Fl[D * D], gPl[D * D], gFl[D * D];
  for (int l = 0; l < lb.n; ++l) {
    get_lane(F, l, Fl);
    get_lane(gP, l, gPl);
    get_lane(g.F, l, gFl);
    Mat<T, D> gFm = Mat<T, D>::load(gFl);
    T gmu, glam;
    particle_stress_vjp<T, D>(p, need, in, lb.i.v[l], Mat<T, D>::load(Fl), Mat<T, D>::load(gPl), gFm, gmu, glam, a);
    gFm.store(gFl);
    set_lane(g.F, l, gFl);
    g.mu.set(l, gmu);
    g.lam.set(l, glam);
  }
  get_lane(g.F, lb.n - 1, gFl);
  for (int l = lb.n; l < L; ++l) {
    set_lane(g.F, l, gFl);
    g.mu.set(l, g.mu[lb.n - 1]);
    g.lam.set(l, g.lam[lb.n - 1]);
  }
}

}  // namespace cpu
}  // namespace torchmpm
