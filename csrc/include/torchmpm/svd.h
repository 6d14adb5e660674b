// Singular value decomposition of a 2x2 or 3x3 matrix, F = U diag(s) V^T with
// det U = det V = +1 (docs/physics.md): the smallest singular value carries
// the sign of det F, so s has a negative entry exactly for an inverted F.
#pragma once

#include <cmath>

#include "linalg.h"
#include "select.h"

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
//
// Written over a value type V (select.h): on SIMD lanes a rotation is applied
// where its lane's test asks for it and the sweeps go on while any lane
// rotates. A sweep without a rotation leaves B as it was, so the sweeps a lane
// makes after converging change nothing, and every lane gets bitwise the
// scalar result: the same SVD, accurate to rounding, in float32 and float64.
template <typename V, int D>
TMPM_HD Svd<V, D> svd(const Mat<V, D>& F) {
  using T = scalar_of_t<V>;
  const V eps = V(sizeof(T) == 8 ? T(2.2e-16) : T(1.2e-7));
  Mat<V, D> B = F, W = Mat<V, D>::identity();
  for (int sweep = 0; sweep < 16; ++sweep) {
    bool rotated = false;
    for (int p = 0; p < D - 1; ++p)
      for (int q = p + 1; q < D; ++q) {
        V a = V(0), b = V(0), g = V(0);
        for (int k = 0; k < D; ++k) {
          a += B(k, p) * B(k, p);
          b += B(k, q) * B(k, q);
          g += B(k, p) * B(k, q);
        }
        const auto rotate = fabs(g) > eps * sqrt(a * b);  // false where orthogonal to rounding (or NaN)
        if (!any_lane(rotate)) continue;
        rotated = true;
        const V zeta = (b - a) / (V(2) * g);
        const V t = select(zeta >= V(0), V(1), V(-1)) / (fabs(zeta) + sqrt(V(1) + zeta * zeta));
        const V c = V(1) / sqrt(V(1) + t * t), sn = c * t;
        for (int k = 0; k < D; ++k) {
          const V bp = B(k, p), bq = B(k, q), vp = W(k, p), vq = W(k, q);
          B(k, p) = select(rotate, c * bp - sn * bq, bp);
          B(k, q) = select(rotate, sn * bp + c * bq, bq);
          W(k, p) = select(rotate, c * vp - sn * vq, vp);
          W(k, q) = select(rotate, sn * vp + c * vq, vq);
        }
      }
    if (!rotated) break;
  }
  V n[D];
  for (int j = 0; j < D; ++j) {
    V s2 = V(0);
    for (int k = 0; k < D; ++k) s2 += B(k, j) * B(k, j);
    n[j] = sqrt(s2);
  }
  Svd<V, D> r;
  r.V = W;
  // `small`: the column of smallest norm (the first of equals), as masks;
  // (i, j, small) is a cyclic order.
  const auto small1 = n[1] < n[0];
  if constexpr (D == 2) {
    // pick(x0, x1): the value for small = 0, 1
    auto pick = [&](const V& x0, const V& x1) { return select(small1, x1, x0); };
    V ui[2], us[2];
    const V ni = pick(n[1], n[0]);
    for (int k = 0; k < 2; ++k) ui[k] = pick(B(k, 1), B(k, 0)) / ni;
    // det [u0 u1] = 1 with u_small the perpendicular of u_i
    const V sign = select(small1, V(1), V(-1));
    us[0] = -sign * ui[1];
    us[1] = sign * ui[0];
    V ss = V(0);
    for (int k = 0; k < 2; ++k) ss += us[k] * pick(B(k, 0), B(k, 1));
    for (int k = 0; k < 2; ++k) {
      r.U(k, 0) = pick(us[k], ui[k]);
      r.U(k, 1) = pick(ui[k], us[k]);
    }
    r.s[0] = pick(ss, ni);
    r.s[1] = pick(ni, ss);
  } else {
    const auto small2 = n[2] < select(small1, n[1], n[0]);
    const auto is0 = !small1 && !small2, is1 = small1 && !small2;
    // pick(x0, x1, x2): the value for small = 0, 1, 2
    auto pick = [&](const V& x0, const V& x1, const V& x2) { return select(is0, x0, select(is1, x1, x2)); };
    V ui[3], uj[3], us[3], bj[3];
    const V ni = pick(n[1], n[2], n[0]);
    for (int k = 0; k < 3; ++k) {
      ui[k] = pick(B(k, 1), B(k, 2), B(k, 0)) / ni;
      bj[k] = pick(B(k, 2), B(k, 0), B(k, 1));
    }
    V d = V(0);
    for (int k = 0; k < 3; ++k) d += ui[k] * bj[k];
    V u[3];  // Gram-Schmidt against u_i
    V u2 = V(0);
    for (int k = 0; k < 3; ++k) {
      u[k] = bj[k] - d * ui[k];
      u2 += u[k] * u[k];
    }
    const V inv = V(1) / sqrt(u2);
    for (int k = 0; k < 3; ++k) uj[k] = u[k] * inv;
    V sj = V(0);
    for (int k = 0; k < 3; ++k) sj += uj[k] * bj[k];
    for (int k = 0; k < 3; ++k) {
      const int k1 = (k + 1) % 3, k2 = (k + 2) % 3;
      us[k] = ui[k1] * uj[k2] - ui[k2] * uj[k1];
    }
    V ss = V(0);
    for (int k = 0; k < 3; ++k) ss += us[k] * pick(B(k, 0), B(k, 1), B(k, 2));
    // column c is u_small, u_j or u_i as small = c, c - 1 or c - 2 (mod 3)
    for (int k = 0; k < 3; ++k) {
      r.U(k, 0) = pick(us[k], uj[k], ui[k]);
      r.U(k, 1) = pick(ui[k], us[k], uj[k]);
      r.U(k, 2) = pick(uj[k], ui[k], us[k]);
    }
    r.s[0] = pick(ss, sj, ni);
    r.s[1] = pick(ni, ss, sj);
    r.s[2] = pick(sj, ni, ss);
  }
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
