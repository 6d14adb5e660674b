// Materials per particle on the CPU lanes (docs/physics.md): the stress, the
// return map after G2P and their VJPs for batches whose particles may follow
// different models, or one model with a return map. A batch whose particles
// share one model runs that model on the lanes: the shared material code is
// written over a value type (select.h), its branches masks, its SVD and polar
// iterations branch-free (svd.h, polar.h). A batch that mixes models runs
// lane by lane through the same code on scalars, given its lanes' factorizations
// of F (the costly part: the SVD of sand, von Mises and the return maps, the
// polar decomposition of snow and fixed corotated), computed once on the lanes.
// A scene that mixes models particle by particle groups its particles by model
// for these passes (model_groups.h), so that its batches share one model too.
// The elastic models alone keep the paths of lane_batch.h.
#pragma once

#include "lane_batch.h"
#include "lanes.h"
#include "model_groups.h"
#include "parallel.h"
#include "torchmpm/material_step.h"
#include "torchmpm/step_math.h"

namespace torchmpm {
namespace cpu {

// The one model of particles idx[0..n), or -1 where they mix models.
template <typename T, int L>
int shared_model(const StepParams<T>& p, const StepInputs<T>& in, const LaneIndex<L>& idx, int n) {
  if (p.material >= 0) return p.material;
  const int id = in.material_id[idx.v[0]];
  for (int l = 1; l < n; ++l)
    if (in.material_id[idx.v[l]] != id) return -1;
  return id;
}

// particle_material of a batch whose particles follow model `id`.
template <typename T, int L>
ParticleMaterial<Lanes<T, L>> lane_particle_material(const StepInputs<T>& in, const LaneIndex<L>& idx, int id) {
  using V = Lanes<T, L>;
  constexpr int Q = PlasticParams<T>::kSize;
  ParticleMaterial<V> m;
  m.id = id;
  m.mu = gather(in.mu, idx);
  m.lam = gather(in.lam, idx);
  m.q = PlasticParams<V>::zero();
  if (in.plastic != nullptr) {
    V q[Q];
    for (int k = 0; k < Q; ++k) q[k] = gather(in.plastic + k, idx * Q);
    m.q = PlasticParams<V>::load(q);
  }
  m.Jp = in.Jp != nullptr ? gather(in.Jp, idx) : V(T(1));
  return m;
}

// Writes lanes [0, n) of a batch's plastic-parameter cotangents to a.plastic.
template <typename T, int L>
void store_plastic_lanes(const PlasticParams<Lanes<T, L>>& q, const LaneIndex<L>& idx, int n, T* plastic) {
  constexpr int Q = PlasticParams<T>::kSize;
  Lanes<T, L> v[Q];
  q.store(v);
  for (int l = 0; l < n; ++l)
    for (int k = 0; k < Q; ++k) plastic[int64_t(idx.v[l]) * Q + k] = v[k][l];
}

// F's factorizations for a batch, and lane l's as the scalar code takes them.
template <typename T, int D, int L = kLanes<T>>
struct LaneFactorizations {
  bool has_svd = false, has_polar = false;
  Svd<Lanes<T, L>, D> svd;
  Polar<Lanes<T, L>, D> polar;
  Svd<T, D> svd_lane;
  Polar<T, D> polar_lane;

