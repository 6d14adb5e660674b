// Rotation of the polar decomposition F = R S with det R = +1, and its
// vector-Jacobian product. Used by the fixed-corotated material.
#pragma once

#include <cmath>

#include "linalg.h"
#include "select.h"

namespace torchmpm {

// F = R S: the rotation and tr S = tr(R^T F), which the VJP divides by.
template <typename T, int D>
struct Polar {
  Mat<T, D> R;
  T tr_s;
};

// 2D: the rotation maximising tr(R^T F) in closed form. `tr_s` = tr(R^T F).
template <typename T>
TMPM_HD Mat<T, 2> polar_rotation(const Mat<T, 2>& F, T* tr_s) {
  const T c = F(0, 0) + F(1, 1);
  const T s = F(1, 0) - F(0, 1);
  const T r = sqrt(c * c + s * s);
  const T cn = c / r, sn = s / r;
  Mat<T, 2> R;
  R(0, 0) = cn;
  R(0, 1) = -sn;
  R(1, 0) = sn;
  R(1, 1) = cn;
  *tr_s = r;
  return R;
}

// 3D: tr(R(q)^T F) = q^T K q for a unit quaternion q (Horn/Davenport), so the
// closest proper rotation is the top eigenvector of the symmetric 4x4 K. This is
// the SVD-with-sign-flip rotation for det F < 0 too, and needs no SVD. K is
// diagonalised by cyclic Jacobi, which converges to rounding for every input.
// Written over a value type V (select.h): on SIMD lanes a lane stops rotating at
// the sweep where its own test says it has converged, so each lane computes
// bitwise what the scalar code computes.
template <typename V>
TMPM_HD Mat<V, 3> polar_rotation(const Mat<V, 3>& F, V* tr_s) {
  using T = scalar_of_t<V>;
  V K[4][4];
  K[0][0] = F(0, 0) + F(1, 1) + F(2, 2);
  K[1][1] = F(0, 0) - F(1, 1) - F(2, 2);
  K[2][2] = -F(0, 0) + F(1, 1) - F(2, 2);
  K[3][3] = -F(0, 0) - F(1, 1) + F(2, 2);
  K[0][1] = K[1][0] = F(2, 1) - F(1, 2);
  K[0][2] = K[2][0] = F(0, 2) - F(2, 0);
  K[0][3] = K[3][0] = F(1, 0) - F(0, 1);
  K[1][2] = K[2][1] = F(0, 1) + F(1, 0);
  K[1][3] = K[3][1] = F(0, 2) + F(2, 0);
  K[2][3] = K[3][2] = F(1, 2) + F(2, 1);
  V Q[4][4];
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) Q[i][j] = V(i == j ? T(1) : T(0));
  auto active = V(0) == V(0);  // lanes still iterating
  for (int sweep = 0; sweep < 30; ++sweep) {
    V off = V(0), diag = V(0);
    for (int i = 0; i < 4; ++i) {
      diag += K[i][i] * K[i][i];
      for (int j = i + 1; j < 4; ++j) off += K[i][j] * K[i][j];
    }
    // Converged once the off-diagonal mass is below rounding of the diagonal.
    const V eps = V(sizeof(T) == 8 ? T(2.2e-16) : T(1.2e-7));
    active = active && off > V(0.01) * eps * eps * diag;
    if (!any_lane(active)) break;
    for (int p = 0; p < 3; ++p)
      for (int q = p + 1; q < 4; ++q) {
        const V apq = K[p][q];
        const auto rotate = active && apq != V(0);
        if (!any_lane(rotate)) continue;
        const V theta = (K[q][q] - K[p][p]) / (V(2) * apq);
        const V t = select(theta >= V(0), V(1), V(-1)) / (fabs(theta) + sqrt(theta * theta + V(1)));
        const V c = V(1) / sqrt(t * t + V(1));
        const V s = t * c;
        for (int k = 0; k < 4; ++k) {
          const V kp = K[k][p], kq = K[k][q];
          K[k][p] = select(rotate, c * kp - s * kq, kp);
          K[k][q] = select(rotate, s * kp + c * kq, kq);
        }
        for (int k = 0; k < 4; ++k) {
          const V pk = K[p][k], qk = K[q][k];
          K[p][k] = select(rotate, c * pk - s * qk, pk);
          K[q][k] = select(rotate, s * pk + c * qk, qk);
        }
        for (int k = 0; k < 4; ++k) {
          const V vp = Q[k][p], vq = Q[k][q];
          Q[k][p] = select(rotate, c * vp - s * vq, vp);
          Q[k][q] = select(rotate, s * vp + c * vq, vq);
        }
      }
  }
  // the eigenvector of the largest eigenvalue (the first of equals)
  V top = K[0][0], w = Q[0][0], x = Q[1][0], y = Q[2][0], z = Q[3][0];
  for (int i = 1; i < 4; ++i) {
    const auto larger = K[i][i] > top;
    top = select(larger, K[i][i], top);
    w = select(larger, Q[0][i], w);
    x = select(larger, Q[1][i], x);
    y = select(larger, Q[2][i], y);
    z = select(larger, Q[3][i], z);
  }
  const V n = V(1) / sqrt(w * w + x * x + y * y + z * z);
  w *= n;
  x *= n;
  y *= n;
  z *= n;
  Mat<V, 3> R;
  R(0, 0) = w * w + x * x - y * y - z * z;
  R(0, 1) = V(2) * (x * y - w * z);
  R(0, 2) = V(2) * (x * z + w * y);
  R(1, 0) = V(2) * (x * y + w * z);
  R(1, 1) = w * w - x * x + y * y - z * z;
  R(1, 2) = V(2) * (y * z - w * x);
  R(2, 0) = V(2) * (x * z - w * y);
  R(2, 1) = V(2) * (y * z + w * x);
  R(2, 2) = w * w - x * x - y * y + z * z;
  *tr_s = ddot(R, F);
  return R;
}

