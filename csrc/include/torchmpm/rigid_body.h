// A free rigid body's update within a step (docs/physics.md, "Free rigid
// bodies": semi-implicit Euler) and its vector-Jacobian products, one body of
// one batch element at a time: the velocities from the grid's impulse (J, L)
// and gravity, the contact cull, and the pose from the new velocities.
//
//   u* = u + J / M + dt g
//   h* = I w + L (2D, or a 3D isotropic I),   h* = Q I_b Q^T w + L (3D, I_b 3 x 3)
//   w* = I^-1 h*,                             w* = Q I_b^-1 Q^T h*
//
// then the contact impulses change (u*, h*) into (u', h') (torchmpm/bodies/contact.py), and
//
//   t' = t + dt u'
//   2D:           w = a h,             Q' = rot(dt w) Q,   w' = w
//   3D, scalar a: w = a h,             Q' = rot(dt w) Q,   w' = w        (isotropic inertia)
//   3D, matrix A: w* = Q A Q^T h,      Q' = rot(dt w*) Q,  w' = Q' A Q'^T h'
//
// with a or A = I_b^-1 the body-frame inverse inertia and rot() Rodrigues'
// formula (3D, with its series near zero) or the 2D rotation by an angle. The
// pure-PyTorch formulas (torchmpm/reference/rigid_body.py) are the reference.
#pragma once

#include <cmath>

#include "torchmpm/macros.h"

namespace torchmpm {

using std::cos;
using std::sin;

// Below this |v|^2 Rodrigues' coefficients take their series (the exact forms lose digits or give 0/0).
template <typename T>
TMPM_HD T rodrigues_small() {
  return T(1e-8);
}

// R = I + s [v]x + c [v]x^2 with s = sin(th) / th, c = (1 - cos(th)) / th^2, th = |v|. R row-major [9].
template <typename T>
TMPM_HD void rodrigues(const T* v, T* R) {
  const T x = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
  T s, c;
  if (x < rodrigues_small<T>()) {
    s = T(1) - x / T(6);
    c = T(0.5) - x / T(24);
  } else {
    const T th = sqrt(x);
    s = sin(th) / th;
    c = (T(1) - cos(th)) / x;
  }
  const T K[9] = {T(0), -v[2], v[1], v[2], T(0), -v[0], -v[1], v[0], T(0)};
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      T kk = T(0);
      for (int k = 0; k < 3; ++k) kk += K[i * 3 + k] * K[k * 3 + j];
      R[i * 3 + j] = (i == j ? T(1) : T(0)) + s * K[i * 3 + j] + c * kk;
    }
  }
}

// gv = d<gR, rodrigues(v)> / dv. With K = [v]x: <gR, dR> = ds <gR, K> + dc <gR, K^2> + <s gR + c (gR K^T + K^T gR), dK>,
// ds = 2 s'(x) v.dv, dc = 2 c'(x) v.dv (x = |v|^2), s'(x) = (th cos th - sin th) / (2 th^3),
// c'(x) = (th sin th - 2 (1 - cos th)) / (2 x^2); below rodrigues_small() the series' own slopes -1/6, -1/24.
template <typename T>
TMPM_HD void rodrigues_vjp(const T* v, const T* gR, T* gv) {
  const T x = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
  T s, c, ds, dc;
  if (x < rodrigues_small<T>()) {
    s = T(1) - x / T(6);
    c = T(0.5) - x / T(24);
    ds = T(-1) / T(6);
    dc = T(-1) / T(24);
  } else {
    const T th = sqrt(x), sn = sin(th), cs = cos(th);
    s = sn / th;
    c = (T(1) - cs) / x;
    ds = (th * cs - sn) / (T(2) * th * x);
    dc = (th * sn - T(2) * (T(1) - cs)) / (T(2) * x * x);
  }
  const T K[9] = {T(0), -v[2], v[1], v[2], T(0), -v[0], -v[1], v[0], T(0)};
  T gs = T(0), gc = T(0), gK[9];
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      T kk = T(0), gkt = T(0);
      for (int k = 0; k < 3; ++k) {
        kk += K[i * 3 + k] * K[k * 3 + j];
        // (gR K^T)_ij + (K^T gR)_ij
        gkt += gR[i * 3 + k] * K[j * 3 + k] + K[k * 3 + i] * gR[k * 3 + j];
      }
      gs += gR[i * 3 + j] * K[i * 3 + j];
      gc += gR[i * 3 + j] * kk;
      gK[i * 3 + j] = s * gR[i * 3 + j] + c * gkt;
    }
  }
  const T radial = T(2) * (gs * ds + gc * dc);
  gv[0] = gK[7] - gK[5] + radial * v[0];
  gv[1] = gK[2] - gK[6] + radial * v[1];
  gv[2] = gK[3] - gK[1] + radial * v[2];
}

