// Return maps after G2P (docs/physics.md, "Plasticity: the return map after
// G2P") and their vector-Jacobian products: G2P's trial gradient F* becomes
// F' = Z(F*) = U diag(z(s)) V^T for snow, sand and von Mises, J*^(1/d) I for the
// fluid. The VJPs use isotropic_vjp (isotropic.h; derivation in isotropic.md).
#pragma once

#include <cmath>
#include <limits>

#include "isotropic.h"
#include "linalg.h"
#include "materials.h"
#include "svd.h"

namespace torchmpm {

using std::cbrt;
using std::cos;
using std::sin;

// The op's packed plastic parameters, in the layout of its [B, N, 5] `plastic`
// tensor: X(field). Checked at load against torchmpm/materials/table.py's
// PLASTIC_PARAMS (torchmpm::plastic_param_names in ops.cpp).
#define TORCHMPM_PLASTIC_PARAMS(X) \
  X(yield_stress)   /* tau_Y, von Mises */         \
  X(friction_angle) /* phi in degrees, sand */     \
  X(theta_c)        /* snow */                      \
  X(theta_s)        /* snow */                      \
  X(xi)             /* snow */

// One particle's plastic parameters.
template <typename T>
struct PlasticParams {
#define TORCHMPM_PLASTIC_FIELD(f) T f;
  TORCHMPM_PLASTIC_PARAMS(TORCHMPM_PLASTIC_FIELD)
#undef TORCHMPM_PLASTIC_FIELD
#define TORCHMPM_PLASTIC_COUNT(f) +1
  static constexpr int kSize = 0 TORCHMPM_PLASTIC_PARAMS(TORCHMPM_PLASTIC_COUNT);
#undef TORCHMPM_PLASTIC_COUNT
  TMPM_HD static PlasticParams zero() {
    PlasticParams q;
#define TORCHMPM_PLASTIC_ZERO(f) q.f = T(0);
    TORCHMPM_PLASTIC_PARAMS(TORCHMPM_PLASTIC_ZERO)
#undef TORCHMPM_PLASTIC_ZERO
    return q;
  }
  TMPM_HD static PlasticParams load(const T* p) {
    PlasticParams q;
    int k = 0;
#define TORCHMPM_PLASTIC_LOAD(f) q.f = p[k++];
    TORCHMPM_PLASTIC_PARAMS(TORCHMPM_PLASTIC_LOAD)
#undef TORCHMPM_PLASTIC_LOAD
    return q;
  }
  TMPM_HD void store(T* p) const {
    int k = 0;
#define TORCHMPM_PLASTIC_STORE(f) p[k++] = f;
    TORCHMPM_PLASTIC_PARAMS(TORCHMPM_PLASTIC_STORE)
#undef TORCHMPM_PLASTIC_STORE
  }
};

// One particle's model and everything the model reads.
template <typename T>
struct ParticleMaterial {
  int id;  // Material
  T mu, lam;
  PlasticParams<T> q;
  T Jp;  // snow's plastic volume ratio at the start of the step (1 without state)
};

// Cotangents of a ParticleMaterial's inputs, accumulated by the VJPs.
template <typename T>
struct MaterialGrads {
  T mu, lam, Jp;
  PlasticParams<T> q;
  TMPM_HD static MaterialGrads zero() { return MaterialGrads{T(0), T(0), T(0), PlasticParams<T>::zero()}; }
};

// Drucker-Prager cone coefficient alpha of friction angle phi (degrees), and
// d alpha / d phi (per degree) into *dalpha. 3D: alpha = sqrt(2/3) 2 sin(phi) /
// (3 - sin(phi)); 2D: alpha = sin(phi) / sqrt(2), which with the Hencky stress
// is exactly plane-strain Mohr-Coulomb (docs/physics.md, "Sand").
template <typename T, int D>
TMPM_HD T sand_alpha(T phi_deg, T* dalpha) {
  using S = scalar_of_t<T>;
  const T rad = T(S(3.14159265358979323846 / 180.0));
  const T sp = sin(phi_deg * rad), cp = cos(phi_deg * rad);
  if (D == 2) {
    const T k = T(S(0.70710678118654752440));  // 1 / sqrt(2)
    *dalpha = k * cp * rad;
    return k * sp;
  }
  const T k = T(S(0.81649658092772603273));  // sqrt(2/3)
  *dalpha = k * T(6) * cp / ((T(3) - sp) * (T(3) - sp)) * rad;
  return k * T(2) * sp / (T(3) - sp);
}

// The von Mises / sand return map on e = ln s, and what its VJP reuses. Yield:
// e' = e - gamma dev e with gamma = dg / |dev e|, dg = |dev e| + beta tr e
// + (terms without e). Over a value type V (select.h): the branches are masks,
// `yield` and `tension` (sand's separating grains, z = 1); neither: unchanged.
template <typename T, int D>
struct LogReturn {
  mask_t<T> yield, tension;
  Vec<T, D> e, dev, eh, z;  // e, dev e, e', z = exp(e') (1 under tension)
  T tr, norm, gamma, beta;
  T c, alpha, dalpha;  // sand: (d lam + 2 mu) / (2 mu), alpha, d alpha / d phi
};

template <typename T, int D>
TMPM_HD LogReturn<T, D> log_return(const ParticleMaterial<T>& m, const Vec<T, D>& s) {
  LogReturn<T, D> r{};
  r.tr = T(0);
  for (int i = 0; i < D; ++i) {
    r.e[i] = log(s[i]);
    r.tr += r.e[i];
  }
  const T mean = r.tr / T(D);
  T n2 = T(0);
  for (int i = 0; i < D; ++i) {
    r.dev[i] = r.e[i] - mean;
    n2 += r.dev[i] * r.dev[i];
  }
  r.norm = sqrt(n2);
  T dg;
  // Called for von Mises and sand only (return_map's switch).
  if (m.id == kVonMises) {
    r.beta = T(0);
    dg = r.norm - m.q.yield_stress / (T(2) * m.mu);
    r.tension = T(0) != T(0);
  } else {
    r.tension = r.tr >= T(0);  // the grains separate
    r.alpha = sand_alpha<T, D>(m.q.friction_angle, &r.dalpha);
    r.c = (T(D) * m.lam + T(2) * m.mu) / (T(2) * m.mu);
    r.beta = r.c * r.alpha;
    dg = r.norm + r.c * r.tr * r.alpha;
  }
  r.yield = !r.tension && dg > T(0);
  r.gamma = dg / r.norm;  // used where yield holds (norm > 0 there)
  for (int i = 0; i < D; ++i) {
    r.eh[i] = r.e[i] - r.gamma * r.dev[i];
    r.z[i] = select(r.tension, T(1), exp(r.eh[i]));
  }
  return r;
}

// Snow's clamp z = clamp(s, 1 - theta_c, 1 + theta_s); returns where it moved any s.
template <typename T, int D>
TMPM_HD mask_t<T> snow_clamp(const ParticleMaterial<T>& m, const Vec<T, D>& s, Vec<T, D>& z) {
  const T lo = T(1) - m.q.theta_c, hi = T(1) + m.q.theta_s;
  mask_t<T> moved = T(0) != T(0);
  for (int i = 0; i < D; ++i) {
    z[i] = select(s[i] < lo, lo, select(s[i] > hi, hi, s[i]));
    moved = moved || z[i] != s[i];
  }
  return moved;
}

// Which return map a model has: the one complete switch over the models here,
// so that a model added to the table must be placed (-Werror=switch), and no
// model falls into another's map.
enum ReturnMapFamily : int { kNoMap, kFluidMap, kSnowMap, kLogMap, kUnknownMap };

TMPM_HD constexpr ReturnMapFamily return_map_family(int id) {
  switch (static_cast<Material>(id)) {
    case kNeoHookean:
    case kFixedCorotated:
    case kLinear:
      return kNoMap;
    case kFluid:
      return kFluidMap;
    case kSnow:
      return kSnowMap;
    case kSand:
    case kVonMises:
      return kLogMap;
    case kNumMaterials:
      break;
  }
  return kUnknownMap;
}

template <typename T, int D>
TMPM_HD T fluid_root(T J) {
  using S = scalar_of_t<T>;
  // NaN where inverted
  return select(J > T(0), D == 2 ? sqrt(J) : cbrt(J), T(std::numeric_limits<S>::quiet_NaN()));
}

// Whether the model's return map works on the SVD of F*.
TMPM_HD constexpr bool return_map_uses_svd(int id) {
  return return_map_family(id) == kSnowMap || return_map_family(id) == kLogMap;
}

// F' = Z(F*) and Jp' (in/out: Jp holds the particle's Jp, and snow's new one on
// return). Elastic models and unchanged particles keep F' = F* exactly.
// `known`: the SVD of F* where the caller has it, else null. Over a value type
// (select.h) whose lanes share one model m.id.
template <typename T, int D>
TMPM_HD void return_map(const ParticleMaterial<T>& m, const Mat<T, D>& Fs, Mat<T, D>& Fn, T& Jp,
                        const Svd<T, D>* known = nullptr) {
  Fn = Fs;
  const ReturnMapFamily family = return_map_family(m.id);
  if (family == kUnknownMap) {
    Fn = nan_matrix<T, D>();
    return;
  }
  if (family == kFluidMap) {
    const T r = fluid_root<T, D>(determinant(Fs));
    Fn = r * Mat<T, D>::identity();
    return;
  }
  if (family == kNoMap) return;
  const Svd<T, D> f = known != nullptr ? *known : svd(Fs);
  if (family == kSnowMap) {
    Vec<T, D> z;
    const mask_t<T> moved = snow_clamp(m, f.s, z);
    if (!any_lane(moved)) return;
    T ps = T(1), pz = T(1);
    for (int i = 0; i < D; ++i) {
      ps *= f.s[i];
      pz *= z[i];
    }
    Fn = blend(moved, svd_compose(f, z), Fs);
    Jp = select(moved, m.Jp * ps / pz, Jp);
    return;
  }
  const LogReturn<T, D> r = log_return(m, f.s);
  const mask_t<T> changed = r.yield || r.tension;
  if (any_lane(changed)) Fn = blend(changed, svd_compose(f, r.z), Fs);
}

// VJP of return_map: gFs = dL/dF* from gFn = dL/dF' and gJpn = dL/dJp'; the
// parameters' cotangents are added to g. Every branch of the forward is a mask
// here: a lane adds zero where its branch does not hold.
template <typename T, int D>
TMPM_HD void return_map_vjp(const ParticleMaterial<T>& m, const Mat<T, D>& Fs, const Mat<T, D>& gFn, T gJpn,
                            Mat<T, D>& gFs, MaterialGrads<T>& g, const Svd<T, D>* known = nullptr) {
  gFs = gFn;
  const ReturnMapFamily family = return_map_family(m.id);
  if (family == kUnknownMap) {
    gFs = nan_matrix<T, D>();
    return;
  }
  if (family == kFluidMap) {
    // F' = J^(1/d) I: dL/dF* = (1/d) J^(1/d - 1) tr(gFn) cof(F*).
    const T J = determinant(Fs);
    gFs = (trace(gFn) * fluid_root<T, D>(J) / (T(D) * J)) * cofactor(Fs);
  }
  if (family != kSnowMap) g.Jp += gJpn;  // Jp' = Jp
  if (family == kNoMap || family == kFluidMap) return;
  const Svd<T, D> f = known != nullptr ? *known : svd(Fs);
  Mat<T, D> sym = Mat<T, D>::zero(), anti = Mat<T, D>::zero();
  Vec<T, D> gs;
  if (family == kSnowMap) {
    Vec<T, D> z;
    const mask_t<T> moved = snow_clamp(m, f.s, z);
    if (!any_lane(moved)) {
      g.Jp += gJpn;
      return;
    }
    const Mat<T, D> G = singular_frame(f, gFn);
    T ps = T(1), pz = T(1);
    for (int i = 0; i < D; ++i) {
      ps *= f.s[i];
      pz *= z[i];
    }
    const T Jpn = m.Jp * ps / pz, w = gJpn * Jpn;  // d Jp' = Jp' (sum ds/s - sum dz/z)
    const T lo = T(1) - m.q.theta_c;
    g.Jp += select(moved, gJpn * ps / pz, gJpn);
    for (int i = 0; i < D; ++i) {
      const mask_t<T> inside = z[i] == f.s[i];
      gs[i] = select(inside, G(i, i), w / f.s[i]);
      const mask_t<T> at_lo = !inside && z[i] == lo, at_hi = !inside && !(z[i] == lo);
      g.q.theta_c += select(at_lo, w / z[i] - G(i, i), T(0));
      g.q.theta_s += select(at_hi, G(i, i) - w / z[i], T(0));
    }
    for (int i = 0; i < D; ++i)
      for (int j = i + 1; j < D; ++j) {
        sym(i, j) = select(f.s[i] != f.s[j], (z[i] - z[j]) / (f.s[i] - f.s[j]),
                           select(z[i] == f.s[i], T(1), T(0)));
        anti(i, j) = (z[i] + z[j]) / (f.s[i] + f.s[j]);
      }
    gFs = blend(moved, isotropic_vjp(f, G, gs, sym, anti), gFn);
    return;
  }
  const LogReturn<T, D> r = log_return(m, f.s);
  const mask_t<T> changed = r.yield || r.tension;
  if (!any_lane(changed)) return;
  const Mat<T, D> G = singular_frame(f, gFn);
  // Yield: gê = gz z; ge = gê - gamma (gê - mean gê) - (n.gê) ((1 - gamma) n + beta 1).
  // Tension (z = 1: F' = U V^T): gs = 0, sym = 0.
  Vec<T, D> ge_hat;
  T mg = T(0), ng = T(0);
  for (int i = 0; i < D; ++i) {
    ge_hat[i] = G(i, i) * r.z[i];
    mg += ge_hat[i];
    ng += r.dev[i] * ge_hat[i];
  }
  mg /= T(D);
  ng /= r.norm;
  for (int i = 0; i < D; ++i) {
    const T ge = ge_hat[i] - r.gamma * (ge_hat[i] - mg) - ng * ((T(1) - r.gamma) * r.dev[i] / r.norm + r.beta);
    gs[i] = select(r.yield, ge / f.s[i], T(0));
  }
  if (m.id == kVonMises) {
    g.q.yield_stress += select(r.yield, ng / (T(2) * m.mu), T(0));
    g.mu -= select(r.yield, ng * m.q.yield_stress / (T(2) * m.mu * m.mu), T(0));
  } else {  // sand (kLogMap holds von Mises and sand only)
    const T galpha = -ng * r.c * r.tr, gc = -ng * r.alpha * r.tr;
    g.q.friction_angle += select(r.yield, galpha * r.dalpha, T(0));
    g.lam += select(r.yield, gc * T(D) / (T(2) * m.mu), T(0));
    g.mu -= select(r.yield, gc * T(D) * m.lam / (T(2) * m.mu * m.mu), T(0));
  }
  for (int i = 0; i < D; ++i)
    for (int j = i + 1; j < D; ++j) {
      sym(i, j) = select(r.yield, divided_exp(r.eh[i], r.eh[j]) * (T(1) - r.gamma) * divided_log(f.s[i], f.s[j]),
                         T(0));
      anti(i, j) = (r.z[i] + r.z[j]) / (f.s[i] + f.s[j]);  // 2 / (s_i + s_j) under tension
    }
  gFs = blend(changed, isotropic_vjp(f, G, gs, sym, anti), gFn);
}

}  // namespace torchmpm
