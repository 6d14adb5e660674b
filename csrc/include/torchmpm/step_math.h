// Per-particle pieces of one MLS-MPM step and of its hand-derived backward
// (docs/physics.md steps 2-7; ChainQueen supplement sections VIII-X). Grid-side loops
// differ between backends (gather on the CPU, scatter on CUDA); everything a
// particle computes is here, once.
#pragma once

#include "linalg.h"
#include "material_step.h"
#include "materials.h"
#include "stencil.h"
#include "step_params.h"
#include "viscosity.h"

namespace torchmpm {

// Particle i's viscosity eta_p (0 where the step has none).
template <typename T>
TMPM_HD T particle_viscosity(const StepInputs<T>& in, int64_t i) {
  return in.viscosity != nullptr ? in.viscosity[i] : T(0);
}

// G_p = -4 inv_dx^2 dt V_p P_p F_p^T + m_p C_p (step 3). V: the value type
// (T, or SIMD lanes of T).
template <typename T, typename V, int D>
TMPM_HD Mat<V, D> affine_momentum(const StepParams<T>& p, const Mat<V, D>& P, const Mat<V, D>& F,
                                  const Mat<V, D>& C, V m, V vol) {
  const V k = V(T(-4) * p.inv_dx * p.inv_dx * p.dt) * vol;
  const Mat<V, D> PFt = matmul_nt(P, F);
  Mat<V, D> G;
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) G(i, j) = k * PFt(i, j) + m * C(i, j);
  return G;
}

template <typename T, int D>
TMPM_HD Mat<T, D> affine_momentum(const StepParams<T>& p, const Mat<T, D>& P, const Mat<T, D>& F,
                                  const Mat<T, D>& C, T m, T vol) {
  return affine_momentum<T, T, D>(p, P, F, C, m, vol);
}

// Adds the viscous term of docs/physics.md to G = affine_momentum(...):
// G += -4 inv_dx^2 dt V_p tau_v, tau_v = 2 eta_p J_p D_p (viscosity.h). A step
// without viscosity never calls it, so its code (and its bits) stay those of
// the elastic step.
template <typename T, typename V, int D>
TMPM_HD void add_viscous_momentum(const StepParams<T>& p, const Mat<V, D>& F, const Mat<V, D>& C, V vol, V eta,
                                  Mat<V, D>& G) {
  const V k = V(T(-4) * p.inv_dx * p.inv_dx * p.dt) * vol;
  const Mat<V, D> tau = viscous_kirchhoff<V, D>(F, C, eta);
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) G(i, j) += k * tau(i, j);
}

// N_ip (a + M dpos): the momentum a particle gives a node in P2G (a = m v, M = G),
// and, with a = dL/dv' total and M = 4 inv_dx^2 dL/dC' total, the cotangent a
// particle gives a node's velocity in the backward of G2P.
template <typename T, int D>
TMPM_HD Vec<T, D> affine_contribution(T n, const T* a, const T* M, const Vec<T, D>& dpos) {
  Vec<T, D> r;
  for (int i = 0; i < D; ++i) {
    T s = T(0);
    for (int k = 0; k < D; ++k) s += M[i * D + k] * dpos[k];
    r[i] = n * (a[i] + s);
  }
  return r;
}

// Grid update (step 5) of a node with mass m > 0 and v_hat = p / m:
// v_pre = v_hat + dt g. Empty nodes keep v = 0 (the callers skip them).
template <typename T, int D>
TMPM_HD Vec<T, D> node_velocity(const StepParams<T>& p, const Vec<T, D>& v_hat) {
  Vec<T, D> v;
  for (int d = 0; d < D; ++d) v[d] = v_hat[d] + p.dt * p.gravity[d];
  return v;
}

