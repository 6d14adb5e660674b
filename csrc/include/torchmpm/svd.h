// Singular value decomposition of a 2x2 or 3x3 matrix, F = U diag(s) V^T with
// det U = det V = +1 (docs/physics.md): the smallest singular value carries
// the sign of det F, so s has a negative entry exactly for an inverted F.
#pragma once

#include <cmath>

#include "linalg.h"

namespace torchmpm {

template <typename T, int D>
struct Svd {
  Mat<T, D> U, V;
  Vec<T, D> s;
};

// One-sided (Hestenes) Jacobi: plane rotations on the right make the columns of
// B = F V orthogonal, so B = U diag(s). Rotations keep det V = +1 and need no
// F^T F (whose conditioning is the square of F's). The column of smallest norm
// gets U from the cross product (3D) or the perpendicular (2D) of the others,
// which makes det U = +1 and puts the sign of det F on its s; it also stays
// defined when that singular value is zero.
template <typename T, int D>
TMPM_HD Svd<T, D> svd(const Mat<T, D>& F) {
  const T eps = sizeof(T) == 8 ? T(2.2e-16) : T(1.2e-7);
  Mat<T, D> B = F, V = Mat<T, D>::identity();
  for (int sweep = 0; sweep < 16; ++sweep) {
    bool rotated = false;
    for (int p = 0; p < D - 1; ++p)
      for (int q = p + 1; q < D; ++q) {
        T a = T(0), b = T(0), g = T(0);
        for (int k = 0; k < D; ++k) {
          a += B(k, p) * B(k, p);
          b += B(k, q) * B(k, q);
          g += B(k, p) * B(k, q);
        }
        if (!(fabs(g) > eps * sqrt(a * b))) continue;  // orthogonal to rounding (or NaN)
        rotated = true;
        const T zeta = (b - a) / (T(2) * g);
        const T t = (zeta >= T(0) ? T(1) : T(-1)) / (fabs(zeta) + sqrt(T(1) + zeta * zeta));
        const T c = T(1) / sqrt(T(1) + t * t), sn = c * t;
        for (int k = 0; k < D; ++k) {
          const T bp = B(k, p), bq = B(k, q), vp = V(k, p), vq = V(k, q);
          B(k, p) = c * bp - sn * bq;
          B(k, q) = sn * bp + c * bq;
          V(k, p) = c * vp - sn * vq;
          V(k, q) = sn * vp + c * vq;
        }
      }
    if (!rotated) break;
  }
  T n[D];
  int small = 0;
  for (int j = 0; j < D; ++j) {
    T s2 = T(0);
    for (int k = 0; k < D; ++k) s2 += B(k, j) * B(k, j);
    n[j] = sqrt(s2);
    if (n[j] < n[small]) small = j;
  }
  Svd<T, D> r;
  r.V = V;
  const int i = (small + 1) % D;  // (i, j, small) is a cyclic order
  for (int k = 0; k < D; ++k) r.U(k, i) = B(k, i) / n[i];
  r.s[i] = n[i];
  if constexpr (D == 2) {
    // det [u0 u1] = 1 with u_small the perpendicular of u_i
    const T sign = small == 1 ? T(1) : T(-1);
    r.U(0, small) = -sign * r.U(1, i);
    r.U(1, small) = sign * r.U(0, i);
  } else {
    const int j = (small + 2) % D;
    T d = T(0);
    for (int k = 0; k < D; ++k) d += r.U(k, i) * B(k, j);
    Vec<T, 3> u;  // Gram-Schmidt against u_i
    T u2 = T(0);
    for (int k = 0; k < D; ++k) {
      u[k] = B(k, j) - d * r.U(k, i);
      u2 += u[k] * u[k];
    }
    const T inv = T(1) / sqrt(u2);
    for (int k = 0; k < D; ++k) r.U(k, j) = u[k] * inv;
    r.s[j] = T(0);
    for (int k = 0; k < D; ++k) r.s[j] += r.U(k, j) * B(k, j);
    for (int k = 0; k < D; ++k) {
      const int k1 = (k + 1) % 3, k2 = (k + 2) % 3;
      r.U(k, small) = r.U(k1, i) * r.U(k2, j) - r.U(k2, i) * r.U(k1, j);
    }
  }
  r.s[small] = T(0);
  for (int k = 0; k < D; ++k) r.s[small] += r.U(k, small) * B(k, small);
  return r;
}

// U diag(z) V^T.
template <typename T, int D>
TMPM_HD Mat<T, D> svd_compose(const Svd<T, D>& f, const Vec<T, D>& z) {
  Mat<T, D> r;
  for (int a = 0; a < D; ++a)
    for (int b = 0; b < D; ++b) {
      T acc = T(0);
      for (int k = 0; k < D; ++k) acc += f.U(a, k) * z[k] * f.V(b, k);
      r(a, b) = acc;
    }
  return r;
}

}  // namespace torchmpm
