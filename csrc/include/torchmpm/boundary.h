// Grid update and wall friction projection (PHYSICS.md steps 5-6, supplement
// section XI), forward and vector-Jacobian product.
#pragma once

#include <cmath>

#include "linalg.h"

namespace torchmpm {

template <typename T>
TMPM_HD T friction_eps() {
  return sizeof(T) == 8 ? T(1e-30) : T(1e-20);
}

struct BoundaryParams {
  int res[3];
  int bound;
  double friction;
  bool sticky;
};

// The walls touching node `node`, in the order they are applied: for each axis,
// the lower wall then the upper. Writes (axis, sign) pairs; returns the count.
template <int D>
TMPM_HD int walls_of(const int* node, const BoundaryParams& p, int* axis, int* sign) {
  int n = 0;
  for (int d = 0; d < D; ++d) {
    if (node[d] < p.bound) {
      axis[n] = d;
      sign[n] = 1;
      ++n;
    }
    if (node[d] > p.res[d] - 1 - p.bound) {
      axis[n] = d;
      sign[n] = -1;
      ++n;
    }
  }
  return n;
}

// The quantities of supplement eqs 102-107 for one wall, n = sign * e_axis.
template <typename T, int D>
struct WallTerms {
  T ln;        // v . n
  Vec<T, D> vt;  // v - l_n n
  T lt;        // sqrt(|v_t|^2 + eps)
  T r;         // l_t + c min(l_n, 0)
  T lt_star;   // max(r, 0)
};

template <typename T, int D>
TMPM_HD WallTerms<T, D> wall_terms(const Vec<T, D>& v, int axis, int sign, const BoundaryParams& p) {
  WallTerms<T, D> w;
  w.ln = T(sign) * v[axis];
  w.vt = v;
  w.vt[axis] = T(0);
  T vt2 = T(0);
  for (int d = 0; d < D; ++d) vt2 += w.vt[d] * w.vt[d];
  w.lt = sqrt(vt2 + friction_eps<T>());
  w.r = w.lt + T(p.friction) * (w.ln < T(0) ? w.ln : T(0));
  w.lt_star = w.r > T(0) ? w.r : T(0);
  return w;
}

// One wall: v <- l_t* v_t / l_t + max(l_n, 0) n; sticky walls zero v when l_n < 0.
template <typename T, int D>
TMPM_HD Vec<T, D> friction_project(const Vec<T, D>& v, int axis, int sign, const BoundaryParams& p) {
  if (p.sticky) return T(sign) * v[axis] < T(0) ? Vec<T, D>::zero() : v;
  const WallTerms<T, D> w = wall_terms(v, axis, sign, p);
  Vec<T, D> out;
  for (int d = 0; d < D; ++d) out[d] = w.lt_star * w.vt[d] / w.lt;
  out[axis] += (w.ln > T(0) ? w.ln : T(0)) * T(sign);
  return out;
}

// VJP of friction_project at input v with cotangent g (supplement eqs 110-116).
// At the kinks the one-sided choice matches torch.clamp (the reference): both
// sides pass.
template <typename T, int D>
TMPM_HD Vec<T, D> friction_project_vjp(const Vec<T, D>& v, int axis, int sign, const BoundaryParams& p,
                                       const Vec<T, D>& g) {
  if (p.sticky) return T(sign) * v[axis] < T(0) ? Vec<T, D>::zero() : g;
  const WallTerms<T, D> w = wall_terms(v, axis, sign, p);
  const T c = T(p.friction);
  const T hr = w.r >= T(0) ? T(1) : T(0);
  T g_vt_dot = T(0);  // g . v_t
  for (int d = 0; d < D; ++d) g_vt_dot += g[d] * w.vt[d];
  const T g_lt_star = g_vt_dot / w.lt;
  const T g_lt = -g_vt_dot * w.lt_star / (w.lt * w.lt) + g_lt_star * hr;
  const T g_ln = g_lt_star * hr * c * (w.ln <= T(0) ? T(1) : T(0)) +
                 (w.ln >= T(0) ? T(1) : T(0)) * T(sign) * g[axis];
  Vec<T, D> gv;
  for (int d = 0; d < D; ++d) gv[d] = w.lt_star / w.lt * g[d] + g_lt * w.vt[d] / w.lt;
  // v_t = (I - n n^T) v, l_n = n . v
  gv[axis] = g_ln * T(sign);
  return gv;
}

// All walls of a node in order. With `stages` non-null, stores the velocity
// before each wall (for the VJP); at most 2 D walls.
template <typename T, int D>
TMPM_HD Vec<T, D> apply_boundary(const Vec<T, D>& v_in, const int* node, const BoundaryParams& p) {
  int axis[2 * D], sign[2 * D];
  const int n = walls_of<D>(node, p, axis, sign);
  Vec<T, D> v = v_in;
  for (int k = 0; k < n; ++k) v = friction_project(v, axis[k], sign[k], p);
  return v;
}

template <typename T, int D>
TMPM_HD Vec<T, D> apply_boundary_vjp(const Vec<T, D>& v_in, const int* node, const BoundaryParams& p,
                                     const Vec<T, D>& g_out) {
  int axis[2 * D], sign[2 * D];
  const int n = walls_of<D>(node, p, axis, sign);
  if (n == 0) return g_out;
  Vec<T, D> stage[2 * D];
  Vec<T, D> v = v_in;
  for (int k = 0; k < n; ++k) {
    stage[k] = v;
    v = friction_project(v, axis[k], sign[k], p);
  }
  Vec<T, D> g = g_out;
  for (int k = n - 1; k >= 0; --k) g = friction_project_vjp(stage[k], axis[k], sign[k], p, g);
  return g;
}

}  // namespace torchmpm