// VJP of the grid update v_pre = p / m + dt g (supplement eqs 65, 69) at a node
// with m > 0, v_hat = p / m: dL/dp = g / m, dL/dm = -g . v_hat / m.
template <typename T, int D>
TMPM_HD void grid_update_vjp(T m, const Vec<T, D>& vhat, const Vec<T, D>& g_vpre, Vec<T, D>& g_mom, T& g_m) {
  T dot = T(0);
  for (int d = 0; d < D; ++d) {
    g_mom[d] = g_vpre[d] / m;
    dot += g_vpre[d] * vhat[d];
  }
  g_m = -dot / m;
}

// G2P (step 7), written over a value type V: the scalar T for one particle, or
// SIMD lanes of T for a batch of particles (the CPU). s: the stencil's fx and
// weights (values of V); load_v(off, v): v* [D] at the node `off` past the
// stencil's base node (one call per node).
template <typename T, typename V, int D, typename S, typename LoadV>
TMPM_HD void g2p_gather(const StepParams<T>& p, const S& s, LoadV&& load_v, const Vec<V, D>& x,
                        const Mat<V, D>& F, Vec<V, D>& x_new, Vec<V, D>& v_new, Mat<V, D>& C_new,
                        Mat<V, D>& F_new) {
  // sum N v* dpos^T = dx (sum N v* o^T - (sum N v*) fx^T): no dpos per node.
  Vec<V, D> vs = Vec<V, D>::zero();
  Mat<V, D> So = Mat<V, D>::zero();
  stencil_row_offsets<D>(p.res, [&](int oi, int oj, int64_t off) {
    const V wij = row_weight<V, D>(s, oi, oj);
    V sr[D], srk[D];
    for (int a = 0; a < D; ++a) sr[a] = srk[a] = V(T(0));
    TMPM_UNROLL
    for (int k = 0; k < 3; ++k) {
      const V n = wij * s.w[k][D - 1];
      V vi[D];
      load_v(off + k, vi);
      for (int a = 0; a < D; ++a) {
        const V nv = n * vi[a];
        sr[a] += nv;
        srk[a] += V(T(k)) * nv;
      }
    }
    for (int a = 0; a < D; ++a) {
      So(a, D - 1) += srk[a];
      vs[a] += sr[a];
      So(a, D - 2) += V(T(oj)) * sr[a];
      if (D == 3) So(a, 0) += V(T(oi)) * sr[a];
    }
  });
  const V c = V(T(4) * p.inv_dx * p.inv_dx * p.dx);
  for (int a = 0; a < D; ++a)
    for (int b = 0; b < D; ++b) C_new(a, b) = c * (So(a, b) - vs[a] * s.fx[b]);
  v_new = vs;
  Mat<V, D> A = Mat<V, D>::identity();
  for (int a = 0; a < D; ++a)
    for (int b = 0; b < D; ++b) A(a, b) += V(p.dt) * C_new(a, b);
  F_new = matmul(A, F);
  for (int d = 0; d < D; ++d) x_new[d] = x[d] + V(p.dt) * v_new[d];
}

// G2P of one particle from grid_v: [n_nodes, D] of the particle's batch element.
template <typename T, int D>
TMPM_HD void g2p(const StepParams<T>& p, const Stencil<T, D>& s, const T* grid_v, const Vec<T, D>& x,
                 const Mat<T, D>& F, Vec<T, D>& x_new, Vec<T, D>& v_new, Mat<T, D>& C_new,
                 Mat<T, D>& F_new) {
  const T* base = grid_v + node_index<D>(s.base, p.res) * D;
  g2p_gather<T, T, D>(
      p, s,
      [&](int64_t off, T (&v)[D]) {
        for (int c = 0; c < D; ++c) v[c] = base[off * D + c];
      },
      x, F, x_new, v_new, C_new, F_new);
}

