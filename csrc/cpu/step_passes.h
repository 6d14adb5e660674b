// The passes of the CPU step (the forward and the backward of one MLS-MPM step
// over a batch), templated on kViscous: whether the step has a Kelvin-Voigt
// viscosity (docs/physics.md), and kImpulse: whether it sums the impulse each
// collider receives (free bodies; docs/physics.md). step_cpu.cpp compiles them
// without either, exactly the elastic step's code; step_cpu_viscous.cpp with a
// viscosity and step_cpu_impulse.cpp with impulses, each in its own translation
// unit, so that those instantiations leave the compiler's inlining (and so the
// rounding) of the others as it was. Included by those files only: the
// templates keep internal linkage there, as in one file.
//
// Binning, scatter P2G (two phases of plane chunks, no atomics), the grid update
// and boundary on the touched nodes, G2P on SIMD lanes. The backward recomputes
// the grid from the step's inputs instead of storing it, scattering P2G and the
// G2P cotangent in one pass, then runs the particle backward on lanes. A batch
// runs either pass by pass over all its elements or element by element
// (forward_batch, backward_batch; batch_parallel.h).
#pragma once

#include <ATen/Parallel.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/empty_like.h>
#include <ATen/ops/zeros.h>

#include "../step_host.h"
#include "adaptive_threads.h"
#include "batch_parallel.h"
#include "binning.h"
#include "collider_table.h"
#include "lane_batch.h"
#include "lane_materials.h"
#include "lanes.h"
#include "node_rows.h"
#include "output_pool.h"
#include "scatter_p2g.h"
#include "workspace.h"
#include "torchmpm/step_math.h"

