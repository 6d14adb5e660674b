// The friction projection (supplement section XI) against any unit normal, and
// the walls (docs/physics.md step 6) built on it; forward and vector-Jacobian product.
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

// The friction projection of supplement eqs 102-107 against a unit normal n:
// the walls (n = sign * e_axis) and the colliders (velocity relative to the
// collider, its surface normal) share it.
template <typename T, int D>
TMPM_HD T dot(const Vec<T, D>& a, const Vec<T, D>& b) {
  T s = T(0);
  for (int d = 0; d < D; ++d) s += a[d] * b[d];
  return s;
}

template <typename T, int D>
TMPM_HD Vec<T, D> axis_normal(int axis, int sign) {
  Vec<T, D> n = Vec<T, D>::zero();
  n[axis] = T(sign);
  return n;
}

template <typename T, int D>
struct FrictionTerms {
  T ln;          // v . n
  Vec<T, D> vt;  // v - l_n n
  T lt;          // sqrt(|v_t|^2 + eps)
  T r;           // l_t + c min(l_n, 0)
  T lt_star;     // max(r, 0)
};

template <typename T, int D>
TMPM_HD FrictionTerms<T, D> friction_terms(const Vec<T, D>& v, const Vec<T, D>& n, T c) {
  FrictionTerms<T, D> w;
  w.ln = dot(v, n);
  for (int d = 0; d < D; ++d) w.vt[d] = v[d] - w.ln * n[d];
  w.lt = sqrt(dot(w.vt, w.vt) + friction_eps<T>());
  w.r = w.lt + c * (w.ln < T(0) ? w.ln : T(0));
  w.lt_star = w.r > T(0) ? w.r : T(0);
  return w;
}

// v <- l_t* v_t / l_t + max(l_n, 0) n; sticky: v <- 0 when l_n < 0.
template <typename T, int D>
TMPM_HD Vec<T, D> friction_project(const Vec<T, D>& v, const Vec<T, D>& n, T c, bool sticky) {
  if (sticky) return dot(v, n) < T(0) ? Vec<T, D>::zero() : v;
  const FrictionTerms<T, D> w = friction_terms(v, n, c);
  const T lp = w.ln > T(0) ? w.ln : T(0);
  Vec<T, D> out;
  for (int d = 0; d < D; ++d) out[d] = w.lt_star * w.vt[d] / w.lt + lp * n[d];
  return out;
}

// VJP of friction_project at (v, n) with cotangent g (supplement eqs 110-116):
// returns dL/dv and, when g_n is non-null, adds dL/dn to it (n taken as a free
// vector; the caller chains through its normalisation). At the kinks the
// one-sided choice matches torch.clamp (the reference): both sides pass.
template <typename T, int D>
TMPM_HD Vec<T, D> friction_project_vjp(const Vec<T, D>& v, const Vec<T, D>& n, T c, bool sticky,
                                       const Vec<T, D>& g, Vec<T, D>* g_n = nullptr) {
  if (sticky) return dot(v, n) < T(0) ? Vec<T, D>::zero() : g;  // piecewise constant in n
  const FrictionTerms<T, D> w = friction_terms(v, n, c);
  const T hr = w.r >= T(0) ? T(1) : T(0);
  const T g_vt_dot = dot(g, w.vt);
  const T g_lt_star = g_vt_dot / w.lt;
  const T g_lt = -g_vt_dot * w.lt_star / (w.lt * w.lt) + g_lt_star * hr;
  // l_n's explicit uses: min(l_n, 0) in r and max(l_n, 0) n.
  const T g_ln = g_lt_star * hr * c * (w.ln <= T(0) ? T(1) : T(0)) + (w.ln >= T(0) ? T(1) : T(0)) * dot(g, n);
  Vec<T, D> g_vt;
  for (int d = 0; d < D; ++d) g_vt[d] = w.lt_star / w.lt * g[d] + g_lt * w.vt[d] / w.lt;
  // v_t = v - (v . n) n, l_n = v . n: dL/dv = (I - n n^T) g_vt + g_ln n.
  const T g_vt_n = dot(g_vt, n);
  Vec<T, D> gv;
  for (int d = 0; d < D; ++d) gv[d] = (g_vt[d] - g_vt_n * n[d]) + g_ln * n[d];
  if (g_n != nullptr) {
    // dL/dn = max(l_n, 0) g - l_n g_vt + (g_ln - g_vt . n) v.
    const T lp = w.ln > T(0) ? w.ln : T(0);
    for (int d = 0; d < D; ++d) (*g_n)[d] += lp * g[d] - w.ln * g_vt[d] + (g_ln - g_vt_n) * v[d];
  }
  return gv;
}

// dL/dc of friction_project at (v, n, c) with cotangent g: l_t* = max(l_t + c min(l_n, 0), 0)
// gives min(l_n, 0) (v_t / l_t) . g where l_t + c min(l_n, 0) >= 0 (the one-sided
// choice of friction_project_vjp); 0 where sticky. For coefficients that are
// differentiable (the pairs of fields, multi_field.h); walls and colliders have none.
template <typename T, int D>
TMPM_HD T friction_project_coefficient_vjp(const Vec<T, D>& v, const Vec<T, D>& n, T c, bool sticky,
                                           const Vec<T, D>& g) {
  if (sticky) return T(0);
  const FrictionTerms<T, D> w = friction_terms(v, n, c);
  if (!(w.r >= T(0))) return T(0);
  return (w.ln < T(0) ? w.ln : T(0)) * dot(g, w.vt) / w.lt;
}

// One wall: the projection against n = sign * e_axis.
template <typename T, int D>
TMPM_HD Vec<T, D> wall_project(const Vec<T, D>& v, int axis, int sign, const BoundaryParams& p) {
  return friction_project(v, axis_normal<T, D>(axis, sign), T(p.friction), p.sticky);
}

template <typename T, int D>
TMPM_HD Vec<T, D> wall_project_vjp(const Vec<T, D>& v, int axis, int sign, const BoundaryParams& p,
                                   const Vec<T, D>& g) {
  return friction_project_vjp(v, axis_normal<T, D>(axis, sign), T(p.friction), p.sticky, g);
}

// All walls of a node in order. With `stages` non-null, stores the velocity
// before each wall (for the VJP); at most 2 D walls.
template <typename T, int D>
TMPM_HD Vec<T, D> apply_boundary(const Vec<T, D>& v_in, const int* node, const BoundaryParams& p) {
  int axis[2 * D], sign[2 * D];
  const int n = walls_of<D>(node, p, axis, sign);
  Vec<T, D> v = v_in;
  for (int k = 0; k < n; ++k) v = wall_project(v, axis[k], sign[k], p);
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
    v = wall_project(v, axis[k], sign[k], p);
  }
  Vec<T, D> g = g_out;
  for (int k = n - 1; k >= 0; --k) g = wall_project_vjp(stage[k], axis[k], sign[k], p, g);
  return g;
}

}  // namespace torchmpm