// Cotangents of G2P's outputs folded into what flows to the grid (supplement
// eqs 55, 58): dL/dv' + dt dL/dx' and dL/dC' + dt dL/dF' F^T.
template <typename T, typename V, int D>
TMPM_HD void g2p_output_cotangents(const StepParams<T>& p, const Mat<V, D>& F, const Vec<V, D>& gx,
                                   const Vec<V, D>& gv, const Mat<V, D>& gC, const Mat<V, D>& gF,
                                   Vec<V, D>& gv_tot, Mat<V, D>& gC_tot) {
  for (int a = 0; a < D; ++a) gv_tot[a] = gv[a] + V(p.dt) * gx[a];
  const Mat<V, D> gFFt = matmul_nt(gF, F);
  for (int a = 0; a < D; ++a)
    for (int b = 0; b < D; ++b) gC_tot(a, b) = gC(a, b) + V(p.dt) * gFFt(a, b);
}

// The same from raw per-particle arrays (the CUDA cotangent records).
template <typename T, int D>
TMPM_HD void g2p_output_cotangents(const StepParams<T>& p, const Mat<T, D>& F, const T* gx, const T* gv,
                                   const T* gC, const T* gF, Vec<T, D>& gv_tot, Mat<T, D>& gC_tot) {
  g2p_output_cotangents<T, T, D>(p, F, Vec<T, D>::load(gx), Vec<T, D>::load(gv), Mat<T, D>::load(gC),
                                 Mat<T, D>::load(gF), gv_tot, gC_tot);
}

// Gradients of one particle's inputs (or of a batch of particles, V lanes).
template <typename V, int D>
struct ParticleGrads {
  Vec<V, D> x, v;
  Mat<V, D> C, F, S;
  V mass, volume, mu, lam;
};

// One particle's inputs and the cotangents of its outputs, V-valued.
template <typename V, int D>
struct ParticleTape {
  Vec<V, D> v;
  Mat<V, D> C, F;
  V m, vol;
  Mat<V, D> P;   // total stress P_mat(F) + F S (particle_total_pk1)
  Mat<V, D> S;   // actuation; read only when p.has_actuation
  Vec<V, D> gx, gv;
  Mat<V, D> gC, gF;
};

