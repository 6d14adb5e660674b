// Per-particle pieces of one MLS-MPM step and of its hand-derived backward
// (PHYSICS.md steps 2-7; ChainQueen supplement sections VIII-X). Grid-side loops
// differ between backends (gather on the CPU, scatter on CUDA); everything a
// particle computes is here, once.
#pragma once

#include "linalg.h"
#include "materials.h"
#include "stencil.h"
#include "step_params.h"

namespace torchmpm {

// Stress including actuation: P = P_mat(F) + F S (PHYSICS.md step 2).
template <typename T, int D>
TMPM_HD Mat<T, D> total_pk1(const StepParams<T>& p, const Mat<T, D>& F, T mu, T lam,
                            const T* S) {
  Mat<T, D> P = pk1<T, D>(p.material, F, mu, lam);
  if (S != nullptr) P = P + matmul(F, Mat<T, D>::load(S));
  return P;
}

// G_p = -4 inv_dx^2 dt V_p P_p F_p^T + m_p C_p (step 3).
template <typename T, int D>
TMPM_HD Mat<T, D> affine_momentum(const StepParams<T>& p, const Mat<T, D>& P, const Mat<T, D>& F,
                                  const Mat<T, D>& C, T m, T V) {
  const T k = T(-4) * p.inv_dx * p.inv_dx * p.dt * V;
  const Mat<T, D> PFt = matmul_nt(P, F);
  Mat<T, D> G;
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) G(i, j) = k * PFt(i, j) + m * C(i, j);
  return G;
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

// G2P (step 7) of one particle: gathers v* from its stencil nodes.
// grid_v: [n_nodes, D] of the particle's batch element.
template <typename T, int D>
TMPM_HD void g2p(const StepParams<T>& p, const Stencil<T, D>& s, const T* grid_v, const Vec<T, D>& x,
                 const Mat<T, D>& F, Vec<T, D>& x_new, Vec<T, D>& v_new, Mat<T, D>& C_new,
                 Mat<T, D>& F_new) {
  // sum N v* dpos^T = dx (sum N v* o^T - (sum N v*) fx^T): no dpos per node.
  // Nested over the axes (stencil_rows) so each moment is taken at its level.
  Vec<T, D> vs = Vec<T, D>::zero();
  Mat<T, D> So = Mat<T, D>::zero();
  stencil_rows<T, D>(s, p.res, [&](int oi, int oj, T wij, int64_t row) {
    const T* r = grid_v + row * D;
    T sr[D], srk[D];
    for (int a = 0; a < D; ++a) sr[a] = srk[a] = T(0);
    TMPM_UNROLL
    for (int k = 0; k < 3; ++k) {
      const T n = wij * s.w[k][D - 1];
      for (int a = 0; a < D; ++a) {
        const T nv = n * r[k * D + a];
        sr[a] += nv;
        srk[a] += T(k) * nv;
      }
    }
    for (int a = 0; a < D; ++a) {
      So(a, D - 1) += srk[a];
      vs[a] += sr[a];
      So(a, D - 2) += T(oj) * sr[a];
      if (D == 3) So(a, 0) += T(oi) * sr[a];
    }
  });
  Mat<T, D> Bm;
  for (int a = 0; a < D; ++a)
    for (int b = 0; b < D; ++b) Bm(a, b) = (So(a, b) - vs[a] * s.fx[b]) * p.dx;
  const T c = T(4) * p.inv_dx * p.inv_dx;
  C_new = c * Bm;
  v_new = vs;
  Mat<T, D> A = Mat<T, D>::identity();
  for (int a = 0; a < D; ++a)
    for (int b = 0; b < D; ++b) A(a, b) += p.dt * C_new(a, b);
  F_new = matmul(A, F);
  for (int d = 0; d < D; ++d) x_new[d] = x[d] + p.dt * v_new[d];
}

// Which input gradients the caller wants; the rest is not computed.
struct GradMask {
  bool x, v, C, F, mass, volume, mu, lam, actuation;
};

// Cotangents of G2P's outputs folded into what flows to the grid (supplement
// eqs 55, 58): dL/dv' + dt dL/dx' and dL/dC' + dt dL/dF' F^T.
template <typename T, int D>
TMPM_HD void g2p_output_cotangents(const StepParams<T>& p, const Mat<T, D>& F, const T* gx, const T* gv,
                                   const T* gC, const T* gF, Vec<T, D>& gv_tot, Mat<T, D>& gC_tot) {
  for (int a = 0; a < D; ++a) gv_tot[a] = gv[a] + p.dt * gx[a];
  const Mat<T, D> gFo = Mat<T, D>::load(gF);
  const Mat<T, D> gFFt = matmul_nt(gFo, F);
  for (int a = 0; a < D; ++a)
    for (int b = 0; b < D; ++b) gC_tot(a, b) = gC[a * D + b] + p.dt * gFFt(a, b);
}

// Gradients of one particle's inputs, given the grid cotangents g_p (dL/dp_i),
// g_m (dL/dm_i) and the recomputed grid velocities v* of its stencil nodes.
// Implements supplement eqs 72, 75, 81, 84, 97, 101, plus the material
// parameters, mass and volume. grid_*: the particle's batch element.
template <typename T, int D>
struct ParticleGrads {
  Vec<T, D> x, v;
  Mat<T, D> C, F, S;
  T mass, volume, mu, lam;
};

template <typename T, int D>
TMPM_HD void particle_backward(const StepParams<T>& p, const GradMask& need, const Stencil<T, D>& s,
                               const T* grid_v, const T* grid_gp, const T* grid_gm,
                               const Vec<T, D>& v, const Mat<T, D>& C, const Mat<T, D>& F, T m, T V,
                               T mu, T lam, const T* S, const T* gx_out, const T* gv_out,
                               const T* gC_out, const T* gF_out, ParticleGrads<T, D>& g) {
  Vec<T, D> gv_tot;
  Mat<T, D> gC_tot;
  g2p_output_cotangents(p, F, gx_out, gv_out, gC_out, gF_out, gv_tot, gC_tot);
  const T c4 = T(4) * p.inv_dx * p.inv_dx;

  const Mat<T, D> P = total_pk1(p, F, mu, lam, S);
  const Mat<T, D> G = affine_momentum(p, P, F, C, m, V);
  Vec<T, D> mv;
  for (int a = 0; a < D; ++a) mv[a] = m * v[a];

  // dpos = (o - fx) dx is folded into per-particle terms so a node costs a few
  // multiply-adds: sum N g dpos^T = dx (sum N g o^T - (sum N g) fx^T), and the
  // factor of grad N in the x-gradient,
  //   g_m m + g_p.(m v + G dpos) + v*.(gv_tot + c4 gC_tot dpos) = g_m m + g_p.(a + Gdx o) + v*.(b + Kdx o).
  T dw[3][D];
  for (int d = 0; d < D; ++d)
    for (int o = 0; o < 3; ++o) dw[o][d] = p.inv_dx * bspline_dweight(o, s.fx[d]);
  const Mat<T, D> Gdx = p.dx * G;
  const Mat<T, D> Kdx = (c4 * p.dx) * gC_tot;
  const Vec<T, D> Gfx = matvec(Gdx, Vec<T, D>::load(s.fx));
  const Vec<T, D> Kfx = matvec(Kdx, Vec<T, D>::load(s.fx));
  Vec<T, D> a, b;
  for (int d = 0; d < D; ++d) {
    a[d] = mv[d] - Gfx[d];
    b[d] = gv_tot[d] - Kfx[d];
  }

  Vec<T, D> sum_gp = Vec<T, D>::zero();    // sum N g_p
  Mat<T, D> so_gp = Mat<T, D>::zero();     // sum N g_p o^T
  T sum_gm = T(0);                         // sum N g_m
  Vec<T, D> vs = Vec<T, D>::zero();        // sum N v* = v'
  Mat<T, D> so_v = Mat<T, D>::zero();      // sum N v* o^T
  Vec<T, D> gx = Vec<T, D>::zero();

  stencil_rows<T, D>(s, p.res, [&](int oi, int oj, T wij, int64_t row) {
    // Moments of this row of 3 nodes along the last axis, then at the row's level.
    T r_gp[D], r_v[D], r_gpk[D], r_vk[D], r_gm = T(0);
    for (int c = 0; c < D; ++c) r_gp[c] = r_v[c] = r_gpk[c] = r_vk[c] = T(0);
    T gx_r[D];
    for (int d = 0; d < D; ++d) gx_r[d] = T(0);
    // Row-constant parts of the x-gradient factors and of grad N.
    T a_r[D], b_r[D];
    for (int c = 0; c < D; ++c) {
      a_r[c] = a[c] + T(oj) * Gdx(c, D - 2);
      b_r[c] = b[c] + T(oj) * Kdx(c, D - 2);
      if (D == 3) {
        a_r[c] += T(oi) * Gdx(c, 0);
        b_r[c] += T(oi) * Kdx(c, 0);
      }
    }
    // grad N = (dw_i w_j w_k, w_i dw_j w_k, w_i w_j dw_k) in 3D; (dw_j w_k, w_j dw_k) in 2D.
    T dn_r[D];
    dn_r[D - 2] = (D == 3 ? s.w[oi][0] : T(1)) * dw[oj][D - 2];
    if (D == 3) dn_r[0] = dw[oi][0] * s.w[oj][1];
    dn_r[D - 1] = wij;
    TMPM_UNROLL
    for (int k = 0; k < 3; ++k) {
      const int64_t lin = row + k;
      const T* vi = grid_v + lin * D;
      const T* gpi = grid_gp + lin * D;
      const T gmi = grid_gm[lin];
      const T wk = s.w[k][D - 1];
      const T n = wij * wk;
      for (int c = 0; c < D; ++c) {
        const T ngp = n * gpi[c], nv = n * vi[c];
        r_gp[c] += ngp;
        r_v[c] += nv;
        r_gpk[c] += T(k) * ngp;
        r_vk[c] += T(k) * nv;
      }
      r_gm += n * gmi;
      if (need.x) {
        T scal = gmi * m;
        for (int c = 0; c < D; ++c)
          scal += gpi[c] * (a_r[c] + T(k) * Gdx(c, D - 1)) + vi[c] * (b_r[c] + T(k) * Kdx(c, D - 1));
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
      so_gp(c, D - 2) += T(oj) * r_gp[c];
      so_v(c, D - 2) += T(oj) * r_v[c];
      if (D == 3) {
        so_gp(c, 0) += T(oi) * r_gp[c];
        so_v(c, 0) += T(oi) * r_v[c];
      }
    }
    sum_gm += r_gm;
  });

  Mat<T, D> sum_gp_dpos, Bm;  // sum N g_p dpos^T = dL/dG, and sum N v* dpos^T
  for (int c = 0; c < D; ++c)
    for (int e = 0; e < D; ++e) {
      sum_gp_dpos(c, e) = (so_gp(c, e) - sum_gp[c] * s.fx[e]) * p.dx;
      Bm(c, e) = (so_v(c, e) - vs[c] * s.fx[e]) * p.dx;
    }

  if (need.x) {
    // dpos = x_i - x_p: P2G's G dpos and G2P's v* dpos^T both depend on x_p.
    const Vec<T, D> Gt_gp = matvec_t(G, sum_gp);
    const Vec<T, D> gCt_v = matvec_t(gC_tot, vs);
    for (int d = 0; d < D; ++d) g.x[d] = gx_out[d] + gx[d] - Gt_gp[d] - c4 * gCt_v[d];
  }
  if (need.v)
    for (int a = 0; a < D; ++a) g.v[a] = m * sum_gp[a];
  if (need.C) g.C = m * sum_gp_dpos;
  const T kdt = T(-4) * p.inv_dx * p.inv_dx * p.dt;
  if (need.mass) {
    T gm = sum_gm;
    for (int a = 0; a < D; ++a) gm += sum_gp[a] * v[a];
    g.mass = gm + ddot(sum_gp_dpos, C);
  }
  if (need.volume) g.volume = kdt * ddot(sum_gp_dpos, matmul_nt(P, F));
  const bool need_stress = need.F || need.mu || need.lam || need.actuation;
  if (need_stress) {
    // G = k V P F^T + m C: cotangent of M = P F^T, then of P and F.
    const Mat<T, D> gM = (kdt * V) * sum_gp_dpos;
    const Mat<T, D> gP = matmul(gM, F);
    Mat<T, D> gF = Mat<T, D>::zero();
    if (need.F) {
      const Mat<T, D> C_new = c4 * Bm;
      Mat<T, D> A = Mat<T, D>::identity();
      for (int a = 0; a < D; ++a)
        for (int b = 0; b < D; ++b) A(a, b) += p.dt * C_new(a, b);
      gF = matmul_tn(A, Mat<T, D>::load(gF_out)) + matmul_tn(gM, P);
      if (S != nullptr) gF = gF + matmul_nt(gP, Mat<T, D>::load(S));
    }
    T gmu = T(0), glam = T(0);
    if (need.F || need.mu || need.lam) pk1_vjp<T, D>(p.material, F, mu, lam, gP, gF, gmu, glam);
    g.F = gF;
    g.mu = gmu;
    g.lam = glam;
    if (need.actuation) g.S = matmul_tn(F, gP);
  }
}

}  // namespace torchmpm
