// The passes of the CPU step with multi-field contact (docs/physics.md,
// "Multi-field contact"), over those of step_passes.h. Included by
// step_cpu_fields.cpp only (internal linkage, as step_passes.h).
//
// Field k of batch element b is grid element e = b K + k of B K elements
// (field_grids): binning groups the particles by element, so the P2G scatter,
// the touched rows and G2P run as for a batch of B K grids, each particle on its
// own field's. The mass moments a^k ride in the forward's P2G (lanes 5.. of an
// 8-wide node), and in the backward, whose nodes are full, go to a second grid
// in a second scatter.
// The node pass walks each batch element's nodes once with all its fields at
// hand: grid update per field, the contact between fields (multi_field.h), then
// colliders and walls per field. Its backward does the same and the VJPs in
// reverse; the moments' cotangents then go back to the particles in a pass of
// their own. Deterministic as the step without fields: the same fixed chunks,
// per-chunk sums added in chunk order (collider gradients, impulses, dL/dc).
#pragma once

#include <climits>
#include <cstdint>

#include "step_passes.h"
#include "torchmpm/multi_field.h"

namespace torchmpm {
namespace cpu {
namespace {  // NOLINT(google-build-namespaces): internal linkage, see step_passes.h

// The fields of a step: each particle's field index [B*N] in [0, contact.count),
// and the contact between them (contact.count >= 2).
template <typename T>
struct FieldInputs {
  const int32_t* field;
  FieldContact<T> contact;
};

// A moment grid node of the backward: (unused, a^k); later (unused, dL/da^k).
constexpr int kMomentW = 4;
// The forward's field grid node: (m, p or v*, | 0, a^k) (p2g with kMoments).
constexpr int kFieldFwdW = kBwdW;
constexpr int kFwdMomentAt = 5;

// dL/dc_kl summed per (batch element, node chunk): row(chunk, k K + l).
using CoefficientGradRows = ChunkRows<1>;
using CoefficientGradChunks = ChunkSums<1>;

// The B K grids of a step with K fields, as a batch of grids.
template <typename T>
StepParams<T> field_grids(const StepParams<T>& p, int K) {
  StepParams<T> g = p;
  g.batch = p.batch * K;
  return g;
}

// The fields of batch element b alone (for_each_batch_element).
template <typename T>
FieldInputs<T> element_fields(const FieldInputs<T>& f, int64_t b, int64_t n_particles) {
  return FieldInputs<T>{f.field + b * n_particles, f.contact};
}

template <typename T, int D>
Bins bin_fields_or_throw(const StepParams<T>& p, const StepArgs& a, const T* x, const int32_t* field, int K) {
  check_cpu_limits(p, a);
  TORCH_CHECK_VALUE(p.batch * K * int64_t(p.res[0]) < int64_t(INT32_MAX), "mpm_step (CPU): ", p.batch,
                    " batch elements of ", K, " fields on grids of ", p.res[0],
                    " planes exceed the binning's 32-bit plane keys");
  const int64_t N = p.n_particles;
  Bins bins = bin_particles_by<T, D>(p, x, p.batch * K, [&](int64_t i, int64_t b) { return b * K + field[i]; });
  TORCH_CHECK_VALUE(bins.bad_count == 0, out_of_grid_message(bins.bad_count, bins.first_bad, N, a.grid_res));
  return bins;
}

// The mass moments a_i^k += N_ip m_p dpos of every particle on its field's grid
// g ([B K n_nodes][kMomentW], zero on the touched nodes): set_moment_records,
// the records the forward's P2G adds too, in the same order (the recomputed
// moments are the forward's, so the backward sees the same pairs in contact).
template <typename T, int D>
void scatter_moments(const StepParams<T>& g, const Bins& bins, const PlaneChunks& ch, const Inputs<T>& in,
                     T* grid_a) {
  constexpr int L = kLanes<T>;
  using V = Lanes<T, L>;
  scatter_to_grid<T, D, kMomentW>(
      g, bins, ch, in.x, grid_a, [&](const LaneBatch<T, D>& lb, ScatterRecord<T, D, kMomentW>* rec) {
        set_moment_records<T, D, kMomentW>(lb, rec, 0, gather(in.mass, lb.i), g.dx);
      });
}

// Calls fn(b, chunk, node[D], local, in_fields) for every node of batch element
// b that the particles of some field reach (the touched rows of the field
// grids), local its index in one grid, in_fields bit k set where field k's
// touched range holds it; chunk: its run of kChunkRows node rows of b
// (chunks_per_batch). Each run in node order on one thread, runs in parallel.
template <typename T, int D, typename Fn>
void for_each_field_node(const StepParams<T>& p, int K, const Bins& bins, const NodeRows& rows, Fn&& fn) {
  const int64_t n_rows = bins.n_rows, per_batch = chunks_per_batch(n_rows), total = p.batch * per_batch;
  const int R_last = p.res[D - 1];
  step_parallel_for(0, total, bins.size < 4 * particle_grain<D>() ? total : 1, [&](int64_t c0, int64_t c1) {
    for (int64_t task = c0; task < c1; ++task) {
      const int64_t b = task / per_batch, chunk = task % per_batch, r0 = chunk * kChunkRows;
      const int64_t r1 = std::min(n_rows, r0 + kChunkRows);
      for (int64_t r = r0; r < r1; ++r) {
        int lo[kMaxFields], hi[kMaxFields], all_lo = INT_MAX, all_hi = -1;
        for (int k = 0; k < K; ++k) {
          const int64_t br = (b * K + k) * n_rows + r;
          lo[k] = rows.lo[br];
          hi[k] = rows.hi[br];
          if (hi[k] < lo[k]) continue;
          all_lo = std::min(all_lo, lo[k]);
          all_hi = std::max(all_hi, hi[k]);
        }
        if (all_hi < all_lo) continue;
        int node[D];
        int64_t t = r;
        for (int d = D - 2; d >= 0; --d) {
          node[d] = static_cast<int>(t % p.res[d]);
          t /= p.res[d];
        }
        for (int kk = all_lo; kk <= all_hi; ++kk) {
          uint32_t in_fields = 0;
          for (int k = 0; k < K; ++k)
            if (kk >= lo[k] && kk <= hi[k]) in_fields |= 1u << k;
          node[D - 1] = kk;
          fn(b, chunk, node, r * R_last + kk, in_fields);
        }
      }
    }
  });
}

// The fields with mass at a node (local index `local` of batch element b) from
// the W-wide grid (m, p) and the moments (a^k of grid node i at moments[i stride]),
// with their v_pre (the grid update) and v_hat = p / m. Field grids holding the
// node without mass get v* = 0 there.
template <typename T, int D, int W>
void gather_node_fields(const StepParams<T>& p, int K, T* grid, const T* moments, int stride, int64_t b,
                        int64_t local, uint32_t in_fields, NodeFields<T, D>& f, Vec<T, D>* vhat) {
  f.n = 0;
  for (int k = 0; k < K; ++k) {
    if (!((in_fields >> k) & 1u)) continue;
    const int64_t lin = (b * K + k) * p.n_nodes + local;
    T* g = grid + lin * W;
    const T m = g[0];
    if (!(m > T(0))) {
      for (int d = 0; d < D; ++d) g[1 + d] = T(0);
      continue;
    }
    Vec<T, D>& vh = vhat[f.n];
    for (int d = 0; d < D; ++d) vh[d] = g[1 + d] / m;
    f.id[f.n] = k;
    f.m[f.n] = m;
    f.v[f.n] = node_velocity<T, D>(p, vh);
    f.a[f.n] = Vec<T, D>::load(moments + lin * stride);
    ++f.n;
  }
}

// The forward of batch element(s) p with fields: P2G into the field grids and
// the moments, the node pass, G2P from each particle's field. imp: the
// colliders' impulses per chunk of the field grids (null acc: not summed).
template <typename T, int D, bool kViscous>
void fields_forward_impl(const StepParams<T>& p, const StepArgs& a, const Inputs<T>& in, const FieldInputs<T>& fi,
                         T* xo, T* vo, T* Co, T* Fo, T* F_trial, T* Jp_out, const ImpulseRows& imp) {
  constexpr int W = kFieldFwdW;
  const int K = fi.contact.count;
  const StepParams<T> g = field_grids(p, K);
  const Bins bins = bin_fields_or_throw<T, D>(p, a, in.x, fi.field, K);
  const NodeRows rows = touched_rows<T, D>(g, bins);
  const PlaneChunks ch = plane_chunks<T, D>(g, bins);
  T* grid = workspace<T>(kGrid, g.batch * g.n_nodes * W);
  zero_touched<T, D, W>(g, bins, rows, grid);
  p2g<T, D, W, kViscous, true>(g, bins, ch, in, nullptr, grid, nullptr, nullptr, nullptr, nullptr, nullptr);
  const ColliderTable<T, D> colliders(p);
  const int64_t per_batch = chunks_per_batch(bins.n_rows);
  auto cull = colliders.row_cull(g.batch * per_batch);
  // Grid update, contact between fields, colliders and walls: (m, p) -> (m, v*) in place.
  for_each_field_node<T, D>(p, K, bins, rows, [&](int64_t b, int64_t chunk, const int* node, int64_t local,
                                                   uint32_t in_fields) {
    NodeFields<T, D> f;
    Vec<T, D> vhat[kMaxFields];
    gather_node_fields<T, D, W>(p, K, grid, grid + kFwdMomentAt, W, b, local, in_fields, f, vhat);
    contact_fields(fi.contact, f);
    for (int j = 0; j < f.n; ++j) {
      const int64_t e = b * K + f.id[j], fchunk = e * per_batch + chunk;
      Vec<T, D> v = f.v[j];
      if (colliders.count > 0) {
        const NodeColliders<T, D> near = colliders.at(cull, fchunk, node, b * p.n_nodes + local, p.n_nodes);
        if (near.k >= 0) {
          const Vec<T, D> xi = node_position<T, D>(node, p.dx);
          if (imp.acc != nullptr)
            v = apply_colliders_impulse<T, D>(colliders.count, near, xi, v, f.m[j],
                                              [&](int k) { return imp.row(fchunk, k); });
          else
            v = apply_colliders<T, D>(colliders.count, near, xi, v);
        }
      }
      v = apply_boundary<T, D>(v, node, p.boundary);
      v.store(grid + (e * p.n_nodes + local) * W + 1);
    }
  });
  for_each_lane_batch_by_element<T, D>(g, bins, in.x, g.batch, particle_grain<D>(), [&](const LaneBatch<T, D>& lb) {
    g2p_lanes<T, D, W>(p, in, lb, grid + lb.b * p.n_nodes * W, xo, vo, Co, Fo, F_trial, Jp_out);
  });
}

// dL/dm_p and dL/dx_p through the mass moments, from their cotangents dL/da on
// the moment grid (each particle on its field's), added to gmass and gx; on lanes.
template <typename T, int D>
void moment_backward(const StepParams<T>& g, const Bins& bins, const Inputs<T>& in, const T* grid_a, bool need_x,
                     bool need_mass, T* gx, T* gmass) {
  constexpr int L = kLanes<T>;
  using V = Lanes<T, L>;
  const int64_t grain = backward_lane_grain<D>();
  for_each_lane_batch_by_element<T, D>(g, bins, in.x, g.batch, grain, [&](const LaneBatch<T, D>& lb) {
    const T* ga_b = grid_a + lb.b * g.n_nodes * kMomentW;
    const LaneIndex<L> base = lb.base * kMomentW;
    Vec<V, D> g_x = Vec<V, D>::zero();
    V g_m = V(T(0));
    if (need_x) gather_lanes(g_x, gx, lb.i);
    if (need_mass) g_m = gather(gmass, lb.i);
    mass_moment_vjp<T, V, D>(
        lb.s, g.res, g.dx, g.inv_dx, gather(in.mass, lb.i),
        [&](int64_t off, V (&ga)[D]) {
          V rec[kMomentW];  // (unused, dL/da) of each lane's node
          load_records<kMomentW>(ga_b, base + static_cast<int32_t>(off * kMomentW), rec);
          for (int c = 0; c < D; ++c) ga[c] = rec[1 + c];
        },
        g_x, g_m);
    if (need_x) scatter_lanes(gx, lb.i, g_x);
    if (need_mass) scatter(gmass, lb.i, g_m);
  });
}

// The backward of batch element(s) p with fields: the recomputed field grids and
// moments with G2P's cotangent, the node pass and its VJP (walls, colliders,
// contact, grid update, in reverse), the particle backward on lanes, then the
// moments' share. gimp: the impulses' cotangents of these elements (null: none);
// fgrad: dL/dc per chunk (null acc: not wanted).
template <typename T, int D, bool kViscous>
void fields_backward_impl(const StepParams<T>& p, const StepArgs& a, const GradMask& need, const Inputs<T>& in,
                          const FieldInputs<T>& fi, const T* gxo, const T* gvo, const T* gCo, const T* gFo, T* gx,
                          T* gv, T* gC, T* gF, T* gmass, T* gvol, T* gmu, T* glam, T* gS,
                          const ColliderGradRows& cgrad, T* gq, T* gJp, T* geta, const T* gimp,
                          const CoefficientGradRows& fgrad) {
  const MaterialGradArrays<T> ga{gmu, glam, gq, gJp};
  constexpr int W = kBwdW;
  const int K = fi.contact.count;
  const StepParams<T> g = field_grids(p, K);
  const Bins bins = bin_fields_or_throw<T, D>(p, a, in.x, fi.field, K);
  const NodeRows rows = touched_rows<T, D>(g, bins);
  const PlaneChunks ch = plane_chunks<T, D>(g, bins);
  T* grid = workspace<T>(kGrid, g.batch * g.n_nodes * W);
  T* grid_a = workspace<T>(kMoments, g.batch * g.n_nodes * kMomentW);
  T* P_sorted = workspace<T>(kStress, bins.size * D * D);
  zero_touched<T, D, W>(g, bins, rows, grid);
  zero_touched<T, D, kMomentW>(g, bins, rows, grid_a);
  p2g<T, D, W, kViscous>(g, bins, ch, in, nullptr, grid, P_sorted, gxo, gvo, gCo, gFo);
  scatter_moments<T, D>(g, bins, ch, in, grid_a);
  const ColliderTable<T, D> colliders(p);
  const int64_t per_batch = chunks_per_batch(bins.n_rows);
  auto cull = colliders.row_cull(g.batch * per_batch);
  const bool need_colliders = cgrad.acc != nullptr;
  // (m, p | 0, dL/dv*) -> (m, v* | dL/dm, dL/dp) on the field grids, (a) -> (dL/da) on the moments'.
  for_each_field_node<T, D>(p, K, bins, rows, [&](int64_t b, int64_t chunk, const int* node, int64_t local,
                                                   uint32_t in_fields) {
    NodeFields<T, D> f;
    Vec<T, D> vhat[kMaxFields];
    for (int k = 0; k < K; ++k) {  // no mass: no cotangent
      if (!((in_fields >> k) & 1u)) continue;
      const int64_t lin = (b * K + k) * p.n_nodes + local;
      if (grid[lin * W] > T(0)) continue;
      for (int c = 4; c < W; ++c) grid[lin * W + c] = T(0);
      for (int d = 0; d < D; ++d) grid_a[lin * kMomentW + 1 + d] = T(0);
    }
    gather_node_fields<T, D, W>(p, K, grid, grid_a + 1, kMomentW, b, local, in_fields, f, vhat);
    NodeFields<T, D> post;  // after the contact; a node of one field keeps f's velocities
    const Vec<T, D>* v_post = f.v;
    if (f.n >= 2) {
      post = f;
      contact_fields(fi.contact, post);
      v_post = post.v;
    }
    Vec<T, D> g_v[kMaxFields], g_a[kMaxFields];
    T g_m[kMaxFields], g_m_impulse[kMaxFields];
    const Vec<T, D> xi = node_position<T, D>(node, p.dx);
    for (int j = 0; j < f.n; ++j) {
      const int64_t e = b * K + f.id[j], fchunk = e * per_batch + chunk;
      T* gn = grid + (e * p.n_nodes + local) * W;
      const Vec<T, D> vc = v_post[j];
      Vec<T, D> vcol = vc;
      NodeColliders<T, D> get{nullptr, nullptr, nullptr, -1};
      if (colliders.count > 0) get = colliders.at(cull, fchunk, node, b * p.n_nodes + local, p.n_nodes);
      if (get.k >= 0) vcol = apply_colliders<T, D>(colliders.count, get, xi, vc);
      const Vec<T, D> v = apply_boundary<T, D>(vcol, node, p.boundary);
      Vec<T, D> gvc = apply_boundary_vjp<T, D>(vcol, node, p.boundary, Vec<T, D>::load(gn + 5));
      g_m_impulse[j] = T(0);
      if (get.k >= 0) {
        auto sink = [&](int k, const ColliderGrad<T, D>& cg) { add_collider_grad(cgrad.row(fchunk, k), cg); };
        if (gimp != nullptr)
          gvc = apply_colliders_impulse_vjp<T, D>(colliders.count, get, xi, vc, gvc, need_colliders, sink,
                                                  gimp + b * colliders.count * ImpulseLayout::kStride, f.m[j],
                                                  g_m_impulse[j]);
        else
          gvc = apply_colliders_vjp<T, D>(colliders.count, get, xi, vc, gvc, need_colliders, sink);
      }
      v.store(gn + 1);
      g_v[j] = gvc;
      g_m[j] = T(0);
      g_a[j] = Vec<T, D>::zero();
    }
    contact_fields_vjp(fi.contact, f, g_v, g_m, g_a, [&](int k, int l, T gc) {
      if (fgrad.acc != nullptr) *fgrad.row(b * per_batch + chunk, k * K + l) += double(gc);
    });
    for (int j = 0; j < f.n; ++j) {
      const int64_t lin = (b * K + f.id[j]) * p.n_nodes + local;
      T* gn = grid + lin * W;
      Vec<T, D> gp;
      T gm;
      grid_update_vjp<T, D>(f.m[j], vhat[j], g_v[j], gp, gm);
      gn[4] = gm + g_m_impulse[j] + g_m[j];
      gp.store(gn + 5);
      g_a[j].store(grid_a + lin * kMomentW + 1);
    }
  });
  for_each_lane_batch_by_element<T, D>(
      g, bins, in.x, g.batch, backward_lane_grain<D>(), [&](const LaneBatch<T, D>& lb) {
        backward_lanes<T, D, W, kViscous>(p, need, in, lb, grid + lb.b * p.n_nodes * W, P_sorted, gxo, gvo, gCo,
                                          gFo, gx, gv, gC, gF, gmass, gvol, gmu, glam, gS, geta, ga);
      });
  if (need.x || need.mass) moment_backward<T, D>(g, bins, in, grid_a, need.x, need.mass, gx, gmass);
}

// The forward of the whole batch with fields, as forward_batch (by_element: each
// element's step one task). impulse: [batch][count][ImpulseLayout::kStride],
// summed per chunk of the field grids, then in chunk order; null: none.
template <typename T, int D, bool kViscous>
void fields_forward_all(const StepParams<T>& p, const StepArgs& a, const Inputs<T>& in, const FieldInputs<T>& fi,
                        T* xo, T* vo, T* Co, T* Fo, T* F_trial, T* Jp_out, T* impulse, bool by_element) {
  const int K = fi.contact.count;
  const int64_t per_field = chunks_per_batch(p.n_nodes / p.res[D - 1]), per_batch = K * per_field;
  ImpulseChunks imp(impulse != nullptr ? p.batch * per_batch : 0, per_batch, p.colliders.count);
  if (!by_element) {
    fields_forward_impl<T, D, kViscous>(p, a, in, fi, xo, vo, Co, Fo, F_trial, Jp_out, imp.rows(0));
  } else {
    check_cpu_limits(p, a);
    const int64_t N = p.n_particles;
    for_each_batch_element(
        p.batch,
        [&](int64_t b) {
          fields_forward_impl<T, D, kViscous>(element_params(p, b), a, element_inputs<T, D>(in, b, N),
                                              element_fields(fi, b, N), xo + b * N * D, vo + b * N * D,
                                              Co + b * N * D * D, Fo + b * N * D * D,
                                              particle_rows(F_trial, b * N, D * D), particle_rows(Jp_out, b * N, 1),
                                              imp.rows(b * per_batch));
        },
        [&] { bin_fields_or_throw<T, D>(p, a, in.x, fi.field, K); });
  }
  if (impulse != nullptr) imp.reduce(impulse, p.batch);
}

// The backward of the whole batch with fields, as backward_batch; gfriction
// (dL/dc, [K, K]) summed per chunk, then in chunk order.
template <typename T, int D, bool kViscous>
void fields_backward_all(const StepParams<T>& p, const StepArgs& a, const GradMask& need, const Inputs<T>& in,
                         const FieldInputs<T>& fi, const T* gxo, const T* gvo, const T* gCo, const T* gFo, T* gx,
                         T* gv, T* gC, T* gF, T* gmass, T* gvol, T* gmu, T* glam, T* gS, T* gcolliders, T* gq, T* gJp,
                         T* geta, const T* gimpulse, T* gfriction, bool by_element) {
  const int K = fi.contact.count;
  const int64_t per_field = chunks_per_batch(p.n_nodes / p.res[D - 1]), per_batch = K * per_field;
  ColliderGradChunks cgrad(gcolliders != nullptr ? p.batch * per_batch : 0, per_batch, p.colliders.count);
  CoefficientGradChunks fgrad(gfriction != nullptr ? p.batch * per_field : 0, per_field, K * K);
  if (!by_element) {
    fields_backward_impl<T, D, kViscous>(p, a, need, in, fi, gxo, gvo, gCo, gFo, gx, gv, gC, gF, gmass, gvol, gmu,
                                         glam, gS, cgrad.rows(0), gq, gJp, geta, gimpulse, fgrad.rows(0));
  } else {
    check_cpu_limits(p, a);
    const int64_t N = p.n_particles;
    constexpr int DD = D * D;
    for_each_batch_element(
        p.batch,
        [&](int64_t b) {
          const int64_t o = b * N;
          fields_backward_impl<T, D, kViscous>(
              element_params(p, b), a, need, element_inputs<T, D>(in, b, N), element_fields(fi, b, N),
              particle_rows(gxo, o, D), particle_rows(gvo, o, D), particle_rows(gCo, o, DD),
              particle_rows(gFo, o, DD), particle_rows(gx, o, D), particle_rows(gv, o, D), particle_rows(gC, o, DD),
              particle_rows(gF, o, DD), particle_rows(gmass, o, 1), particle_rows(gvol, o, 1),
              particle_rows(gmu, o, 1), particle_rows(glam, o, 1), particle_rows(gS, o, DD),
              cgrad.rows(b * per_batch), particle_rows(gq, o, PlasticParams<T>::kSize), particle_rows(gJp, o, 1),
              particle_rows(geta, o, 1),
              gimpulse != nullptr ? gimpulse + b * p.colliders.count * ImpulseLayout::kStride : nullptr,
              fgrad.rows(b * per_field));
        },
        [&] { bin_fields_or_throw<T, D>(p, a, in.x, fi.field, K); });
  }
  if (gcolliders != nullptr) cgrad.reduce(gcolliders, p.colliders.batch);
  if (gfriction != nullptr) fgrad.reduce(gfriction, 1);
}

}  // namespace
}  // namespace cpu
}  // namespace torchmpm