namespace torchmpm {
namespace cpu {
namespace {  // NOLINT(google-build-namespaces): internal linkage in each of the two files, see above

template <typename T>
using Inputs = StepInputs<T>;

template <typename T>
void check_cpu_limits(const StepParams<T>& p, const StepArgs& a) {
  // The SIMD gathers address one batch element's grid with 32-bit offsets.
  TORCH_CHECK_VALUE(p.n_nodes * 8 < int64_t(INT32_MAX), "mpm_step (CPU): grid_res ", a.grid_res,
                    " has ", p.n_nodes, " nodes; the CPU backend supports at most ", INT32_MAX / 8,
                    " nodes per grid");
  TORCH_CHECK_VALUE(p.batch * p.n_particles * 9 < int64_t(INT32_MAX), "mpm_step (CPU): B * N = ",
                    p.batch * p.n_particles, " particles; the CPU backend supports at most ", INT32_MAX / 9);
}

template <typename T, int D>
Bins bin_or_throw(const StepParams<T>& p, const T* x, const StepArgs& a) {
  check_cpu_limits(p, a);
  Bins bins = bin_particles<T, D>(p, x);
  TORCH_CHECK_VALUE(bins.bad_count == 0,
                    out_of_grid_message(bins.bad_count, bins.first_bad, p.n_particles, a.grid_res));
  return bins;
}

// Node grids hold kFwdW values per node in the forward (m, then p or v*) and
// kBwdW in the backward (m, p or v*; then dL/dm, dL/dp, which first collect
// dL/dv*). D + 1 <= 4 values each.
constexpr int kFwdW = 4;
constexpr int kBwdW = 8;

// The batch's particle state into the tape (v, C, F, S, m, vol), and its Lame
// parameters.
template <typename T, int L, int D>
void gather_state(const Inputs<T>& in, const LaneIndex<L>& i, ParticleTape<Lanes<T, L>, D>& t, Lanes<T, L>& mu,
                  Lanes<T, L>& lam) {
  gather_lanes(t.v, in.v, i);
  gather_lanes(t.C, in.C, i);
  gather_lanes(t.F, in.F, i);
  if (in.S != nullptr) {
    gather_lanes(t.S, in.S, i);
  } else {
    t.S = Mat<Lanes<T, L>, D>::zero();
  }
  t.m = gather(in.mass, i);
  t.vol = gather(in.volume, i);
  mu = gather(in.mu, i);
  lam = gather(in.lam, i);
}

// P2G (steps 1-4): N (m, m v + G dpos) into lanes [0, 1 + D) of a W-wide grid
// that is zero on the touched nodes. With W = kBwdW, also keeps each particle's
// stress P ([B*N, D, D], sorted order) and scatters the G2P cotangent
// N (0, gv_tot + c4 gC_tot dpos) into lanes [4, 5 + D). kViscous: G with the
// viscous stress of in.viscosity (docs/physics.md); without, the code is the
// elastic step's own. kMoments (the forward with fields, W = kBwdW): the mass
// moments (set_moment_records) into lanes [4, 5 + D) instead of the cotangent.
template <typename T, int D, int W, bool kViscous, bool kMoments = false>
void p2g(const StepParams<T>& p, const Bins& bins, const PlaneChunks& ch, const Inputs<T>& in, const T* P_grouped,
         T* grid, T* P_out, const T* gxo, const T* gvo, const T* gCo, const T* gFo) {
  constexpr int L = kLanes<T>;
  using V = Lanes<T, L>;
  const T c4 = T(4) * p.inv_dx * p.inv_dx;
  scatter_to_grid<T, D, W>(p, bins, ch, in.x, grid, [&](const LaneBatch<T, D>& lb, ScatterRecord<T, D, W>* rec) {
    ParticleTape<V, D> st;
    V mu, lam;
    gather_state<T, L, D>(in, lb.i, st, mu, lam);
    Mat<V, D> P;
    if (P_grouped != nullptr)
      gather_lanes(P, P_grouped, lb.i);
    else
      P = uses_material_path(p) ? lane_material_total_pk1<T, D>(p, in, lb, st.F)
                                : lane_total_pk1<T, D, L>(p, st.F, mu, lam, in.S ? &st.S : nullptr);
    Mat<V, D> G = affine_momentum<T, V, D>(p, P, st.F, st.C, st.m, st.vol);
    if constexpr (kViscous) add_viscous_momentum<T, V, D>(p, st.F, st.C, st.vol, gather(in.viscosity, lb.i), G);
    Vec<V, D> mv;
    for (int d = 0; d < D; ++d) mv[d] = st.m * st.v[d];
    set_affine_records<T, D, W>(lb, rec, 0, st.m, mv, G, p.dx);
    if constexpr (kMoments) {
      set_moment_records<T, D, W>(lb, rec, 4, st.m, p.dx);
    } else if constexpr (W == kBwdW) {
      scatter_lanes(P_out, lb.j, P);
      Vec<V, D> gx, gv, gv_tot;
      Mat<V, D> gC, gF, gC_tot;
      gather_lanes(gx, gxo, lb.i);
      gather_lanes(gv, gvo, lb.i);
      gather_lanes(gC, gCo, lb.i);
      gather_lanes(gF, gFo, lb.i);
      g2p_output_cotangents<T, V, D>(p, st.F, gx, gv, gC, gF, gv_tot, gC_tot);
      set_affine_records<T, D, W>(lb, rec, 4, V(T(0)), gv_tot, V(c4) * gC_tot, p.dx);
    }
  });
}

// A scene that mixes models particle by particle runs its stress, return map and
// their VJPs grouped by model (model_groups.h): P holds every particle's stress
// ([B*N, D, D], particle order) for P2G, then, in the backward, its cotangent.
template <typename T, int D>
struct ModelGrouping {
  bool active = false;
  ModelGroups groups;
  T* P = nullptr;

