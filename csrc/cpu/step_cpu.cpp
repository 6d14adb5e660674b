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
#include "gather_p2g.h"
#include "workspace.h"
#include "torchmpm/step_math.h"

namespace torchmpm {
namespace cpu {
namespace {

template <typename T>
using Inputs = StepInputs<T>;

template <typename T, int D>
Bins bin_or_throw(const StepParams<T>& p, const T* x, const StepArgs& a) {
  Bins bins = bin_particles<T, D>(p, x);
  TORCH_CHECK_VALUE(bins.bad_count == 0,
                    out_of_grid_message(bins.bad_count, bins.first_bad, p.n_particles, a.grid_res));
  return bins;
}

// P2G records in sorted order: N (m, m v + G dpos) for every stencil node.
template <typename T, int D>
ScatterRecord<T, D>* p2g_records(const StepParams<T>& p, const Bins& bins, const Inputs<T>& in) {
  ScatterRecord<T, D>* rec = workspace<ScatterRecord<T, D>>(kRecords, bins.size);
  at::parallel_for(0, bins.size, particle_grain<D>(), [&](int64_t lo, int64_t hi) {
    for (int64_t j = lo; j < hi; ++j) {
      const int64_t i = bins.order[j];
      Stencil<T, D> s;
      make_stencil<T, D>(in.x + i * D, p.inv_dx, p.res, s);
      const Mat<T, D> F = Mat<T, D>::load(in.F + i * D * D);
      const Mat<T, D> C = Mat<T, D>::load(in.C + i * D * D);
      const T m = in.mass[i];
      const Mat<T, D> P = total_pk1<T, D>(p, F, in.mu[i], in.lam[i], in.S ? in.S + i * D * D : nullptr);
      const Mat<T, D> G = affine_momentum<T, D>(p, P, F, C, m, in.volume[i]);
      T mv[D];
      for (int d = 0; d < D; ++d) mv[d] = m * in.v[i * D + d];
      make_record<T, D>(rec[j], s, m, mv, &G.a[0][0], p.dx);
    }
  });
  return rec;
}

// P2G + grid update + boundary. Writes v* [B, n_nodes, D]; with `keep`, also the
// node mass [B, n_nodes] and v_hat = p/m [B, n_nodes, D] for the backward.
template <typename T, int D>
void p2g_grid(const StepParams<T>& p, const Bins& bins, const Inputs<T>& in, T* grid_v, T* grid_m,
              T* grid_vhat) {
  const ScatterRecord<T, D>* rec = p2g_records<T, D>(p, bins, in);
  gather_to_grid<T, D>(p, bins, rec, [&](const int* node, int64_t lin, T m,
                                                      const Vec<T, D>& mom) {
    Vec<T, D> v = Vec<T, D>::zero(), vhat = Vec<T, D>::zero();
    if (m > T(0)) {
      for (int d = 0; d < D; ++d) vhat[d] = mom[d] / m;
      v = apply_boundary<T, D>(node_velocity<T, D>(p, vhat), node, p.boundary);
    }
    v.store(grid_v + lin * D);
    if (grid_m != nullptr) {
      grid_m[lin] = m;
      vhat.store(grid_vhat + lin * D);
    }
  });
}

template <typename T, int D>
void forward_impl(const StepParams<T>& p, const StepArgs& a, const Inputs<T>& in, T* xo, T* vo, T* Co,
                  T* Fo) {
  const Bins bins = bin_or_throw<T, D>(p, in.x, a);
  T* grid_v = workspace<T>(kGrid, p.batch * p.n_nodes * D);
  p2g_grid<T, D>(p, bins, in, grid_v, nullptr, nullptr);
  const int64_t BN = bins.size;
  at::parallel_for(0, BN, particle_grain<D>(), [&](int64_t lo, int64_t hi) {
    for (int64_t j = lo; j < hi; ++j) {
      const int64_t i = bins.order[j];
      const int64_t b = i / p.n_particles;
      Stencil<T, D> s;
      make_stencil<T, D>(in.x + i * D, p.inv_dx, p.res, s);
      Vec<T, D> xn, vn;
      Mat<T, D> Cn, Fn;
      g2p<T, D>(p, s, grid_v + b * p.n_nodes * D, Vec<T, D>::load(in.x + i * D),
                Mat<T, D>::load(in.F + i * D * D), xn, vn, Cn, Fn);
      xn.store(xo + i * D);
      vn.store(vo + i * D);
      Cn.store(Co + i * D * D);
      Fn.store(Fo + i * D * D);
    }
  });
}

template <typename T, int D>
void backward_impl(const StepParams<T>& p, const StepArgs& a, const GradMask& need, const Inputs<T>& in,
                   const T* gxo, const T* gvo, const T* gCo, const T* gFo, T* gx, T* gv, T* gC, T* gF,
                   T* gmass, T* gvol, T* gmu, T* glam, T* gS) {
  const Bins bins = bin_or_throw<T, D>(p, in.x, a);
  const int64_t G = p.batch * p.n_nodes;
  // One buffer for the recomputed grid and its cotangents; nodes no particle
  // reaches are never touched.
  T* grid_v = workspace<T>(kGrid, G * (3 * D + 2));
  T* grid_vhat = grid_v + G * D;
  T* grid_gp = grid_vhat + G * D;
  T* grid_m = grid_gp + G * D;
  T* grid_gm = grid_m + G;
  p2g_grid<T, D>(p, bins, in, grid_v, grid_m, grid_vhat);

  // Backward of G2P onto the grid: dL/dv*_i = sum_p N (gv_tot + 4/dx^2 gC_tot dpos).
  const int64_t BN = bins.size;
  ScatterRecord<T, D>* rec = workspace<ScatterRecord<T, D>>(kRecords, BN);
  const T c4 = T(4) * p.inv_dx * p.inv_dx;
  at::parallel_for(0, BN, particle_grain<D>(), [&](int64_t lo, int64_t hi) {
    for (int64_t j = lo; j < hi; ++j) {
      const int64_t i = bins.order[j];
      Stencil<T, D> s;
      make_stencil<T, D>(in.x + i * D, p.inv_dx, p.res, s);
      Vec<T, D> gv_tot;
      Mat<T, D> gC_tot;
      g2p_output_cotangents<T, D>(p, Mat<T, D>::load(in.F + i * D * D), gxo + i * D, gvo + i * D,
                                  gCo + i * D * D, gFo + i * D * D, gv_tot, gC_tot);
      const Mat<T, D> K = c4 * gC_tot;
      make_record<T, D>(rec[j], s, T(0), gv_tot.a, &K.a[0][0], p.dx);
    }
  });
  // Grid backward (supplement D, E, L): through the boundary, then v = p/m + dt g.
  gather_to_grid<T, D>(p, bins, rec, [&](const int* node, int64_t lin, T,
                                                       const Vec<T, D>& g_vstar) {
    const T m = grid_m[lin];
    Vec<T, D> gp = Vec<T, D>::zero();
    T gm = T(0);
    if (m > T(0)) {
      const Vec<T, D> vhat = Vec<T, D>::load(grid_vhat + lin * D);
      const Vec<T, D> gvpre = apply_boundary_vjp<T, D>(node_velocity<T, D>(p, vhat), node, p.boundary, g_vstar);
      grid_update_vjp<T, D>(m, vhat, gvpre, gp, gm);
    }
    gp.store(grid_gp + lin * D);
    grid_gm[lin] = gm;
  });

  at::parallel_for(0, BN, particle_grain<D>() / 2, [&](int64_t lo, int64_t hi) {
    for (int64_t j = lo; j < hi; ++j) {
      const int64_t i = bins.order[j];
      const int64_t b = i / p.n_particles;
      Stencil<T, D> s;
      make_stencil<T, D>(in.x + i * D, p.inv_dx, p.res, s);
      ParticleGrads<T, D> g;
      particle_backward<T, D>(p, need, s, grid_v + b * p.n_nodes * D, grid_gp + b * p.n_nodes * D,
                              grid_gm + b * p.n_nodes, Vec<T, D>::load(in.v + i * D),
                              Mat<T, D>::load(in.C + i * D * D), Mat<T, D>::load(in.F + i * D * D),
                              in.mass[i], in.volume[i], in.mu[i], in.lam[i],
                              in.S ? in.S + i * D * D : nullptr, gxo + i * D, gvo + i * D,
                              gCo + i * D * D, gFo + i * D * D, g);
      if (need.x) g.x.store(gx + i * D);
      if (need.v) g.v.store(gv + i * D);
      if (need.C) g.C.store(gC + i * D * D);
      if (need.F) g.F.store(gF + i * D * D);
      if (need.mass) gmass[i] = g.mass;
      if (need.volume) gvol[i] = g.volume;
      if (need.mu) gmu[i] = g.mu;
      if (need.lam) glam[i] = g.lam;
      if (need.actuation) g.S.store(gS + i * D * D);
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
