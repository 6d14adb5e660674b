// Quadratic B-spline stencil of MLS-MPM (docs/physics.md step 1).
#pragma once

#include <cmath>
#include <cstdint>

#include "linalg.h"

namespace torchmpm {

template <typename T, int D>
struct Stencil {
  int base[D];   // lowest stencil node, floor(x / dx - 0.5)
  T fx[D];       // x / dx - base, in [0.5, 1.5)
  T w[3][D];     // w[o][d]: weight of offset o on axis d
};

// Quadratic B-spline weights of the 3 nodes from fx = x / dx - base in
// [0.5, 1.5). V: a scalar, or SIMD lanes of one (the CPU lane stencil).
template <typename V>
TMPM_HD void bspline_weights(const V& f, V& w0, V& w1, V& w2) {
  const V a = V(1.5) - f, c = f - V(1), e = f - V(0.5);
  w0 = V(0.5) * a * a;
  w1 = V(0.75) - c * c;
  w2 = V(0.5) * e * e;
}

// floor(xs - 0.5) for xs = x / dx on an axis of `res` nodes, in `b`. False
// when xs is not finite or the 3-node stencil from b would leave the axis.
// Compared in floating point before the int conversion, which is undefined for
// values out of int range.
template <typename T>
TMPM_HD bool stencil_axis_base(T xs, int res, T& b) {
  if (!(xs == xs) || !(xs - xs == T(0))) return false;  // NaN or inf
  b = floor(xs - T(0.5));
  return b >= T(0) && b + T(2) <= T(res - 1);
}

// The stencil's base node alone (the CPU binning), with make_stencil's test.
template <typename T, int D>
TMPM_HD bool stencil_base(const T* x, T inv_dx, const int* res, int* base) {
  for (int d = 0; d < D; ++d) {
    T b;
    if (!stencil_axis_base(x[d] * inv_dx, res[d], b)) return false;
    base[d] = static_cast<int>(b);
  }
  return true;
}

// Fills `s` from a particle position. Returns false (and leaves `s` unusable) when
// the position is not finite or its 3^dim stencil would leave the grid of `res`
// nodes per axis: such a particle must be reported, never scattered.
template <typename T, int D>
TMPM_HD bool make_stencil(const T* x, T inv_dx, const int* res, Stencil<T, D>& s) {
  for (int d = 0; d < D; ++d) {
    const T xs = x[d] * inv_dx;
    T b;
    if (!stencil_axis_base(xs, res[d], b)) return false;
    s.base[d] = static_cast<int>(b);
    const T f = xs - b;
    s.fx[d] = f;
    bspline_weights(f, s.w[0][d], s.w[1][d], s.w[2][d]);
  }
  return true;
}

// d w[o][d] / d fx[d].
template <typename T>
TMPM_HD T bspline_dweight(int o, T f) {
  return o == 0 ? (f - T(1.5)) : (o == 1 ? T(-2) * (f - T(1)) : (f - T(0.5)));
}

// Linear node index, axis 0 slowest (the reference's layout).
template <int D>
TMPM_HD int64_t node_index(const int* node, const int* res) {
  int64_t lin = 0;
  for (int d = 0; d < D; ++d) lin = lin * res[d] + node[d];
  return lin;
}

// The stencil as rows of 3 nodes along the last axis (adjacent in memory):
// calls fn(oi, oj, off) with the offsets on the first axes (oi only in 3D, else
// 0) and the linear offset of the row's first node from the base node. Callers
// take moments level by level instead of per node.
template <int D, typename Fn>
TMPM_HD void stencil_row_offsets(const int* res, Fn&& fn) {
  const int64_t sj = res[D - 1];
  if constexpr (D == 3) {
    const int64_t si = static_cast<int64_t>(res[1]) * res[2];
    TMPM_UNROLL
    for (int i = 0; i < 3; ++i)
      TMPM_UNROLL
      for (int j = 0; j < 3; ++j) fn(i, j, i * si + j * sj);
  } else {
    TMPM_UNROLL
    for (int j = 0; j < 3; ++j) fn(0, j, j * sj);
  }
}

// Product of the weights of the first axes of row (oi, oj): w[oi][0] w[oj][1]
// (3D) or w[oj][0] (2D). S: a stencil (Stencil or a lane stencil).
template <typename V, int D, typename S>
TMPM_HD V row_weight(const S& s, int oi, int oj) {
  if constexpr (D == 3) {
    return s.w[oi][0] * s.w[oj][1];
  } else {
    return s.w[oj][0];
  }
}

// Weight N_ip of offset o, multiplied in axis order like the reference.
template <typename T, int D>
TMPM_HD T stencil_weight(const Stencil<T, D>& s, const int* o) {
  T n = T(1);
  for (int d = 0; d < D; ++d) n *= s.w[o[d]][d];
  return n;
}

// dpos = x_i - x_p = (o - fx) dx.
template <typename T, int D>
TMPM_HD Vec<T, D> stencil_dpos(const Stencil<T, D>& s, const int* o, T dx) {
  Vec<T, D> r;
  for (int d = 0; d < D; ++d) r[d] = (T(o[d]) - s.fx[d]) * dx;
  return r;
}

}  // namespace torchmpm