  ModelGrouping(const StepParams<T>& p, const Inputs<T>& in) : active(p.material < 0) {
    if (!active) return;
    groups = group_by_model(p, in);
    P = workspace<T>(kParticleStress, p.batch * p.n_particles * D * D);
    grouped_total_pk1<T, D>(p, in, groups, P);
  }
  bool needs_stress_vjp(const GradMask& need) const {
    return need.F || need.mu || need.lam || need.plastic || need.Jp;
  }
};

template <typename T, int D, int W>
void zero_touched(const StepParams<T>& p, const Bins& bins, const NodeRows& rows, T* grid) {
  for_each_touched_node<T, D>(p, bins, rows, [&](const int*, int64_t lin) {
    for (int c = 0; c < W; ++c) grid[lin * W + c] = T(0);
  });
}

// G2P (step 7) and the return map of one lane batch from its grid grid_b
// ([n_nodes][W]: m, v* of the batch's element). grouped: the return maps follow,
// grouped by model (ModelGrouping): Fo and F_trial get F*.
template <typename T, int D, int W>
void g2p_lanes(const StepParams<T>& p, const Inputs<T>& in, const LaneBatch<T, D>& lb, const T* grid_b, T* xo,
               T* vo, T* Co, T* Fo, T* F_trial, T* Jp_out, bool grouped = false) {
  constexpr int L = kLanes<T>;
  using V = Lanes<T, L>;
  const LaneIndex<L> base = lb.base * W;
  Vec<V, D> x, xn, vn;
  Mat<V, D> F, Cn, Fn;
  gather_lanes(x, in.x, lb.i);
  gather_lanes(F, in.F, lb.i);
  auto gather_grid = [&](auto&& load_v) { g2p_gather<T, V, D>(p, lb.s, load_v, x, F, xn, vn, Cn, Fn); };
  if (all_lanes_equal(lb.base)) {
    // One stencil for every lane: each node's v* once, broadcast (the same bits as the transpose).
    const T* node0 = grid_b + static_cast<int64_t>(lb.base.v[0]) * W;
    gather_grid([&](int64_t off, V (&v)[D]) {
      for (int c = 0; c < D; ++c) v[c] = V(node0[off * W + 1 + c]);
    });
  } else {
    gather_grid([&](int64_t off, V (&v)[D]) {
      V rec[W];  // (m, v*) of each lane's node
      load_records<W>(grid_b, base + static_cast<int32_t>(off * W), rec);
      for (int c = 0; c < D; ++c) v[c] = rec[1 + c];
    });
  }
  if (grouped) {
    if (F_trial != nullptr) scatter_lanes(F_trial, lb.i, Fn);
  } else if (uses_material_path(p)) {
    lane_return_map<T, D>(p, in, lb, Fn, F_trial, Jp_out);
  }
  scatter_lanes(xo, lb.i, xn);
  scatter_lanes(vo, lb.i, vn);
  scatter_lanes(Co, lb.i, Cn);
  scatter_lanes(Fo, lb.i, Fn);
}

// F_trial, Jp_out: G2P's F* and snow's new Jp (null when not wanted). kImpulse:
// the colliders' impulses summed per node chunk into imp.
template <typename T, int D, bool kViscous, bool kImpulse = false>
void forward_impl(const StepParams<T>& p, const StepArgs& a, const Inputs<T>& in, T* xo, T* vo, T* Co,
                  T* Fo, T* F_trial, T* Jp_out, const ImpulseRows& imp = ImpulseRows{}) {
  constexpr int W = kFwdW;
  const Bins bins = bin_or_throw<T, D>(p, in.x, a);
  const NodeRows rows = touched_rows<T, D>(p, bins);
  const PlaneChunks ch = plane_chunks<T, D>(p, bins);
  T* grid = workspace<T>(kGrid, p.batch * p.n_nodes * W);
  zero_touched<T, D, W>(p, bins, rows, grid);
  const ModelGrouping<T, D> grouping(p, in);
  p2g<T, D, W, kViscous>(p, bins, ch, in, grouping.P, grid, nullptr, nullptr, nullptr, nullptr, nullptr);
  const ColliderTable<T, D> colliders(p);
  auto cull = colliders.row_cull(p.batch * chunks_per_batch(bins.n_rows));
  // Grid update, colliders and walls (step 5, the colliders, step 6): (m, p) ->
  // (m, v*) in place.
  for_each_touched_node_chunked<T, D>(p, bins, rows, [&](int64_t chunk, const int* node, int64_t lin) {
    T* g = grid + lin * W;
    const T m = g[0];
    Vec<T, D> v = Vec<T, D>::zero();
    if (m > T(0)) {
      Vec<T, D> vhat;
      for (int d = 0; d < D; ++d) vhat[d] = g[1 + d] / m;
      v = node_velocity<T, D>(p, vhat);
      if (colliders.count > 0) {
        const NodeColliders<T, D> near = colliders.at(cull, chunk, node, lin, p.n_nodes);
        if constexpr (kImpulse) {
          if (near.k >= 0)
            v = apply_colliders_impulse<T, D>(colliders.count, near, node_position<T, D>(node, p.dx), v, m,
                                              [&](int k) { return imp.row(chunk, k); });
        } else {
          if (near.k >= 0) v = apply_colliders<T, D>(colliders.count, near, node_position<T, D>(node, p.dx), v);
        }
      }
      v = apply_boundary<T, D>(v, node, p.boundary);
    }
    for (int d = 0; d < D; ++d) g[1 + d] = v[d];
  });
  // G2P (step 7), kLanes particles at a time.
  for_each_lane_batch<T, D>(p, bins, in.x, particle_grain<D>(), [&](const LaneBatch<T, D>& lb) {
    g2p_lanes<T, D, W>(p, in, lb, grid + lb.b * p.n_nodes * W, xo, vo, Co, Fo, F_trial, Jp_out, grouping.active);
  });
  if (grouping.active) grouped_return_map<T, D>(p, in, grouping.groups, Fo, Jp_out);
}

// The particle backward of one lane batch (supplement eqs 72-101 and the
// material's VJP) from its grid grid_b ([n_nodes][W]: m, v* | dL/dm, dL/dp of
// the batch's element) and the stresses P_sorted of the P2G pass.
template <typename T, int D, int W, bool kViscous>
void backward_lanes(const StepParams<T>& p, const GradMask& need, const Inputs<T>& in, const LaneBatch<T, D>& lb,
                    const T* grid_b, const T* P_sorted, const T* gxo, const T* gvo, const T* gCo, const T* gFo,
                    T* gx, T* gv, T* gC, T* gF, T* gmass, T* gvol, T* gmu, T* glam, T* gS, T* geta,
                    const MaterialGradArrays<T>& ga, T* gP_grouped = nullptr) {
  constexpr int L = kLanes<T>;
  using V = Lanes<T, L>;
  const LaneIndex<L> base = lb.base * W;
  ParticleTape<V, D> t;
  V mu, lam;
  gather_state<T, L, D>(in, lb.i, t, mu, lam);
  gather_lanes(t.P, P_sorted, lb.j);
  gather_lanes(t.gx, gxo, lb.i);
  gather_lanes(t.gv, gvo, lb.i);
  gather_lanes(t.gC, gCo, lb.i);
  gather_lanes(t.gF, gFo, lb.i);
  auto at = [&](int64_t off) { return base + static_cast<int32_t>(off * W); };
  ParticleGrads<V, D> g;
  Mat<V, D> gP;
  V eta = V(T(0)), g_eta = V(T(0));
  if constexpr (kViscous) eta = gather(in.viscosity, lb.i);
  auto stencil_backward = [&](auto&& load_node) {
    particle_backward_stencil<T, V, D, kViscous>(p, need, lb.s, load_node, t, g, gP, eta, g_eta);
  };
  if (all_lanes_equal(lb.base)) {
    // One stencil for every lane (as in g2p_lanes): each node's record once, broadcast.
    const T* node0 = grid_b + static_cast<int64_t>(lb.base.v[0]) * W;
    stencil_backward([&](int64_t off, V (&v)[D], V (&gp)[D], V& gm) {
      const T* r = node0 + off * W;
      for (int c = 0; c < D; ++c) {
        v[c] = V(r[1 + c]);
        gp[c] = V(r[5 + c]);
      }
      gm = V(r[4]);
    });
  } else {
    stencil_backward([&](int64_t off, V (&v)[D], V (&gp)[D], V& gm) {
      V rec[W];  // (m, v*, pad | dL/dm, dL/dp, pad) of each lane's node
      load_records<W>(grid_b, at(off), rec);
      for (int c = 0; c < D; ++c) {
        v[c] = rec[1 + c];
        gp[c] = rec[5 + c];
      }
      gm = rec[4];
    });
  }
  const bool grouped = gP_grouped != nullptr;
  if (grouped) {
    scatter_lanes(gP_grouped, lb.i, gP);  // the stress VJPs follow, grouped by model (ModelGrouping)
  } else if (uses_material_path(p)) {
    if (need.F || need.mu || need.lam || need.plastic || need.Jp)
      lane_material_pk1_vjp<T, D>(p, need, in, lb, t.F, gP, g, ga);
  } else if (need.F || need.mu || need.lam) {
    lane_pk1_vjp<T, D, L>(p, t.F, mu, lam, gP, g.F, g.mu, g.lam);
  }
  if (need.x) scatter_lanes(gx, lb.i, g.x);
  if (need.v) scatter_lanes(gv, lb.i, g.v);
  if (need.C) scatter_lanes(gC, lb.i, g.C);
  if (need.F) scatter_lanes(gF, lb.i, g.F);
  if (need.mass) scatter(gmass, lb.i, g.mass);
  if (need.volume) scatter(gvol, lb.i, g.volume);
  if (need.mu && !grouped) scatter(gmu, lb.i, g.mu);
  if (need.lam && !grouped) scatter(glam, lb.i, g.lam);
  if (need.actuation) scatter_lanes(gS, lb.i, g.S);
  if constexpr (kViscous)
    if (need.viscosity) scatter(geta, lb.i, g_eta);
}

// geta: the viscosity's cotangent (kViscous; null when not wanted). kImpulse:
// gimp holds the cotangents of the colliders' impulses,
// [batch][count][ImpulseLayout::kStride].
template <typename T, int D, bool kViscous, bool kImpulse = false>
void backward_impl(const StepParams<T>& p, const StepArgs& a, const GradMask& need, const Inputs<T>& in,
                   const T* gxo, const T* gvo, const T* gCo, const T* gFo, T* gx, T* gv, T* gC, T* gF,
                   T* gmass, T* gvol, T* gmu, T* glam, T* gS, const ColliderGradRows& cgrad, T* gq, T* gJp,
                   T* geta, const T* gimp = nullptr) {
  const MaterialGradArrays<T> ga{gmu, glam, gq, gJp};
  constexpr int W = kBwdW;
  const Bins bins = bin_or_throw<T, D>(p, in.x, a);
  const NodeRows rows = touched_rows<T, D>(p, bins);
  const PlaneChunks ch = plane_chunks<T, D>(p, bins);
  // The recomputed grid and the cotangents share one W-wide node; nodes no
  // particle reaches are never touched.
  T* grid = workspace<T>(kGrid, p.batch * p.n_nodes * W);
  T* P_sorted = workspace<T>(kStress, bins.size * D * D);
  zero_touched<T, D, W>(p, bins, rows, grid);
  const ModelGrouping<T, D> grouping(p, in);
  // One scatter: P2G and the backward of G2P onto the grid,
  // dL/dv*_i = sum_p N (gv_tot + c4 gC_tot dpos).
  p2g<T, D, W, kViscous>(p, bins, ch, in, grouping.P, grid, P_sorted, gxo, gvo, gCo, gFo);
  // Grid update, colliders and walls, and their VJP (supplement D, E, L):
  // (m, p | 0, dL/dv*) -> (m, v* | dL/dm, dL/dp). The collider pose/velocity
  // cotangents are summed per fixed chunk of nodes into cgrad (the caller adds
  // the chunks in chunk order).
  const ColliderTable<T, D> colliders(p);
  auto cull = colliders.row_cull(p.batch * chunks_per_batch(bins.n_rows));
  const bool need_colliders = cgrad.acc != nullptr;
  for_each_touched_node_chunked<T, D>(p, bins, rows, [&](int64_t chunk, const int* node, int64_t lin) {
    T* g = grid + lin * W;
    const T m = g[0];
    Vec<T, D> v = Vec<T, D>::zero(), gp = Vec<T, D>::zero();
    T gm = T(0);
    if (m > T(0)) {
      Vec<T, D> vhat, g_vstar;
      for (int d = 0; d < D; ++d) {
        vhat[d] = g[1 + d] / m;
        g_vstar[d] = g[5 + d];
      }
      const Vec<T, D> vpre = node_velocity<T, D>(p, vhat);
      Vec<T, D> vcol = vpre;
      const Vec<T, D> xi = node_position<T, D>(node, p.dx);
      NodeColliders<T, D> get{nullptr, nullptr, nullptr, -1};
      if (colliders.count > 0) get = colliders.at(cull, chunk, node, lin, p.n_nodes);
      if (get.k >= 0) vcol = apply_colliders<T, D>(colliders.count, get, xi, vpre);
      v = apply_boundary<T, D>(vcol, node, p.boundary);
      Vec<T, D> gvpre = apply_boundary_vjp<T, D>(vcol, node, p.boundary, g_vstar);
      if constexpr (kImpulse) {
        T gm_impulse = T(0);
        if (get.k >= 0)
          gvpre = apply_colliders_impulse_vjp<T, D>(
              colliders.count, get, xi, vpre, gvpre, need_colliders,
              [&](int k, const ColliderGrad<T, D>& cg) { add_collider_grad(cgrad.row(chunk, k), cg); },
              gimp + (lin / p.n_nodes) * colliders.count * ImpulseLayout::kStride, m, gm_impulse);
        grid_update_vjp<T, D>(m, vhat, gvpre, gp, gm);
        gm += gm_impulse;
      } else {
        if (get.k >= 0)
          gvpre = apply_colliders_vjp<T, D>(colliders.count, get, xi, vpre, gvpre, need_colliders,
                                            [&](int k, const ColliderGrad<T, D>& cg) {
                                              add_collider_grad(cgrad.row(chunk, k), cg);
                                            });
        grid_update_vjp<T, D>(m, vhat, gvpre, gp, gm);
      }
    }
    g[4] = gm;
    for (int d = 0; d < D; ++d) {
      g[1 + d] = v[d];
      g[5 + d] = gp[d];
    }
  });

  for_each_lane_batch<T, D>(p, bins, in.x, backward_lane_grain<D>(), [&](const LaneBatch<T, D>& lb) {
    backward_lanes<T, D, W, kViscous>(p, need, in, lb, grid + lb.b * p.n_nodes * W, P_sorted, gxo, gvo, gCo, gFo,
                                      gx, gv, gC, gF, gmass, gvol, gmu, glam, gS, geta, ga,
                                      grouping.active ? grouping.P : nullptr);
  });
  if (grouping.active && grouping.needs_stress_vjp(need))
    grouped_pk1_vjp<T, D>(p, need, in, grouping.groups, grouping.P, gF, ga);
}

// The step of the whole batch: forward_impl's passes over all elements, or with
// by_element each element's whole step as one task (batch_parallel.h).
template <typename T, int D, bool kViscous>
void forward_batch(const StepParams<T>& p, const StepArgs& a, const Inputs<T>& in, T* xo, T* vo, T* Co, T* Fo,
                   T* F_trial, T* Jp_out, bool by_element) {
  if (!by_element) return forward_impl<T, D, kViscous>(p, a, in, xo, vo, Co, Fo, F_trial, Jp_out);
  check_cpu_limits(p, a);
  const int64_t N = p.n_particles;
  for_each_batch_element(
      p.batch,
      [&](int64_t b) {
        forward_impl<T, D, kViscous>(element_params(p, b), a, element_inputs<T, D>(in, b, N), xo + b * N * D,
                           vo + b * N * D, Co + b * N * D * D, Fo + b * N * D * D,
                           particle_rows(F_trial, b * N, D * D), particle_rows(Jp_out, b * N, 1));
      },
      [&] { bin_or_throw<T, D>(p, in.x, a); });
}

// forward_batch that also sums the impulse each collider receives into impulse
// [batch][count][ImpulseLayout::kStride]: per node chunk, then in chunk order
// (the same for any thread count).
template <typename T, int D, bool kViscous>
void forward_batch_impulse(const StepParams<T>& p, const StepArgs& a, const Inputs<T>& in, T* xo, T* vo, T* Co,
                           T* Fo, T* F_trial, T* Jp_out, T* impulse, bool by_element) {
  const int64_t per_batch = chunks_per_batch(p.n_nodes / p.res[D - 1]);
  ImpulseChunks imp(p.batch * per_batch, per_batch, p.colliders.count);
  if (!by_element) {
    forward_impl<T, D, kViscous, true>(p, a, in, xo, vo, Co, Fo, F_trial, Jp_out, imp.rows(0));
  } else {
    check_cpu_limits(p, a);
    const int64_t N = p.n_particles;
    for_each_batch_element(
        p.batch,
        [&](int64_t b) {
          forward_impl<T, D, kViscous, true>(element_params(p, b), a, element_inputs<T, D>(in, b, N),
                                             xo + b * N * D, vo + b * N * D, Co + b * N * D * D, Fo + b * N * D * D,
                                             particle_rows(F_trial, b * N, D * D), particle_rows(Jp_out, b * N, 1),
                                             imp.rows(b * per_batch));
        },
        [&] { bin_or_throw<T, D>(p, in.x, a); });
  }
  imp.reduce(impulse, p.batch);
}

// backward_impl over the batch, as forward_batch; adds the collider gradients'
// chunks in chunk order into gcolliders (null: not needed).
// kImpulse: with the cotangents gimpulse of the colliders' impulses
// ([batch][count][ImpulseLayout::kStride]).
template <typename T, int D, bool kViscous, bool kImpulse = false>
void backward_batch(const StepParams<T>& p, const StepArgs& a, const GradMask& need, const Inputs<T>& in,
                    const T* gxo, const T* gvo, const T* gCo, const T* gFo, T* gx, T* gv, T* gC, T* gF, T* gmass,
                    T* gvol, T* gmu, T* glam, T* gS, T* gcolliders, T* gq, T* gJp, T* geta, bool by_element,
                    const T* gimpulse = nullptr) {
  const int64_t per_batch = chunks_per_batch(p.n_nodes / p.res[D - 1]);
  ColliderGradChunks cgrad(gcolliders != nullptr ? p.batch * per_batch : 0, per_batch, p.colliders.count);
  if (!by_element) {
    backward_impl<T, D, kViscous, kImpulse>(p, a, need, in, gxo, gvo, gCo, gFo, gx, gv, gC, gF, gmass, gvol, gmu,
                                            glam, gS, cgrad.rows(0), gq, gJp, geta, gimpulse);
  } else {
    check_cpu_limits(p, a);
    const int64_t N = p.n_particles;
    constexpr int DD = D * D;
    for_each_batch_element(
        p.batch,
        [&](int64_t b) {
          const int64_t o = b * N;
          backward_impl<T, D, kViscous, kImpulse>(element_params(p, b), a, need, element_inputs<T, D>(in, b, N),
                              particle_rows(gxo, o, D), particle_rows(gvo, o, D), particle_rows(gCo, o, DD),
                              particle_rows(gFo, o, DD), particle_rows(gx, o, D), particle_rows(gv, o, D),
                              particle_rows(gC, o, DD), particle_rows(gF, o, DD), particle_rows(gmass, o, 1),
                              particle_rows(gvol, o, 1), particle_rows(gmu, o, 1), particle_rows(glam, o, 1),
                              particle_rows(gS, o, DD), cgrad.rows(b * per_batch),
                              particle_rows(gq, o, PlasticParams<T>::kSize), particle_rows(gJp, o, 1),
                              particle_rows(geta, o, 1),
                              kImpulse ? gimpulse + b * p.colliders.count * ImpulseLayout::kStride : nullptr);
        },
        [&] { bin_or_throw<T, D>(p, in.x, a); });
  }
  if (gcolliders != nullptr) cgrad.reduce(gcolliders, p.colliders.batch);
}

}  // namespace
}  // namespace cpu
}  // namespace torchmpm