// C = A B (D x D, row-major); At / Bt: use the transpose of A / B.
template <typename T, int D, bool At = false, bool Bt = false>
TMPM_HD void body_matmul(const T* A, const T* B, T* C) {
  for (int i = 0; i < D; ++i) {
    for (int j = 0; j < D; ++j) {
      T acc = T(0);
      for (int k = 0; k < D; ++k) acc += (At ? A[k * D + i] : A[i * D + k]) * (Bt ? B[j * D + k] : B[k * D + j]);
      C[i * D + j] = acc;
    }
  }
}

// y = A x (3 x 3); At: A^T x.
template <typename T, bool At = false>
TMPM_HD void body_matvec(const T* A, const T* x, T* y) {
  for (int i = 0; i < 3; ++i) y[i] = At ? A[i] * x[0] + A[3 + i] * x[1] + A[6 + i] * x[2]
                                        : A[i * 3] * x[0] + A[i * 3 + 1] * x[1] + A[i * 3 + 2] * x[2];
}

// w = Q A Q^T h (3D), the world angular velocity of a world angular momentum h; also b = Q^T h and a = A b.
template <typename T>
TMPM_HD void world_angular_velocity(const T* Q, const T* A, const T* h, T* w, T* b, T* a) {
  body_matvec<T, true>(Q, h, b);
  body_matvec<T>(A, b, a);
  body_matvec<T>(Q, a, w);
}

// Adds the cotangents of (Q, A, h) of w = Q A Q^T h for gw (b, a from world_angular_velocity):
// gQ += gw a^T + h (A^T Q^T gw)^T, gA += (Q^T gw) b^T, gh += Q A^T Q^T gw.
template <typename T>
TMPM_HD void world_angular_velocity_vjp(const T* Q, const T* A, const T* h, const T* b, const T* a, const T* gw,
                                        T* gQ, T* gA, T* gh) {
  T qg[3], aqg[3];
  body_matvec<T, true>(Q, gw, qg);
  body_matvec<T, true>(A, qg, aqg);
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      gQ[i * 3 + j] += gw[i] * a[j] + h[i] * aqg[j];
      gA[i * 3 + j] += qg[i] * b[j];
    }
  }
  T qaqg[3];
  body_matvec<T>(Q, aqg, qaqg);
  for (int i = 0; i < 3; ++i) gh[i] += qaqg[i];
}

// The rotation of one step, R = rot(dt w) (D x D row-major) for the angular velocity w (2D: [1]).
template <typename T, int D>
TMPM_HD void step_rotation(const T* w, T dt, T* R) {
  if constexpr (D == 2) {
    const T phi = dt * w[0], c = cos(phi), s = sin(phi);
    R[0] = c, R[1] = -s, R[2] = s, R[3] = c;
  } else {
    const T v[3] = {dt * w[0], dt * w[1], dt * w[2]};
    rodrigues(v, R);
  }
}

// gw += d<gR, step_rotation(w, dt)> / dw.
template <typename T, int D>
TMPM_HD void step_rotation_vjp(const T* w, T dt, const T* gR, T* gw) {
  if constexpr (D == 2) {
    const T phi = dt * w[0], c = cos(phi), s = sin(phi);
    // dR / dphi = [[-s, -c], [c, -s]]
    gw[0] += dt * (-s * gR[0] - c * gR[1] + c * gR[2] - s * gR[3]);
  } else {
    const T v[3] = {dt * w[0], dt * w[1], dt * w[2]};
    T gv[3];
    rodrigues_vjp(v, gR, gv);
    for (int i = 0; i < 3; ++i) gw[i] += dt * gv[i];
  }
}