template <typename T, int D>
TMPM_HD Polar<T, D> polar(const Mat<T, D>& F) {
  Polar<T, D> r;
  r.R = polar_rotation(F, &r.tr_s);
  return r;
}

// VJP of F -> R. With S = R^T F and Omega = R^T dR skew, the symmetric part
// cancels in R^T dF - (R^T dF)^T = Omega S + S Omega, which determines Omega.
// 2D: Omega = w J with w = (M10 - M01) / tr S; finite whenever tr S > 0, in
// particular at F = I and at repeated singular values.
template <typename T>
TMPM_HD Mat<T, 2> polar_rotation_vjp(const Mat<T, 2>& /*F*/, const Mat<T, 2>& R, T tr_s,
                                     const Mat<T, 2>& gR) {
  const Mat<T, 2> A = matmul_tn(R, gR);
  const T k = (A(1, 0) - A(0, 1)) / tr_s;
  // R J with J = [[0, -1], [1, 0]]
  Mat<T, 2> r;
  r(0, 0) = k * R(0, 1);
  r(0, 1) = -k * R(0, 0);
  r(1, 0) = k * R(1, 1);
  r(1, 1) = -k * R(1, 0);
  return r;
}

// 3D: [w]x S + S [w]x = [(tr S I - S) w]x, so w = (tr S I - S)^{-1} axial(M - M^T).
// tr S I - S has eigenvalues s_i + s_j (pairs of signed singular values): it is
// invertible at F = I and at repeated singular values.
template <typename T>
TMPM_HD Mat<T, 3> polar_rotation_vjp(const Mat<T, 3>& F, const Mat<T, 3>& R, T tr_s,
                                     const Mat<T, 3>& gR) {
  Mat<T, 3> S = matmul_tn(R, F);
  Mat<T, 3> Ms;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) Ms(i, j) = (i == j ? tr_s : T(0)) - T(0.5) * (S(i, j) + S(j, i));
  const Mat<T, 3> Minv = inverse_transpose(Ms);  // symmetric, so also the inverse
  const Mat<T, 3> A = matmul_tn(R, gR);
  Vec<T, 3> a;
  a[0] = A(2, 1) - A(1, 2);
  a[1] = A(0, 2) - A(2, 0);
  a[2] = A(1, 0) - A(0, 1);
  const Vec<T, 3> y = matvec(Minv, a);
  Mat<T, 3> Y;  // [y]x
  Y(0, 0) = T(0);
  Y(0, 1) = -y[2];
  Y(0, 2) = y[1];
  Y(1, 0) = y[2];
  Y(1, 1) = T(0);
  Y(1, 2) = -y[0];
  Y(2, 0) = -y[1];
  Y(2, 1) = y[0];
  Y(2, 2) = T(0);
  return matmul(R, Y);
}

}  // namespace torchmpm
