// CPU forward and backward of one MLS-MPM step: binning, gather P2G with the
// fused grid update and boundary, G2P; the backward recomputes the grid from the
// step's inputs instead of storing it.
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/empty_like.h>
#include <ATen/ops/zeros.h>
#include <torch/library.h>

#include "../step_host.h"
#include "binning.h"
#include "lanes.h"
#include "node_rows.h"
#include "scatter_p2g.h"
#include "workspace.h"
#include "torchmpm/step_math.h"

namespace torchmpm {
namespace cpu {
namespace {

template <typename T>
using Inputs = StepInputs<T>;

template <typename T, int D>
Bins bin_or_throw(const StepParams<T>& p, const T* x, const StepArgs& a) {
  // The SIMD gathers address one batch element's grid with 32-bit offsets.
  TORCH_CHECK_VALUE(p.n_nodes * 8 < int64_t(INT32_MAX), "mpm_step (CPU): grid_res ", a.grid_res,
                    " has ", p.n_nodes, " nodes; the CPU backend supports at most ", INT32_MAX / 8,
                    " nodes per grid");
  Bins bins = bin_particles<T, D>(p, x);
  TORCH_CHECK_VALUE(bins.bad_count == 0,
                    out_of_grid_message(bins.bad_count, bins.first_bad, p.n_particles, a.grid_res));
  return bins;
}

// Lane batches: kLanes<T> consecutive sorted particles of one batch element,
// the last batch of an element padded by repeating its last particle (padding
// lanes are computed and dropped). fn(b, j0, n): sorted positions [j0, j0 + n).
template <typename T, int D, typename Fn>
void for_each_lane_batch(const StepParams<T>& p, int64_t grain_particles, Fn&& fn) {
  constexpr int L = kLanes<T>;
  const int64_t N = p.n_particles, per_b = (N + L - 1) / L, total = p.batch * per_b;
  const int64_t grain = p.batch * N < 2 * grain_particles ? total : std::max<int64_t>(grain_particles / L, 1);
  at::parallel_for(0, total, grain, [&](int64_t lo, int64_t hi) {
    for (int64_t t = lo; t < hi; ++t) {
      const int64_t b = t / per_b, j0 = b * N + (t % per_b) * L;
      fn(b, j0, static_cast<int>(std::min<int64_t>(L, (b + 1) * N - j0)));
    }
  });
}

// Loads lane l's stencil: fx, weights and its base node's offset (in values of
// a W-wide node grid) into one batch element's grid.
template <typename T, typename V, int D, int L>
void set_stencil_lane(const StepParams<T>& p, const T* x, int l, LaneStencil<V, D>& ls, LaneIndex<L>& base) {
  Stencil<T, D> s;
  make_stencil<T, D>(x, p.inv_dx, p.res, s);
  for (int d = 0; d < D; ++d) {
    ls.fx[d].set(l, s.fx[d]);
    for (int o = 0; o < 3; ++o) ls.w[o][d].set(l, s.w[o][d]);
  }
  base.v[l] = static_cast<int32_t>(node_index<D>(s.base, p.res));
}

// Node grids hold kFwdW values per node in the forward (m, then p or v*) and
// kBwdW in the backward (m, p or v*; then dL/dm, dL/dp, which first collect
// dL/dv*). D + 1 <= 4 values each.
constexpr int kFwdW = 4;
constexpr int kBwdW = 8;

// P2G (steps 1-4): N (m, m v + G dpos) into lanes [0, 1 + D) of a W-wide grid
// that `rows` says is zeroed. With a non-null P_out, keeps each particle's
// stress P ([B*N, D, D], sorted order), and, with W = kBwdW, also scatters the
// G2P cotangent N (0, gv_tot + c4 gC_tot dpos) into lanes [4, 5 + D).
template <typename T, int D, int W>
void p2g(const StepParams<T>& p, const Bins& bins, const PlaneChunks& ch, const Inputs<T>& in, T* grid,
         T* P_out, const T* gxo, const T* gvo, const T* gCo, const T* gFo) {
  const T c4 = T(4) * p.inv_dx * p.inv_dx;
  scatter_to_grid<T, D, W>(p, bins, ch, in.x, grid, [&](int64_t j, int64_t i, const Stencil<T, D>& s,
                                                          NodeLanes<T, W>(&q)[D + 1]) {
    const Mat<T, D> F = Mat<T, D>::load(in.F + i * D * D);
    const Mat<T, D> C = Mat<T, D>::load(in.C + i * D * D);
    const T m = in.mass[i];
    const Mat<T, D> P = total_pk1<T, D>(p, F, in.mu[i], in.lam[i], in.S ? in.S + i * D * D : nullptr);
    const Mat<T, D> G = affine_momentum<T, D>(p, P, F, C, m, in.volume[i]);
    T mv[D];
    for (int d = 0; d < D; ++d) mv[d] = m * in.v[i * D + d];
    make_scatter_q<T, D, W>(q, 0, s.fx, m, mv, &G.a[0][0], p.dx);
    if constexpr (W == kBwdW) {
      P.store(P_out + j * D * D);
      Vec<T, D> gv_tot;
      Mat<T, D> gC_tot;
      g2p_output_cotangents<T, D>(p, F, gxo + i * D, gvo + i * D, gCo + i * D * D, gFo + i * D * D, gv_tot,
                                  gC_tot);
      const Mat<T, D> K = c4 * gC_tot;
      make_scatter_q<T, D, W>(q, 4, s.fx, T(0), gv_tot.a, &K.a[0][0], p.dx);
    }
  });
}

template <typename T, int D, int W>
void zero_touched(const StepParams<T>& p, const Bins& bins, const NodeRows& rows, T* grid) {
  for_each_touched_node<T, D>(p, bins, rows, [&](const int*, int64_t lin) {
    for (int c = 0; c < W; ++c) grid[lin * W + c] = T(0);
  });
}

template <typename T, int D>
void forward_impl(const StepParams<T>& p, const StepArgs& a, const Inputs<T>& in, T* xo, T* vo, T* Co,
                  T* Fo) {
  constexpr int W = kFwdW, L = kLanes<T>;
  using V = Lanes<T, L>;
  const Bins bins = bin_or_throw<T, D>(p, in.x, a);
  const NodeRows rows = touched_rows<T, D>(p, bins);
  const PlaneChunks ch = plane_chunks<T, D>(p, bins);
  T* grid = workspace<T>(kGrid, p.batch * p.n_nodes * W);
  zero_touched<T, D, W>(p, bins, rows, grid);
  p2g<T, D, W>(p, bins, ch, in, grid, nullptr, nullptr, nullptr, nullptr, nullptr);
  // Grid update and boundary (steps 5-6): (m, p) -> (m, v*) in place.
  for_each_touched_node<T, D>(p, bins, rows, [&](const int* node, int64_t lin) {
    T* g = grid + lin * W;
    const T m = g[0];
    Vec<T, D> v = Vec<T, D>::zero();
    if (m > T(0)) {
      Vec<T, D> vhat;
      for (int d = 0; d < D; ++d) vhat[d] = g[1 + d] / m;
      v = apply_boundary<T, D>(node_velocity<T, D>(p, vhat), node, p.boundary);
    }
    for (int d = 0; d < D; ++d) g[1 + d] = v[d];
  });
  // G2P (step 7), kLanes particles at a time.
  for_each_lane_batch<T, D>(p, particle_grain<D>(), [&](int64_t b, int64_t j0, int n) {
    const T* grid_b = grid + b * p.n_nodes * W;
    LaneStencil<V, D> ls;
    LaneIndex<L> base;
    Vec<V, D> x;
    Mat<V, D> F;
    int64_t idx[L];
    for (int l = 0; l < L; ++l) {
      const int64_t i = bins.order[j0 + std::min(l, n - 1)];
      idx[l] = i;
      set_stencil_lane<T, V, D, L>(p, in.x + i * D, l, ls, base);
      set_lane(x, l, in.x + i * D);
      set_lane(F, l, in.F + i * D * D);
    }
    base.v *= W;
    Vec<V, D> xn, vn;
    Mat<V, D> Cn, Fn;
    g2p_gather<T, V, D>(
        p, ls, [&](int64_t off, int c) { return gather(grid_b + 1 + c, base + static_cast<int32_t>(off * W)); }, x, F,
        xn, vn, Cn, Fn);
    for (int l = 0; l < n; ++l) {
      const int64_t i = idx[l];
      get_lane(xn, l, xo + i * D);
      get_lane(vn, l, vo + i * D);
      get_lane(Cn, l, Co + i * D * D);
      get_lane(Fn, l, Fo + i * D * D);
    }
  });
}

template <typename T, int D>
void backward_impl(const StepParams<T>& p, const StepArgs& a, const GradMask& need, const Inputs<T>& in,
                   const T* gxo, const T* gvo, const T* gCo, const T* gFo, T* gx, T* gv, T* gC, T* gF,
                   T* gmass, T* gvol, T* gmu, T* glam, T* gS) {
  constexpr int W = kBwdW, L = kLanes<T>;
  using V = Lanes<T, L>;
  const Bins bins = bin_or_throw<T, D>(p, in.x, a);
  const NodeRows rows = touched_rows<T, D>(p, bins);
  const PlaneChunks ch = plane_chunks<T, D>(p, bins);
  // The recomputed grid and the cotangents share one W-wide node; nodes no
  // particle reaches are never touched.
  T* grid = workspace<T>(kGrid, p.batch * p.n_nodes * W);
  T* P_sorted = workspace<T>(kStress, bins.size * D * D);
  zero_touched<T, D, W>(p, bins, rows, grid);
  // One scatter: P2G and the backward of G2P onto the grid,
  // dL/dv*_i = sum_p N (gv_tot + c4 gC_tot dpos).
  p2g<T, D, W>(p, bins, ch, in, grid, P_sorted, gxo, gvo, gCo, gFo);
  // Grid update and boundary, and their VJP (supplement D, E, L):
  // (m, p | 0, dL/dv*) -> (m, v* | dL/dm, dL/dp).
  for_each_touched_node<T, D>(p, bins, rows, [&](const int* node, int64_t lin) {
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
      v = apply_boundary<T, D>(vpre, node, p.boundary);
      const Vec<T, D> gvpre = apply_boundary_vjp<T, D>(vpre, node, p.boundary, g_vstar);
      grid_update_vjp<T, D>(m, vhat, gvpre, gp, gm);
    }
    g[4] = gm;
    for (int d = 0; d < D; ++d) {
      g[1 + d] = v[d];
      g[5 + d] = gp[d];
    }
  });