  // Computes what the flags ask for.
  void compute(const Mat<Lanes<T, L>, D>& F) {
    if (has_svd) svd = torchmpm::svd(F);
    if (has_polar) polar = torchmpm::polar(F);
  }
  Factorization<T, D> lane(int l) {
    Factorization<T, D> f;
    if (has_svd) {
      T U[D * D], W[D * D], s[D];
      get_lane(svd.U, l, U);
      get_lane(svd.V, l, W);
      get_lane(svd.s, l, s);
      svd_lane.U = Mat<T, D>::load(U);
      svd_lane.V = Mat<T, D>::load(W);
      svd_lane.s = Vec<T, D>::load(s);
      f.svd = &svd_lane;
    }
    if (has_polar) {
      T R[D * D];
      get_lane(polar.R, l, R);
      polar_lane.R = Mat<T, D>::load(R);
      polar_lane.tr_s = polar.tr_s[l];
      f.polar = &polar_lane;
    }
    return f;
  }
};

// The factorizations of F the stresses of particles idx[0..n) read.
template <typename T, int D, int L>
LaneFactorizations<T, D, L> stress_factorizations(const StepParams<T>& p, const StepInputs<T>& in,
                                                  const LaneIndex<L>& idx, int n, const Mat<Lanes<T, L>, D>& F) {
  LaneFactorizations<T, D, L> f;
  for (int l = 0; l < n; ++l) {
    const StressFactorization k = stress_factorization(particle_model(p, in, idx.v[l]));
    f.has_svd = f.has_svd || k == kSvdFactorization;
    f.has_polar = f.has_polar || k == kPolarFactorization;
  }
  f.compute(F);
  return f;
}

// The SVD of F* where a return map of particles idx[0..n) reads it.
template <typename T, int D, int L>
LaneFactorizations<T, D, L> return_map_factorizations(const StepParams<T>& p, const StepInputs<T>& in,
                                                      const LaneIndex<L>& idx, int n,
                                                      const Mat<Lanes<T, L>, D>& Fs) {
  LaneFactorizations<T, D, L> f;
  for (int l = 0; l < n; ++l) f.has_svd = f.has_svd || return_map_uses_svd(particle_model(p, in, idx.v[l]));
  f.compute(Fs);
  return f;
}

// P_mat(F) + F S of a batch (F: its particles' F, gathered).
template <typename T, int D, int L = kLanes<T>>
Mat<Lanes<T, L>, D> lane_material_total_pk1(const StepParams<T>& p, const StepInputs<T>& in,
                                            const LaneBatch<T, D>& lb, const Mat<Lanes<T, L>, D>& F) {
  using V = Lanes<T, L>;
  const int id = shared_model(p, in, lb.i, L);
  if (id >= 0) {
    Mat<V, D> P = material_pk1<V, D>(lane_particle_material(in, lb.i, id), F);
    if (in.S != nullptr) {
      Mat<V, D> S;
      gather_lanes(S, in.S, lb.i);
      P = P + matmul(F, S);
    }
    return P;
  }
  LaneFactorizations<T, D, L> f = stress_factorizations<T, D, L>(p, in, lb.i, L, F);
  Mat<V, D> P;
  for (int l = 0; l < L; ++l) {
    T Fl[D * D], Pl[D * D];
    get_lane(F, l, Fl);
    particle_total_pk1<T, D>(p, in, lb.i.v[l], Mat<T, D>::load(Fl), f.lane(l)).store(Pl);
    set_lane(P, l, Pl);
  }
  return P;
}

// particle_return_map of a batch; padding lanes repeat a particle: same values, same stores.
template <typename T, int D, int L = kLanes<T>>
void lane_return_map(const StepParams<T>& p, const StepInputs<T>& in, const LaneBatch<T, D>& lb,
                     Mat<Lanes<T, L>, D>& Fn, T* F_trial, T* Jp_out) {
  using V = Lanes<T, L>;
  const int id = shared_model(p, in, lb.i, L);
  if (id >= 0) {
    const ParticleMaterial<V> m = lane_particle_material(in, lb.i, id);
    const Mat<V, D> Fs = Fn;
    if (F_trial != nullptr) scatter_lanes(F_trial, lb.i, Fs);
    V Jp = m.Jp;
    return_map<V, D>(m, Fs, Fn, Jp);
    if (Jp_out != nullptr && id == kSnow) scatter(Jp_out, lb.i, Jp);
    return;
  }
  LaneFactorizations<T, D, L> f = return_map_factorizations<T, D, L>(p, in, lb.i, L, Fn);
  for (int l = 0; l < L; ++l) {
    T Fl[D * D];
    get_lane(Fn, l, Fl);
    Mat<T, D> F = Mat<T, D>::load(Fl);
    particle_return_map<T, D>(p, in, lb.i.v[l], F, F_trial, Jp_out, f.lane(l).svd);
    F.store(Fl);
    set_lane(Fn, l, Fl);
  }
}

// The backward's first pass over all particles (particle_return_map_vjp): in
// runs of L consecutive particles that share one lane SVD of their F*, or, in a
// scene that mixes models particle by particle, in batches of one model.
template <typename T, int D, int L = kLanes<T>>
void return_map_backward(const StepParams<T>& p, const GradMask& need, const StepInputs<T>& in, const T* F_trial,
                         const T* gF_out, const T* gJp_out, T* gF_star, const MaterialGradArrays<T>& a) {
  using V = Lanes<T, L>;
  // Particles idx[0..n), of model id (-1: mixed or outside the table).
  auto batch = [&](const LaneIndex<L>& idx, int n, int id) {
    if (id >= 0) {
      Mat<V, D> Fs, gFn, gFs;
      gather_lanes(Fs, F_trial, idx);
      gather_lanes(gFn, gF_out, idx);
      MaterialGrads<V> g = MaterialGrads<V>::zero();
      const V gJpn = gJp_out != nullptr ? gather(gJp_out, idx) : V(T(0));
      return_map_vjp<V, D>(lane_particle_material(in, idx, id), Fs, gFn, gJpn, gFs, g);
      scatter_lanes(gF_star, idx, gFs);  // padding lanes repeat the last particle: its own values
      if (need.mu) scatter(a.mu, idx, g.mu);
      if (need.lam) scatter(a.lam, idx, g.lam);
      if (need.Jp) scatter(a.Jp, idx, g.Jp);
      if (need.plastic) store_plastic_lanes(g.q, idx, n, a.plastic);
      return;
    }
    Mat<V, D> Fs;
    gather_lanes(Fs, F_trial, idx);
    LaneFactorizations<T, D, L> f = return_map_factorizations<T, D, L>(p, in, idx, n, Fs);
    for (int l = 0; l < n; ++l)
      particle_return_map_vjp<T, D>(p, need, in, idx.v[l], F_trial, gF_out, gJp_out, gF_star, a, f.lane(l).svd);
  };
  if (p.material < 0) {
    for_each_model_batch<L>(group_by_model(p, in), [](int) { return true; }, batch);
    return;
  }
  step_parallel_for(0, p.batch * p.n_particles, 4096, [&](int64_t lo, int64_t hi) {
    for (int64_t i0 = lo; i0 < hi; i0 += L) {
      const int n = static_cast<int>(hi - i0 < L ? hi - i0 : L);
      LaneIndex<L> idx;
      for (int l = 0; l < L; ++l) idx.v[l] = static_cast<int32_t>(i0 + (l < n ? l : n - 1));
      batch(idx, n, shared_model(p, in, idx, n));
    }
  });
}

// particle_stress_vjp of a batch into g.F, g.mu, g.lam and a. Real lanes only,
// as it adds into arrays; the padding lanes then copy the last real one.
template <typename T, int D, int L = kLanes<T>>
void lane_material_pk1_vjp(const StepParams<T>& p, const GradMask& need, const StepInputs<T>& in,
                           const LaneBatch<T, D>& lb, const Mat<Lanes<T, L>, D>& F, const Mat<Lanes<T, L>, D>& gP,
                           ParticleGrads<Lanes<T, L>, D>& g, const MaterialGradArrays<T>& a) {
  T Fl[D * D], gPl[D * D], gFl[D * D];
  const int id = shared_model(p, in, lb.i, lb.n);
  if (id >= 0) {
    using V = Lanes<T, L>;
    MaterialGrads<V> gm = MaterialGrads<V>::zero();
    if (need.mu) gm.mu = gather(a.mu, lb.i);
    if (need.lam) gm.lam = gather(a.lam, lb.i);
    if (need.plastic) {
      constexpr int Q = PlasticParams<T>::kSize;
      V q[Q];
      for (int k = 0; k < Q; ++k) q[k] = gather(a.plastic + k, lb.i * Q);
      gm.q = PlasticParams<V>::load(q);
    }
    if (need.Jp) gm.Jp = gather(a.Jp, lb.i);
    material_pk1_vjp<V, D>(lane_particle_material(in, lb.i, id), F, gP, g.F, gm);
    g.mu = gm.mu;
    g.lam = gm.lam;
    if (need.plastic) store_plastic_lanes(gm.q, lb.i, lb.n, a.plastic);
    if (need.Jp)
      for (int l = 0; l < lb.n; ++l) a.Jp[lb.i.v[l]] = gm.Jp[l];
  } else {
  LaneFactorizations<T, D, L> f = stress_factorizations<T, D, L>(p, in, lb.i, lb.n, F);
  for (int l = 0; l < lb.n; ++l) {
    get_lane(F, l, Fl);
    get_lane(gP, l, gPl);
    get_lane(g.F, l, gFl);
    Mat<T, D> gFm = Mat<T, D>::load(gFl);
    T gmu, glam;
    particle_stress_vjp<T, D>(p, need, in, lb.i.v[l], Mat<T, D>::load(Fl), Mat<T, D>::load(gPl), gFm, gmu, glam, a,
                              f.lane(l));
    gFm.store(gFl);
    set_lane(g.F, l, gFl);
    g.mu.set(l, gmu);
    g.lam.set(l, glam);
  }
  }
  get_lane(g.F, lb.n - 1, gFl);
  for (int l = lb.n; l < L; ++l) {
    set_lane(g.F, l, gFl);
    g.mu.set(l, g.mu[lb.n - 1]);
    g.lam.set(l, g.lam[lb.n - 1]);
  }
}

// ---- the passes of a scene that mixes models particle by particle, grouped by model ----

// P_mat(F) + F S of every particle into P ([B*N, D, D], particle order).
template <typename T, int D, int L = kLanes<T>>
void grouped_total_pk1(const StepParams<T>& p, const StepInputs<T>& in, const ModelGroups& groups, T* P) {
  using V = Lanes<T, L>;
  for_each_model_batch<L>(groups, [](int) { return true; }, [&](const LaneIndex<L>& idx, int n, int id) {
    Mat<V, D> F, Pl;
    gather_lanes(F, in.F, idx);
    if (id >= 0) {
      Pl = material_pk1<V, D>(lane_particle_material(in, idx, id), F);
      if (in.S != nullptr) {
        Mat<V, D> S;
        gather_lanes(S, in.S, idx);
        Pl = Pl + matmul(F, S);
      }
    } else {
      for (int l = 0; l < n; ++l) {
        T Fl[D * D], out[D * D];
        get_lane(F, l, Fl);
        particle_total_pk1<T, D>(p, in, idx.v[l], Mat<T, D>::load(Fl)).store(out);
        set_lane(Pl, l, out);
      }
      T last[D * D];  // padding lanes repeat the last particle
      get_lane(Pl, n - 1, last);
      for (int l = n; l < L; ++l) set_lane(Pl, l, last);
    }
    scatter_lanes(P, idx, Pl);
  });
}

// The return maps of every particle whose model has one: F holds F* ([B*N, D,
// D]) and becomes Z(F*); snow's new Jp goes to Jp_out (when not null).
template <typename T, int D, int L = kLanes<T>>
void grouped_return_map(const StepParams<T>& p, const StepInputs<T>& in, const ModelGroups& groups, T* F,
                        T* Jp_out) {
  using V = Lanes<T, L>;
  auto wants = [](int id) { return id < 0 || has_return_map(id); };
  for_each_model_batch<L>(groups, wants, [&](const LaneIndex<L>& idx, int n, int id) {
    if (id >= 0) {
      const ParticleMaterial<V> m = lane_particle_material(in, idx, id);
      Mat<V, D> Fs, Fn;
      gather_lanes(Fs, F, idx);
      V Jp = m.Jp;
      return_map<V, D>(m, Fs, Fn, Jp);
      scatter_lanes(F, idx, Fn);  // padding lanes repeat the last particle: its own values
      if (Jp_out != nullptr && id == kSnow) scatter(Jp_out, idx, Jp);
      return;
    }
    for (int l = 0; l < n; ++l) {
      Mat<T, D> Fl = Mat<T, D>::load(F + int64_t(idx.v[l]) * D * D);
      particle_return_map<T, D>(p, in, idx.v[l], Fl, nullptr, Jp_out);
      Fl.store(F + int64_t(idx.v[l]) * D * D);
    }
  });
}

// The stress VJPs of every particle: gP ([B*N, D, D], particle order) the
// cotangents of P_mat; adds into gF (when need.F) and writes the totals of the
// mu, lam cotangents (from the return maps' in a.mu, a.lam), adding the plastic
// and Jp ones into a.
template <typename T, int D, int L = kLanes<T>>
void grouped_pk1_vjp(const StepParams<T>& p, const GradMask& need, const StepInputs<T>& in,
                     const ModelGroups& groups, const T* gP, T* gF, const MaterialGradArrays<T>& a) {
  using V = Lanes<T, L>;
  constexpr int Q = PlasticParams<T>::kSize;
  for_each_model_batch<L>(groups, [](int) { return true; }, [&](const LaneIndex<L>& idx, int n, int id) {
    if (id >= 0) {
      Mat<V, D> F, gPl, gFl = Mat<V, D>::zero();
      gather_lanes(F, in.F, idx);
      gather_lanes(gPl, gP, idx);
      if (need.F) gather_lanes(gFl, gF, idx);
      MaterialGrads<V> gm = MaterialGrads<V>::zero();
      if (need.mu) gm.mu = gather(a.mu, idx);
      if (need.lam) gm.lam = gather(a.lam, idx);
      if (need.plastic) {
        V q[Q];
        for (int k = 0; k < Q; ++k) q[k] = gather(a.plastic + k, idx * Q);
        gm.q = PlasticParams<V>::load(q);
      }
      if (need.Jp) gm.Jp = gather(a.Jp, idx);
      material_pk1_vjp<V, D>(lane_particle_material(in, idx, id), F, gPl, gFl, gm);
      // Padding lanes repeat the last particle and computed its values: storing them is harmless.
      if (need.F) scatter_lanes(gF, idx, gFl);
      if (need.mu) scatter(a.mu, idx, gm.mu);
      if (need.lam) scatter(a.lam, idx, gm.lam);
      if (need.plastic) store_plastic_lanes(gm.q, idx, n, a.plastic);
      if (need.Jp) scatter(a.Jp, idx, gm.Jp);
      return;
    }
    for (int l = 0; l < n; ++l) {
      const int64_t i = idx.v[l];
      Mat<T, D> gFl = need.F ? Mat<T, D>::load(gF + i * D * D) : Mat<T, D>::zero();
      T gmu, glam;
      particle_stress_vjp<T, D>(p, need, in, i, Mat<T, D>::load(in.F + i * D * D), Mat<T, D>::load(gP + i * D * D),
                                gFl, gmu, glam, a);
      if (need.F) gFl.store(gF + i * D * D);
      if (need.mu) a.mu[i] = gmu;
      if (need.lam) a.lam[i] = glam;
    }
  });
}

}  // namespace cpu
}  // namespace torchmpm