// Derivation: PARTICLE_BACKWARD.md beside this file maps each variable below to
// the supplement's symbols and equations.
// Gradients of one particle's inputs given the grid cotangents g_p (dL/dp_i),
// g_m (dL/dm_i) and the recomputed v* of its stencil nodes; supplement eqs 72,
// 75, 81, 84, 97, 101, plus mass and volume. Everything but the material's own
// VJP: it leaves gP = dL/dP in `gP` and the rest of dL/dF in g.F, and the
// caller adds pk1_vjp (with need.F, need.mu or need.lam), because the material
// code branches (polar decomposition) and so runs per particle.
// load_node(off, v, gp, gm) reads node `off` past the base: v* [D], g_p [D] and g_m
// (one call per node, so a SIMD caller can load each lane's node record at once).
// kViscous: the step has a viscosity (docs/physics.md), eta; its cotangent goes
// to g_eta, the viscous stress's share of dL/dC and dL/dF into g.C and g.F
// (without, eta and g_eta are untouched: the elastic step's code as it was).
template <typename T, typename V, int D, bool kViscous, typename S, typename LoadNode>
TMPM_HD void particle_backward_stencil(const StepParams<T>& p, const GradMask& need, const S& s,
                                       LoadNode&& load_node,
                                       const ParticleTape<V, D>& t, ParticleGrads<V, D>& g, Mat<V, D>& gP,
                                       V eta, V& g_eta) {
  Vec<V, D> gv_tot;
  Mat<V, D> gC_tot;
  g2p_output_cotangents<T, V, D>(p, t.F, t.gx, t.gv, t.gC, t.gF, gv_tot, gC_tot);
  const T c4 = T(4) * p.inv_dx * p.inv_dx;
  const T kdt = T(-4) * p.inv_dx * p.inv_dx * p.dt;
  const Mat<V, D> PFt = matmul_nt(t.P, t.F);
  Mat<V, D> G = affine_momentum<T, V, D>(p, t.P, t.F, t.C, t.m, t.vol);
  if constexpr (kViscous) add_viscous_momentum<T, V, D>(p, t.F, t.C, t.vol, eta, G);
  Mat<V, D> Gdx, Kdx;  // G and c4 gC_tot, scaled by dx
  for (int a = 0; a < D; ++a)
    for (int b = 0; b < D; ++b) {
      Gdx(a, b) = V(p.dx) * G(a, b);
      Kdx(a, b) = V(c4 * p.dx) * gC_tot(a, b);
    }

  // dpos = (o - fx) dx is folded into per-particle terms so a node costs a few
  // multiply-adds: sum N g dpos^T = dx (sum N g o^T - (sum N g) fx^T), and the
  // factor of grad N in the x-gradient,
  //   g_m m + g_p.(m v + G dpos) + v*.(gv_tot + c4 gC_tot dpos) = g_m m + g_p.(a + Gdx o) + v*.(b + Kdx o).
  V dw[3][D];
  for (int d = 0; d < D; ++d)
    for (int o = 0; o < 3; ++o) dw[o][d] = V(p.inv_dx) * bspline_dweight(o, s.fx[d]);
  Vec<V, D> a, b;
  for (int c = 0; c < D; ++c) {
    V gfx = V(T(0)), kfx = V(T(0));
    for (int e = 0; e < D; ++e) {
      gfx += Gdx(c, e) * s.fx[e];
      kfx += Kdx(c, e) * s.fx[e];
    }
    a[c] = t.m * t.v[c] - gfx;
    b[c] = gv_tot[c] - kfx;
  }

  Vec<V, D> sum_gp = Vec<V, D>::zero();  // sum N g_p
  Mat<V, D> so_gp = Mat<V, D>::zero();   // sum N g_p o^T
  V sum_gm = V(T(0));                    // sum N g_m
  Vec<V, D> vs = Vec<V, D>::zero();      // sum N v* = v'
  Mat<V, D> so_v = Mat<V, D>::zero();    // sum N v* o^T
  Vec<V, D> gx = Vec<V, D>::zero();

  stencil_row_offsets<D>(p.res, [&](int oi, int oj, int64_t off) {
    const V wij = row_weight<V, D>(s, oi, oj);
    // Moments of this row of 3 nodes along the last axis, then at the row's level.
    V r_gp[D], r_v[D], r_gpk[D], r_vk[D], r_gm = V(T(0));
    for (int c = 0; c < D; ++c) r_gp[c] = r_v[c] = r_gpk[c] = r_vk[c] = V(T(0));
    V gx_r[D];
    for (int d = 0; d < D; ++d) gx_r[d] = V(T(0));
    // Row-constant parts of the x-gradient factors and of grad N.
    V a_r[D], b_r[D];
    for (int c = 0; c < D; ++c) {
      a_r[c] = a[c] + V(T(oj)) * Gdx(c, D - 2);
      b_r[c] = b[c] + V(T(oj)) * Kdx(c, D - 2);
      if (D == 3) {
        a_r[c] += V(T(oi)) * Gdx(c, 0);
        b_r[c] += V(T(oi)) * Kdx(c, 0);
      }
    }
    // grad N = (dw_i w_j w_k, w_i dw_j w_k, w_i w_j dw_k) in 3D; (dw_j w_k, w_j dw_k) in 2D.
    V dn_r[D];
    if constexpr (D == 3) {
      dn_r[0] = dw[oi][0] * s.w[oj][1];
      dn_r[1] = s.w[oi][0] * dw[oj][1];
    } else {
      dn_r[0] = dw[oj][0];
    }
    dn_r[D - 1] = wij;
    TMPM_UNROLL
    for (int k = 0; k < 3; ++k) {
      const int64_t lin = off + k;
      V vi[D], gpi[D], gmi;
      load_node(lin, vi, gpi, gmi);
      const V wk = s.w[k][D - 1];
      const V n = wij * wk;
      for (int c = 0; c < D; ++c) {
        const V ngp = n * gpi[c], nv = n * vi[c];
        r_gp[c] += ngp;
        r_v[c] += nv;
        r_gpk[c] += V(T(k)) * ngp;
        r_vk[c] += V(T(k)) * nv;
      }
      r_gm += n * gmi;
      if (need.x) {
        V scal = gmi * t.m;
        for (int c = 0; c < D; ++c)
          scal += gpi[c] * (a_r[c] + V(T(k)) * Gdx(c, D - 1)) + vi[c] * (b_r[c] + V(T(k)) * Kdx(c, D - 1));
        for (int d = 0; d < D - 1; ++d) gx_r[d] += dn_r[d] * wk * scal;
        gx_r[D - 1] += dn_r[D - 1] * dw[k][D - 1] * scal;
      }
    }
    for (int c = 0; c < D; ++c) {
      gx[c] += gx_r[c];
      so_gp(c, D - 1) += r_gpk[c];
      so_v(c, D - 1) += r_vk[c];
      sum_gp[c] += r_gp[c];
      vs[c] += r_v[c];
      so_gp(c, D - 2) += V(T(oj)) * r_gp[c];
      so_v(c, D - 2) += V(T(oj)) * r_v[c];
      if (D == 3) {
        so_gp(c, 0) += V(T(oi)) * r_gp[c];
        so_v(c, 0) += V(T(oi)) * r_v[c];
      }
    }
    sum_gm += r_gm;
  });

  Mat<V, D> sum_gp_dpos;  // sum N g_p dpos^T = dL/dG
  for (int c = 0; c < D; ++c)
    for (int e = 0; e < D; ++e) sum_gp_dpos(c, e) = (so_gp(c, e) - sum_gp[c] * s.fx[e]) * V(p.dx);

  if (need.x) {
    // dpos = x_i - x_p: P2G's G dpos and G2P's v* dpos^T both depend on x_p.
    for (int d = 0; d < D; ++d) {
      V gt = V(T(0)), kt = V(T(0));
      for (int c = 0; c < D; ++c) {
        gt += Gdx(c, d) * sum_gp[c];
        kt += Kdx(c, d) * vs[c];
      }
      g.x[d] = t.gx[d] + gx[d] - gt * V(p.inv_dx) - kt * V(p.inv_dx);
    }
  }
  if (need.v)
    for (int c = 0; c < D; ++c) g.v[c] = t.m * sum_gp[c];
  if (need.C)
    for (int c = 0; c < D; ++c)
      for (int e = 0; e < D; ++e) g.C(c, e) = t.m * sum_gp_dpos(c, e);
  if (need.mass) {
    V gm = sum_gm;
    for (int c = 0; c < D; ++c) gm += sum_gp[c] * t.v[c];
    g.mass = gm + ddot(sum_gp_dpos, t.C);
  }
  if (need.volume) {
    if constexpr (kViscous) {
      g.volume = V(kdt) * ddot(sum_gp_dpos, PFt + viscous_kirchhoff<V, D>(t.F, t.C, eta));
    } else {
      g.volume = V(kdt) * ddot(sum_gp_dpos, PFt);
    }
  }
  const bool need_stress = need.F || need.mu || need.lam || need.actuation || need.plastic || need.Jp;
  if (need_stress) {
    // G = kdt V P F^T + m C: cotangent of M = P F^T, then of P and F.
    Mat<V, D> gM;
    for (int c = 0; c < D; ++c)
      for (int e = 0; e < D; ++e) gM(c, e) = (V(kdt) * t.vol) * sum_gp_dpos(c, e);
    gP = matmul(gM, t.F);
    if (need.F) {
      // F' = (I + dt C') F with C' = c4 sum N v* dpos^T.
      Mat<V, D> A = Mat<V, D>::identity();
      const V cdt = V(p.dt * c4 * p.dx);
      for (int c = 0; c < D; ++c)
        for (int e = 0; e < D; ++e) A(c, e) += cdt * (so_v(c, e) - vs[c] * s.fx[e]);
      g.F = matmul_tn(A, t.gF) + matmul_tn(gM, t.P);
      if (p.has_actuation) g.F = g.F + matmul_nt(gP, t.S);
    } else {
      g.F = Mat<V, D>::zero();
    }
    if (need.actuation) g.S = matmul_tn(t.F, gP);
  }
  if constexpr (kViscous) {
    // tau_v = 2 eta J D: its cotangent is gM as above (G = kdt V (P F^T + tau_v) + m C),
    // into g.F (through J), g.C (through D) and eta.
    g_eta = V(T(0));
    if (need.F || need.C || need.viscosity) {
      Mat<V, D> gM;
      for (int c = 0; c < D; ++c)
        for (int e = 0; e < D; ++e) gM(c, e) = (V(kdt) * t.vol) * sum_gp_dpos(c, e);
      g_eta = viscous_kirchhoff_vjp<V, D>(t.F, t.C, eta, gM, need.F, need.C, g.F, g.C);
    }
  }
  g.mu = V(T(0));
  g.lam = V(T(0));
}

