// Multi-field contact (docs/physics.md, "Multi-field contact"): each body has a grid
// velocity field of its own, and at a node where two fields have mass their
// velocities go through a Coulomb contact along the lower field's mass gradient,
// with equal and opposite impulses. Forward and vector-Jacobian product of one
// pair and of a node's pairs, the fields' mass moments and their VJP to the
// particles. The projection is the walls' and colliders' (boundary.h).
// Reference: torchmpm/reference/multi_field.py.
#pragma once

#include <cstdint>

#include "boundary.h"
#include "linalg.h"
#include "stencil.h"

namespace torchmpm {

// The most fields a step may have: a node's fields live in fixed arrays.
constexpr int kMaxFields = 16;

// The contact of a step with fields. friction: [count, count] pair
// coefficients (the entries [k, l], k < l, are read; inf: sticky);
// has_distance false: no gap criterion (h = inf).
template <typename T>
struct FieldContact {
  int count;  // K
  const T* friction;
  T distance;
  bool has_distance;
  TMPM_HD T coefficient(int k, int l) const { return friction[k * count + l]; }
};

// Whether a pair coefficient is inf (sticky); the coefficients are never NaN.
template <typename T>
TMPM_HD bool is_sticky(T c) {
  return !(c - c == T(0));
}

// The fields with mass at one node, in increasing field order: their index,
// mass m^k, mass moment a^k and velocity v^k (what the pass updates).
template <typename T, int D>
struct NodeFields {
  int n;
  int id[kMaxFields];
  T m[kMaxFields];
  Vec<T, D> a[kMaxFields];
  Vec<T, D> v[kMaxFields];
};

// The contact normal of a pair k < l: n = a^k / sqrt(|a^k|^2 + eps), out of
// field k toward field l (eps: the friction projection's).
template <typename T, int D>
TMPM_HD Vec<T, D> pair_normal(const Vec<T, D>& ak) {
  const T s = sqrt(dot(ak, ak) + friction_eps<T>());
  Vec<T, D> n;
  for (int d = 0; d < D; ++d) n[d] = ak[d] / s;
  return n;
}

// VJP of pair_normal: dL/da = (I - n n^T) dL/dn / sqrt(|a|^2 + eps).
template <typename T, int D>
TMPM_HD Vec<T, D> pair_normal_vjp(const Vec<T, D>& ak, const Vec<T, D>& g_n) {
  const T s = sqrt(dot(ak, ak) + friction_eps<T>());
  Vec<T, D> n;
  for (int d = 0; d < D; ++d) n[d] = ak[d] / s;
  const T gn = dot(n, g_n);
  Vec<T, D> g;
  for (int d = 0; d < D; ++d) g[d] = (g_n[d] - gn * n[d]) / s;
  return g;
}

// Whether fields i < j of `f` (both with mass) touch: always without a gap
// criterion, else where (a^k / m^k - a^l / m^l) . n <= h. Piecewise constant:
// no VJP.
template <typename T, int D>
TMPM_HD bool pair_touches(const FieldContact<T>& fc, const NodeFields<T, D>& f, int i, int j, const Vec<T, D>& n) {
  if (!fc.has_distance) return true;
  T gap = T(0);
  for (int d = 0; d < D; ++d) gap += (f.a[i][d] / f.m[i] - f.a[j][d] / f.m[j]) * n[d];
  return gap <= fc.distance;
}

// One pair i < j in contact: v_rel = v^k - v^l, dv = project(v_rel, -n, c) - v_rel,
// v^k += m^l / (m^k + m^l) dv, v^l -= m^k / (m^k + m^l) dv.
template <typename T, int D>
TMPM_HD void pair_contact(NodeFields<T, D>& f, int i, int j, const Vec<T, D>& n, T c) {
  Vec<T, D> v_rel, nn;
  for (int d = 0; d < D; ++d) {
    v_rel[d] = f.v[i][d] - f.v[j][d];
    nn[d] = -n[d];
  }
  const bool sticky = is_sticky(c);
  const Vec<T, D> proj = friction_project(v_rel, nn, sticky ? T(0) : c, sticky);
  const T total = f.m[i] + f.m[j];
  const T wk = f.m[j] / total, wl = f.m[i] / total;
  for (int d = 0; d < D; ++d) {
    const T dv = proj[d] - v_rel[d];
    f.v[i][d] = f.v[i][d] + wk * dv;
    f.v[j][d] = f.v[j][d] - wl * dv;
  }
}

// Cotangents of one pair's inputs: the velocities (in place: in, the cotangents
// of v^k, v^l after the pair; out, before it), the masses and the lower field's
// moment (added), and dL/dc (returned). f holds the velocities before the pair.
template <typename T, int D>
TMPM_HD T pair_contact_vjp(const NodeFields<T, D>& f, int i, int j, T c, Vec<T, D>& gk, Vec<T, D>& gl, T& g_mk,
                           T& g_ml, Vec<T, D>& g_ak) {
  const Vec<T, D> n = pair_normal(f.a[i]);
  Vec<T, D> v_rel, nn;
  for (int d = 0; d < D; ++d) {
    v_rel[d] = f.v[i][d] - f.v[j][d];
    nn[d] = -n[d];
  }
  const bool sticky = is_sticky(c);
  const T cf = sticky ? T(0) : c;
  const Vec<T, D> proj = friction_project(v_rel, nn, cf, sticky);
  const T total = f.m[i] + f.m[j];
  const T wk = f.m[j] / total, wl = f.m[i] / total;
  Vec<T, D> g_dv, dv;
  T g_wk = T(0), g_wl = T(0);
  for (int d = 0; d < D; ++d) {
    dv[d] = proj[d] - v_rel[d];
    g_dv[d] = wk * gk[d] - wl * gl[d];
    g_wk += dv[d] * gk[d];
    g_wl -= dv[d] * gl[d];
  }
  // dw_k/dm^k = -w_k / s, dw_k/dm^l = w_l / s, dw_l/dm^k = w_k / s, dw_l/dm^l = -w_l / s.
  g_mk += (wk * (g_wl - g_wk)) / total;
  g_ml += (wl * (g_wk - g_wl)) / total;
  // dv = P(v_rel, -n) - v_rel: through the projection in v_rel and in its normal -n.
  Vec<T, D> g_nn = Vec<T, D>::zero();
  const Vec<T, D> g_proj = friction_project_vjp(v_rel, nn, cf, sticky, g_dv, &g_nn);
  Vec<T, D> g_n;
  for (int d = 0; d < D; ++d) {
    const T g_rel = g_proj[d] - g_dv[d];
    gk[d] = gk[d] + g_rel;
    gl[d] = gl[d] - g_rel;
    g_n[d] = -g_nn[d];
  }
  const Vec<T, D> ga = pair_normal_vjp(f.a[i], g_n);
  for (int d = 0; d < D; ++d) g_ak[d] += ga[d];
  return friction_project_coefficient_vjp(v_rel, nn, cf, sticky, g_dv);
}

// The first `n_pairs` pairs of a node's fields in lexicographic order, each in
// contact or not, each on the current velocities.
template <typename T, int D>
TMPM_HD void contact_pairs(const FieldContact<T>& fc, NodeFields<T, D>& f, int n_pairs) {
  int q = 0;
  for (int i = 0; i + 1 < f.n; ++i) {
    const Vec<T, D> n = pair_normal(f.a[i]);
    for (int j = i + 1; j < f.n; ++j, ++q) {
      if (q == n_pairs) return;
      if (pair_touches(fc, f, i, j, n)) pair_contact(f, i, j, n, fc.coefficient(f.id[i], f.id[j]));
    }
  }
}

// The contact pass at one node (after the grid update, before the colliders):
// every pair of its fields.
template <typename T, int D>
TMPM_HD void contact_fields(const FieldContact<T>& fc, NodeFields<T, D>& f) {
  contact_pairs(fc, f, f.n * (f.n - 1) / 2);
}

// VJP of contact_fields, the pairs in reverse order. pre: the node before the
// pass (velocities v_pre). g_v [f.n]: in, the cotangents of the velocities after
// the pass; out, of v_pre. g_m, g_a [f.n]: the masses' and moments' cotangents
// (added). add_gc(k, l, value): dL/dc_kl of fields k < l in contact. The
// velocities before each pair are replayed from v_pre (few fields share a node).
template <typename T, int D, typename AddCoefficientGrad>
TMPM_HD void contact_fields_vjp(const FieldContact<T>& fc, const NodeFields<T, D>& pre, Vec<T, D>* g_v, T* g_m,
                                Vec<T, D>* g_a, AddCoefficientGrad&& add_gc) {
  if (pre.n < 2) return;
  NodeFields<T, D> f = pre;
  int q = pre.n * (pre.n - 1) / 2;
  for (int i = pre.n - 2; i >= 0; --i) {
    const Vec<T, D> n = pair_normal(pre.a[i]);
    for (int j = pre.n - 1; j > i; --j) {
      --q;  // (i, j) is pair q
      if (!pair_touches(fc, pre, i, j, n)) continue;
      for (int k = 0; k < pre.n; ++k) f.v[k] = pre.v[k];
      contact_pairs(fc, f, q);
      const T gc = pair_contact_vjp(f, i, j, fc.coefficient(pre.id[i], pre.id[j]), g_v[i], g_v[j], g_m[i],
                                    g_m[j], g_a[i]);
      add_gc(pre.id[i], pre.id[j], gc);
    }
  }
}

// A particle's share of a node's mass moment, a_i += N_ip m_p dpos (dpos = x_i - x_p).
template <typename T, int D>
TMPM_HD Vec<T, D> mass_moment_contribution(T n, T m, const Vec<T, D>& dpos) {
  const T nm = n * m;
  Vec<T, D> r;
  for (int d = 0; d < D; ++d) r[d] = nm * dpos[d];
  return r;
}

// VJP of a particle's mass moments: with load_ga(o, ga) the cotangent dL/da_i of
// stencil node o (its field's grid), adds dL/dm_p = sum N dpos . dL/da_i to g_m
// and dL/dx_p = sum (m_p (dpos . dL/da_i) dN/dx_p - N m_p dL/da_i) to g_x.
template <typename T, int D, typename LoadGa>
TMPM_HD void mass_moment_vjp(const Stencil<T, D>& s, T dx, T inv_dx, T m, LoadGa&& load_ga, bool need_x,
                             bool need_m, Vec<T, D>& g_x, T& g_m) {
  T dw[3][D];
  for (int d = 0; d < D; ++d)
    for (int o = 0; o < 3; ++o) dw[o][d] = inv_dx * bspline_dweight(o, s.fx[d]);
  constexpr int kNodes = D == 2 ? 9 : 27;
  T sum_m = T(0);
  Vec<T, D> sum_x = Vec<T, D>::zero();
  for (int q = 0; q < kNodes; ++q) {
    int o[D];
    for (int d = D - 1, r = q; d >= 0; --d, r /= 3) o[d] = r % 3;
    Vec<T, D> ga;
    load_ga(o, ga);
    const T n = stencil_weight(s, o);
    const Vec<T, D> dpos = stencil_dpos(s, o, dx);
    const T pg = dot(dpos, ga);
    sum_m += n * pg;
    if (need_x) {
      for (int d = 0; d < D; ++d) {
        T dn = dw[o[d]][d];
        for (int e = 0; e < D; ++e)
          if (e != d) dn *= s.w[o[e]][e];
        sum_x[d] += m * pg * dn - n * m * ga[d];
      }
    }
  }
  if (need_m) g_m += sum_m;
  if (need_x)
    for (int d = 0; d < D; ++d) g_x[d] += sum_x[d];
}

}  // namespace torchmpm