// One body's pose update (the header comment). W: 1 (2D) or 3 components of h and w; scalar_inertia:
// A is the one number a (2D, or a 3D isotropic body), else A is 3 x 3 row-major.
template <typename T, int D, bool scalar_inertia>
TMPM_HD void body_pose_update(const T* t, const T* Q, const T* u, const T* h, const T* A, T dt, T* t_out, T* Q_out,
                              T* w_out) {
  constexpr int W = D == 2 ? 1 : 3;
  for (int i = 0; i < D; ++i) t_out[i] = t[i] + dt * u[i];
  T w[W], R[D * D];
  if constexpr (scalar_inertia) {
    for (int i = 0; i < W; ++i) w[i] = h[i] * A[0];
  } else {
    T b[3], a[3];
    world_angular_velocity(Q, A, h, w, b, a);
  }
  step_rotation<T, D>(w, dt, R);
  body_matmul<T, D>(R, Q, Q_out);
  if constexpr (scalar_inertia) {
    for (int i = 0; i < W; ++i) w_out[i] = w[i];
  } else {
    T b[3], a[3];
    world_angular_velocity(Q_out, A, h, w_out, b, a);
  }
}

// Its vector-Jacobian product for the cotangents (gt', gQ', gw') of (t', Q', w'): adds into
// gt, gQ, gu, gh and gA (each may be null: not wanted; the others are computed regardless).
template <typename T, int D, bool scalar_inertia>
TMPM_HD void body_pose_update_vjp(const T* Q, const T* h, const T* A, T dt, const T* g_t, const T* g_Q, const T* g_w,
                                  T* gt, T* gQ, T* gu, T* gh, T* gA) {
  constexpr int W = D == 2 ? 1 : 3;
  constexpr int NA = scalar_inertia ? 1 : 9;
  for (int i = 0; i < D; ++i) {
    if (gt) gt[i] += g_t[i];
    if (gu) gu[i] += dt * g_t[i];
  }
  // Recomputed: w (w*), R and Q' = R Q.
  T w[W], b0[3], a0[3], R[D * D], Qn[D * D];
  if constexpr (scalar_inertia) {
    for (int i = 0; i < W; ++i) w[i] = h[i] * A[0];
  } else {
    world_angular_velocity(Q, A, h, w, b0, a0);
  }
  step_rotation<T, D>(w, dt, R);
  body_matmul<T, D>(R, Q, Qn);
  T gQn[D * D], gw[W], gh_l[W], gA_l[NA], gQ_l[D * D];
  for (int i = 0; i < D * D; ++i) gQn[i] = g_Q[i], gQ_l[i] = T(0);
  for (int i = 0; i < W; ++i) gh_l[i] = T(0);
  for (int i = 0; i < NA; ++i) gA_l[i] = T(0);
  if constexpr (scalar_inertia) {
    for (int i = 0; i < W; ++i) gw[i] = g_w[i];
  } else {
    // w' = Q' A Q'^T h
    T b1[3], a1[3], w1[3];
    world_angular_velocity(Qn, A, h, w1, b1, a1);
    world_angular_velocity_vjp(Qn, A, h, b1, a1, g_w, gQn, gA_l, gh_l);
    for (int i = 0; i < W; ++i) gw[i] = T(0);
  }
  // Q' = R Q: gR = gQ' Q^T, gQ += R^T gQ'.
  T gR[D * D], gQ_r[D * D];
  body_matmul<T, D, false, true>(gQn, Q, gR);
  body_matmul<T, D, true, false>(R, gQn, gQ_r);
  for (int i = 0; i < D * D; ++i) gQ_l[i] += gQ_r[i];
  step_rotation_vjp<T, D>(w, dt, gR, gw);
  if constexpr (scalar_inertia) {
    for (int i = 0; i < W; ++i) {
      gh_l[i] += A[0] * gw[i];
      gA_l[0] += h[i] * gw[i];
    }
  } else {
    world_angular_velocity_vjp(Q, A, h, b0, a0, gw, gQ_l, gA_l, gh_l);
  }
  if (gQ) for (int i = 0; i < D * D; ++i) gQ[i] += gQ_l[i];
  if (gh) for (int i = 0; i < W; ++i) gh[i] += gh_l[i];
  if (gA) for (int i = 0; i < NA; ++i) gA[i] += gA_l[i];
}