  const bool need_vjp = need.F || need.mu || need.lam;
  for_each_lane_batch<T, D>(p, particle_grain<D>() / 2, [&](int64_t b, int64_t j0, int n) {
    const T* grid_b = grid + b * p.n_nodes * W;
    LaneStencil<V, D> ls;
    LaneIndex<L> base;
    ParticleTape<V, D> t;
    int64_t idx[L];
    for (int l = 0; l < L; ++l) {
      const int64_t j = j0 + std::min(l, n - 1), i = bins.order[j];
      idx[l] = i;
      set_stencil_lane<T, V, D, L>(p, in.x + i * D, l, ls, base);
      set_lane(t.v, l, in.v + i * D);
      set_lane(t.C, l, in.C + i * D * D);
      set_lane(t.F, l, in.F + i * D * D);
      t.m.set(l, in.mass[i]);
      t.vol.set(l, in.volume[i]);
      set_lane(t.P, l, P_sorted + j * D * D);
      if (p.has_actuation) set_lane(t.S, l, in.S + i * D * D);
      set_lane(t.gx, l, gxo + i * D);
      set_lane(t.gv, l, gvo + i * D);
      set_lane(t.gC, l, gCo + i * D * D);
      set_lane(t.gF, l, gFo + i * D * D);
    }
    base.v *= W;
    auto at = [&](int64_t off) { return base + static_cast<int32_t>(off * W); };
    ParticleGrads<V, D> g;
    Mat<V, D> gP;
    particle_backward_stencil<T, V, D>(
        p, need, ls, [&](int64_t off, int c) { return gather(grid_b + 1 + c, at(off)); },
        [&](int64_t off, int c) { return gather(grid_b + 5 + c, at(off)); },
        [&](int64_t off) { return gather(grid_b + 4, at(off)); }, t, g, gP);
    for (int l = 0; l < n; ++l) {
      const int64_t i = idx[l];
      if (need_vjp) {
        // The material's own VJP per particle (it branches).
        T Fl[D * D], gPl[D * D], gFl[D * D];
        get_lane(t.F, l, Fl);
        get_lane(gP, l, gPl);
        get_lane(g.F, l, gFl);
        Mat<T, D> gFm = Mat<T, D>::load(gFl);
        T gmu_l = T(0), glam_l = T(0);
        pk1_vjp<T, D>(p.material, Mat<T, D>::load(Fl), in.mu[i], in.lam[i], Mat<T, D>::load(gPl), gFm, gmu_l,
                      glam_l);
        if (need.F) gFm.store(gF + i * D * D);
        if (need.mu) gmu[i] = gmu_l;
        if (need.lam) glam[i] = glam_l;
      }
      if (need.x) get_lane(g.x, l, gx + i * D);
      if (need.v) get_lane(g.v, l, gv + i * D);
      if (need.C) get_lane(g.C, l, gC + i * D * D);
      if (need.mass) gmass[i] = g.mass[l];
      if (need.volume) gvol[i] = g.volume[l];
      if (need.actuation) get_lane(g.S, l, gS + i * D * D);
    }
  });
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> mpm_step_forward_cpu(
    const at::Tensor& x, const at::Tensor& v, const at::Tensor& C, const at::Tensor& F, const at::Tensor& mass,
    const at::Tensor& volume, const at::Tensor& mu, const at::Tensor& lam,
    const c10::optional<at::Tensor>& actuation, double dx, double dt, at::IntArrayRef grid_res,
    at::ArrayRef<double> gravity, int64_t bound, double friction, int64_t material) {
  const int D = check_step_inputs(x, v, C, F, mass, volume, mu, lam, actuation);
  const StepArgs a = step_args(dx, dt, grid_res, gravity, bound, friction, material);
  auto xo = at::empty_like(x), vo = at::empty_like(v), Co = at::empty_like(C), Fo = at::empty_like(F);
  if (x.size(1) == 0) return {xo, vo, Co, Fo};
  const bool has_act = actuation.has_value() && actuation->defined();
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "mpm_step_forward_cpu", [&] {
    const auto p = make_params<scalar_t>(a, D, x.size(0), x.size(1), has_act);
    const auto in = step_inputs<scalar_t>(x, v, C, F, mass, volume, mu, lam, actuation);
    if (D == 2)
      forward_impl<scalar_t, 2>(p, a, in, xo.data_ptr<scalar_t>(), vo.data_ptr<scalar_t>(), Co.data_ptr<scalar_t>(),
                                Fo.data_ptr<scalar_t>());
    else
      forward_impl<scalar_t, 3>(p, a, in, xo.data_ptr<scalar_t>(), vo.data_ptr<scalar_t>(), Co.data_ptr<scalar_t>(),
                                Fo.data_ptr<scalar_t>());
  });
  return {xo, vo, Co, Fo};
}

std::vector<at::Tensor> mpm_step_backward_cpu(
    const at::Tensor& grad_x, const at::Tensor& grad_v, const at::Tensor& grad_C, const at::Tensor& grad_F,
    const at::Tensor& x, const at::Tensor& v, const at::Tensor& C, const at::Tensor& F, const at::Tensor& mass,
    const at::Tensor& volume, const at::Tensor& mu, const at::Tensor& lam,
    const c10::optional<at::Tensor>& actuation, double dx, double dt, at::IntArrayRef grid_res,
    at::ArrayRef<double> gravity, int64_t bound, double friction, int64_t material, const c10::List<bool>& needs_grad) {
  const int D = check_step_inputs(x, v, C, F, mass, volume, mu, lam, actuation);
  const int64_t B = x.size(0), N = x.size(1);
  const bool has_act = actuation.has_value() && actuation->defined();
  const GradMask need = backward_mask(grad_x, grad_v, grad_C, grad_F, x, actuation, needs_grad);
  const StepArgs a = step_args(dx, dt, grid_res, gravity, bound, friction, material);
  std::vector<at::Tensor> out = backward_outputs(need, x, v, C, F, mass, volume, mu, lam, actuation);
  at::Tensor &gx = out[0], &gv = out[1], &gC = out[2], &gF = out[3], &gm = out[4], &gV = out[5], &gmu = out[6],
             &glam = out[7], &gS = out[8];
  if (N == 0) return out;
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "mpm_step_backward_cpu", [&] {
    const auto p = make_params<scalar_t>(a, D, B, N, has_act);
    const auto in = step_inputs<scalar_t>(x, v, C, F, mass, volume, mu, lam, actuation);
    auto ptr = [](at::Tensor& t) { return t.numel() ? t.data_ptr<scalar_t>() : nullptr; };
    if (D == 2)
      backward_impl<scalar_t, 2>(p, a, need, in, grad_x.data_ptr<scalar_t>(), grad_v.data_ptr<scalar_t>(),
                                 grad_C.data_ptr<scalar_t>(), grad_F.data_ptr<scalar_t>(), ptr(gx), ptr(gv), ptr(gC),
                                 ptr(gF), ptr(gm), ptr(gV), ptr(gmu), ptr(glam), ptr(gS));
    else
      backward_impl<scalar_t, 3>(p, a, need, in, grad_x.data_ptr<scalar_t>(), grad_v.data_ptr<scalar_t>(),
                                 grad_C.data_ptr<scalar_t>(), grad_F.data_ptr<scalar_t>(), ptr(gx), ptr(gv), ptr(gC),
                                 ptr(gF), ptr(gm), ptr(gV), ptr(gmu), ptr(glam), ptr(gS));
  });
  return out;
}

}  // namespace

TORCH_LIBRARY_IMPL(torchmpm, CPU, m) {
  m.impl("mpm_step_forward", &mpm_step_forward_cpu);
  m.impl("mpm_step_backward", &mpm_step_backward_cpu);
}

}  // namespace cpu
}  // namespace torchmpm