// All gradients of one particle i (the scalar path: CUDA). grid_*: the
// particle's batch element ([n_nodes, D], [n_nodes, D], [n_nodes]); g*_out: the
// cotangents of its outputs (gF_out: of F*, after the return map's VJP, on the
// material path); a: the material path's cotangent arrays (material_step.h);
// g_eta: the viscosity's cotangent (with kViscous: the step has one).
template <typename T, int D, bool kViscous>
TMPM_HD void particle_backward(const StepParams<T>& p, const GradMask& need, const Stencil<T, D>& s,
                               const T* grid_v, const T* grid_gp, const T* grid_gm, const StepInputs<T>& in,
                               int64_t i, const T* gx_out, const T* gv_out, const T* gC_out, const T* gF_out,
                               const MaterialGradArrays<T>& a, ParticleGrads<T, D>& g, T& g_eta) {
  const Mat<T, D> F = Mat<T, D>::load(in.F + i * D * D);
  ParticleTape<T, D> t;
  t.v = Vec<T, D>::load(in.v + i * D);
  t.C = Mat<T, D>::load(in.C + i * D * D);
  t.F = F;
  t.m = in.mass[i];
  t.vol = in.volume[i];
  t.P = particle_total_pk1(p, in, i, F);
  t.S = in.S != nullptr ? Mat<T, D>::load(in.S + i * D * D) : Mat<T, D>::zero();
  t.gx = Vec<T, D>::load(gx_out);
  t.gv = Vec<T, D>::load(gv_out);
  t.gC = Mat<T, D>::load(gC_out);
  t.gF = Mat<T, D>::load(gF_out);
  const int64_t base = node_index<D>(s.base, p.res);
  const T* v0 = grid_v + base * D;
  const T* gp0 = grid_gp + base * D;
  const T* gm0 = grid_gm + base;
  Mat<T, D> gP;
  particle_backward_stencil<T, T, D, kViscous>(
      p, need, s,
      [&](int64_t off, T (&v)[D], T (&gp)[D], T& gm) {
        for (int c = 0; c < D; ++c) {
          v[c] = v0[off * D + c];
          gp[c] = gp0[off * D + c];
        }
        gm = gm0[off];
      },
      t, g, gP, particle_viscosity(in, i), g_eta);
  if (uses_material_path(p)) {
    if (need.F || need.mu || need.lam || need.plastic || need.Jp)
      particle_stress_vjp(p, need, in, i, F, gP, g.F, g.mu, g.lam, a);
  } else if (need.F || need.mu || need.lam) {
    pk1_vjp<T, D>(p.material, F, in.mu[i], in.lam[i], gP, g.F, g.mu, g.lam);
  }
}

}  // namespace torchmpm