// One body's velocities after the grid's impulse and gravity (the header comment): u* [D], h* [W], w* [W].
// I and A: the inertia and its inverse (one number each with scalar_inertia, else 3 x 3 row-major).
template <typename T, int D, bool scalar_inertia>
TMPM_HD void body_velocity_update(const T* Q, const T* u, const T* w, const T* J, const T* L, T M, const T* I,
                                  const T* A, const T* dt_g, T* u_out, T* h_out, T* w_out) {
  constexpr int W = D == 2 ? 1 : 3;
  for (int i = 0; i < D; ++i) u_out[i] = u[i] + J[i] / M + dt_g[i];
  if constexpr (scalar_inertia) {
    for (int i = 0; i < W; ++i) h_out[i] = I[0] * w[i] + L[i];
    for (int i = 0; i < W; ++i) w_out[i] = h_out[i] * A[0];
  } else {
    T h[3], b[3], a[3];
    world_angular_velocity(Q, I, w, h, b, a);  // Q I_b Q^T w: the same product with I_b for A
    for (int i = 0; i < 3; ++i) h_out[i] = h[i] + L[i];
    world_angular_velocity(Q, A, h_out, w_out, b, a);
  }
}

// Its vector-Jacobian product for the cotangents (gu*, gh*, gw*): adds into gQ, gu, gw, gJ, gL, gM [1], gI
// and gA (each may be null: not wanted).
template <typename T, int D, bool scalar_inertia>
TMPM_HD void body_velocity_update_vjp(const T* Q, const T* w, const T* J, const T* L, T M, const T* I, const T* A,
                                      const T* g_u, const T* g_h, const T* g_w, T* gQ, T* gu, T* gw, T* gJ, T* gL,
                                      T* gM, T* gI, T* gA) {
  constexpr int W = D == 2 ? 1 : 3;
  constexpr int NA = scalar_inertia ? 1 : 9;
  T gm = T(0);
  for (int i = 0; i < D; ++i) {
    if (gu) gu[i] += g_u[i];
    if (gJ) gJ[i] += g_u[i] / M;
    gm -= g_u[i] * J[i] / (M * M);
  }
  if (gM) gM[0] += gm;
  T gh[W], gQ_l[9], gI_l[NA], gA_l[NA], gw_l[W];
  for (int i = 0; i < 9; ++i) gQ_l[i] = T(0);
  for (int i = 0; i < NA; ++i) gI_l[i] = T(0), gA_l[i] = T(0);
  for (int i = 0; i < W; ++i) gh[i] = g_h[i], gw_l[i] = T(0);
  if constexpr (scalar_inertia) {
    T h[W];
    for (int i = 0; i < W; ++i) h[i] = I[0] * w[i] + L[i];
    for (int i = 0; i < W; ++i) {
      gh[i] += A[0] * g_w[i];
      gA_l[0] += h[i] * g_w[i];
    }
    for (int i = 0; i < W; ++i) {
      gw_l[i] += I[0] * gh[i];
      gI_l[0] += w[i] * gh[i];
    }
  } else {
    T h0[3], b0[3], a0[3], h[3], b1[3], a1[3], w1[3];
    world_angular_velocity(Q, I, w, h0, b0, a0);
    for (int i = 0; i < 3; ++i) h[i] = h0[i] + L[i];
    world_angular_velocity(Q, A, h, w1, b1, a1);
    world_angular_velocity_vjp(Q, A, h, b1, a1, g_w, gQ_l, gA_l, gh);
    world_angular_velocity_vjp(Q, I, w, b0, a0, gh, gQ_l, gI_l, gw_l);
  }
  if (gL) for (int i = 0; i < W; ++i) gL[i] += gh[i];
  if (gw) for (int i = 0; i < W; ++i) gw[i] += gw_l[i];
  if (gQ && !scalar_inertia) for (int i = 0; i < 9; ++i) gQ[i] += gQ_l[i];
  if (gI) for (int i = 0; i < NA; ++i) gI[i] += gI_l[i];
  if (gA) for (int i = 0; i < NA; ++i) gA[i] += gA_l[i];
}

// The contact cull of one body (torchmpm/bodies/contact.py, gather_contacts): its bounding ball of radius r
// grown by its motion within the step and the slop, R = r + slop + dt (|u*| + |w*| r), against a plane
// (x - o) . n >= 0 moving at speed s: the plane may be touched when t . n - o . n - R - dt s <= 0.
template <typename T, int D>
TMPM_HD T body_reach(const T* u, const T* w, T r, T slop, T dt) {
  constexpr int W = D == 2 ? 1 : 3;
  T uu = T(0), ww = T(0);
  for (int i = 0; i < D; ++i) uu += u[i] * u[i];
  for (int i = 0; i < W; ++i) ww += w[i] * w[i];
  return r + slop + dt * (sqrt(uu) + sqrt(ww) * r);
}

}  // namespace torchmpm
