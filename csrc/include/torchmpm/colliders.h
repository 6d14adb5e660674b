// Rigid colliders on the grid (docs/physics.md, "Colliders"): signed
// distance and normal of each shape, the collider velocity, the projection of
// the velocity relative to the collider (the walls' friction_project), and its
// hand-derived VJP with respect to the node velocity and to the collider's pose
// (t, Q) and velocity (u, w). The contact set is piecewise constant: gradients
// flow through v_c and n only. Host and device; the reference is
// torchmpm/reference/colliders.py.
#pragma once

#include <cstdint>
#include <limits>

#include "boundary.h"
#include "linalg.h"

namespace torchmpm {

// The collider layout, one home for the kernels (torchmpm/colliders/ holds the
// Python side: each shape class names its kind and fields; loading the
// extension compares the two through torchmpm::collider_layout in ops.cpp).
//
// One collider's packed row: X(constant, field, offset, size). 2D uses the
// leading entries of t, u, w (w[0] is the 2D scalar); Q is 3x3 row-major;
// friction inf = sticky; then the shape's fields.
#define TORCHMPM_COLLIDER_ROW(X) \
  X(kKind, kind, 0, 1)           \
  X(kFriction, friction, 1, 1)   \
  X(kT, t, 2, 3)                 \
  X(kQ, Q, 5, 9)                 \
  X(kU, u, 14, 3)                \
  X(kW, w, 17, 3)                \
  X(kShape, shape, 20, 12)

// The collider kinds, in id order: X(enumerator, id, name).
#define TORCHMPM_COLLIDER_KINDS(X)         \
  X(kHalfSpace, 0, "half_space")           \
  X(kSphere, 1, "sphere")                  \
  X(kBox, 2, "box")                        \
  X(kCapsule, 3, "capsule")                \
  X(kHeightField, 4, "height_field")       \
  X(kSdfGrid, 5, "sdf_grid")

// Each kind's shape fields, as the kernels read them: X(kind, field, offset,
// size), the offset counted from the row's kShape. A field shorter in 2D is
// padded with zeros to its size:
//   half-space:   n0 (world unit normal)
//   sphere:       r
//   box:          h
//   capsule:      a, r
//   height field: origin, spacing, count (3D: axes 0, 2; samples
//                 [count0][count1] row-major), sample offset
//   SDF grid:     origin, spacing, count (samples [count0][count1][count2]
//                 row-major), sample offset
// Sample offsets index the step's flat sample buffer.
#define TORCHMPM_COLLIDER_FIELDS(X)          \
  X(kHalfSpace, normal, 0, 3)                \
  X(kSphere, radius, 0, 1)                   \
  X(kBox, half_extents, 0, 3)                \
  X(kCapsule, half_axis, 0, 3)               \
  X(kCapsule, radius, 3, 1)                  \
  X(kHeightField, origin, 0, 2)              \
  X(kHeightField, spacing, 2, 2)             \
  X(kHeightField, count, 4, 2)               \
  X(kHeightField, sample_offset, 6, 1)       \
  X(kSdfGrid, origin, 0, 3)                  \
  X(kSdfGrid, spacing, 3, 3)                 \
  X(kSdfGrid, count, 6, 3)                   \
  X(kSdfGrid, sample_offset, 9, 1)

#define TORCHMPM_COLLIDER_KIND_ENUM(e, id, name) e = id,
enum ColliderKind : int { TORCHMPM_COLLIDER_KINDS(TORCHMPM_COLLIDER_KIND_ENUM) };
#undef TORCHMPM_COLLIDER_KIND_ENUM

#define TORCHMPM_COLLIDER_KIND_COUNT(e, id, name) +1
constexpr int kColliderKindCount = 0 TORCHMPM_COLLIDER_KINDS(TORCHMPM_COLLIDER_KIND_COUNT);
#undef TORCHMPM_COLLIDER_KIND_COUNT

// Offsets of the row: ColliderLayout::kT etc. Gradients exist for the fields
// [kGradBegin, kGradEnd) (t, Q, u, w).
struct ColliderLayout {
#define TORCHMPM_COLLIDER_ROW_OFFSET(constant, field, offset, size) static constexpr int constant = offset;
  TORCHMPM_COLLIDER_ROW(TORCHMPM_COLLIDER_ROW_OFFSET)
#undef TORCHMPM_COLLIDER_ROW_OFFSET
  static constexpr int kShapeFields = 12;
  static constexpr int kStride = kShape + kShapeFields;
  static constexpr int kGradBegin = kT, kGradEnd = kShape;
};

// Offsets of the shape fields from the row's kShape: ShapeField::kCapsule_radius etc.
struct ShapeField {
#define TORCHMPM_SHAPE_FIELD_OFFSET(kind, field, offset, size) static constexpr int kind##_##field = offset;
  TORCHMPM_COLLIDER_FIELDS(TORCHMPM_SHAPE_FIELD_OFFSET)
#undef TORCHMPM_SHAPE_FIELD_OFFSET
};

namespace collider_layout_check {
struct Entry {
  int kind, offset, size;
};
#define TORCHMPM_ROW_ENTRY(constant, field, offset, size) Entry{0, offset, size},
constexpr Entry kRow[] = {TORCHMPM_COLLIDER_ROW(TORCHMPM_ROW_ENTRY)};
#undef TORCHMPM_ROW_ENTRY
#define TORCHMPM_FIELD_ENTRY(kind, field, offset, size) Entry{kind, offset, size},
constexpr Entry kFields[] = {TORCHMPM_COLLIDER_FIELDS(TORCHMPM_FIELD_ENTRY)};
#undef TORCHMPM_FIELD_ENTRY
#define TORCHMPM_KIND_ID(e, id, name) id,
constexpr int kIds[] = {TORCHMPM_COLLIDER_KINDS(TORCHMPM_KIND_ID)};
#undef TORCHMPM_KIND_ID

// The row's fields follow each other and end at kStride; each kind's fields
// follow each other from 0 within kShapeFields; kind ids are 0, 1, ... in order.
constexpr bool row_is_packed() {
  int next = 0;
  for (const Entry& e : kRow) {
    if (e.offset != next) return false;
    next = e.offset + e.size;
  }
  return next == ColliderLayout::kStride;
}
constexpr bool fields_are_packed() {
  int kind = -1, next = 0;
  for (const Entry& e : kFields) {
    if (e.kind != kind) {
      if (e.kind <= kind) return false;  // one run of fields per kind, in id order
      kind = e.kind;
      next = 0;
    }
    if (e.offset != next || e.offset + e.size > ColliderLayout::kShapeFields) return false;
    next = e.offset + e.size;
  }
  return true;
}
constexpr bool ids_are_dense() {
  for (int i = 0; i < kColliderKindCount; ++i)
    if (kIds[i] != i) return false;
  return true;
}
static_assert(row_is_packed(), "TORCHMPM_COLLIDER_ROW: fields must follow each other and end at kStride");
static_assert(fields_are_packed(), "TORCHMPM_COLLIDER_FIELDS: each kind's fields must follow each other from 0");
static_assert(ids_are_dense(), "TORCHMPM_COLLIDER_KINDS: ids must be 0, 1, ... in order");
}  // namespace collider_layout_check

// The colliders of a step: [batch][count][kStride] rows (batch 1: shared by
// every batch element) and the samples of the sampled shapes.
template <typename T>
struct ColliderSet {
  const T* params = nullptr;
  const T* data = nullptr;
  int count = 0;
  int64_t batch = 1;
  TMPM_HD const T* row(int64_t b, int k) const {
    return params + ((batch == 1 ? 0 : b) * count + k) * ColliderLayout::kStride;
  }
};

// One collider, decoded from its row.
template <typename T, int D>
struct Collider {
  ColliderKind kind;
  T friction;
  bool sticky;
  Vec<T, D> t, u;
  Mat<T, D> Q;
  T w[3];
  const T* shape;    // the row's shape fields
  const T* samples;  // height / SDF samples of a sampled shape
};

template <typename T, int D>
TMPM_HD Collider<T, D> load_collider(const T* row, const T* data) {
  using L = ColliderLayout;
  Collider<T, D> c;
  c.kind = static_cast<ColliderKind>(static_cast<int>(row[L::kKind]));
  const T f = row[L::kFriction];
  c.sticky = !(f - f == T(0));  // inf (the caller has refused NaN); no isinf on every device compiler
  c.friction = c.sticky ? T(0) : f;
  for (int i = 0; i < D; ++i) {
    c.t[i] = row[L::kT + i];
    c.u[i] = row[L::kU + i];
    for (int j = 0; j < D; ++j) c.Q(i, j) = row[L::kQ + 3 * i + j];
  }
  for (int i = 0; i < 3; ++i) c.w[i] = row[L::kW + i];
  c.shape = row + L::kShape;
  c.samples = nullptr;
  switch (c.kind) {
    case kHeightField:
      c.samples = data + static_cast<int64_t>(c.shape[ShapeField::kHeightField_sample_offset]);
      break;
    case kSdfGrid:
      c.samples = data + static_cast<int64_t>(c.shape[ShapeField::kSdfGrid_sample_offset]);
      break;
    case kHalfSpace:
    case kSphere:
    case kBox:
    case kCapsule:
      break;
  }
  return c;
}

// Cell i in [0, n-2] and fraction f of a coordinate on n samples at
// origin + i * spacing, clamped to the samples (constant beyond them); inside:
// whether it lies within them (where the clamp's derivative is 1).
template <typename T>
struct SampleCell {
  int i;
  T f;
  bool inside;
};

template <typename T>
TMPM_HD SampleCell<T> sample_cell(T coord, T origin, T spacing, int n) {
  const T s_raw = (coord - origin) / spacing;
  SampleCell<T> c;
  c.inside = s_raw >= T(0) && s_raw <= T(n - 1);
  const T s = s_raw < T(0) ? T(0) : (s_raw > T(n - 1) ? T(n - 1) : s_raw);
  int i = static_cast<int>(floor(s));
  c.i = i > n - 2 ? n - 2 : i;
  c.f = s - T(c.i);
  return c;
}

// Signed distance phi and an unnormalised local gradient g of a shape at frame
// coordinates y (every kind but the half-space). With J non-null, also
// J = dg/dy. Returns false where the shape has no contact (outside an SDF
// grid's samples).
template <typename T, int D>
TMPM_HD bool local_sdf(const Collider<T, D>& c, const Vec<T, D>& y, T& phi, Vec<T, D>& g, Mat<T, D>* J) {
  using F = ShapeField;
  const T* s = c.shape;
  if (J != nullptr) *J = Mat<T, D>::zero();
  switch (c.kind) {
    case kHalfSpace:  // a world normal, no frame: collider_contact handles it
      return false;
    case kSphere: {
      phi = sqrt(dot(y, y)) - s[F::kSphere_radius];
      g = y;
      if (J != nullptr) *J = Mat<T, D>::identity();
      return true;
    }
    case kBox: {
      // q = |y| - h; phi = |max(q, 0)| + min(max_d q_d, 0); normal along the
      // (lowest) axis of the largest q. Contact means every q <= 0, where that
      // normal is piecewise constant.
      T out2 = T(0), qmax = T(0);
      int k = 0;
      for (int d = 0; d < D; ++d) {
        const T q = fabs(y[d]) - s[F::kBox_half_extents + d];
        if (q > T(0)) out2 += q * q;
        if (d == 0 || q > qmax) {
          qmax = q;
          k = d;
        }
      }
      phi = sqrt(out2) + (qmax < T(0) ? qmax : T(0));
      g = Vec<T, D>::zero();
      g[k] = y[k] > T(0) ? T(1) : (y[k] < T(0) ? T(-1) : T(0));
      return true;
    }
    case kCapsule: {
      Vec<T, D> a;
      for (int d = 0; d < D; ++d) a[d] = s[F::kCapsule_half_axis + d];
      const T aa = dot(a, a);
      const T t_raw = dot(y, a) / aa;
      const T t = t_raw < T(-1) ? T(-1) : (t_raw > T(1) ? T(1) : t_raw);
      for (int d = 0; d < D; ++d) g[d] = y[d] - t * a[d];
      phi = sqrt(dot(g, g)) - s[F::kCapsule_radius];
      if (J != nullptr) {
        *J = Mat<T, D>::identity();
        if (t_raw >= T(-1) && t_raw <= T(1))
          for (int i = 0; i < D; ++i)
            for (int j = 0; j < D; ++j) (*J)(i, j) -= a[i] * a[j] / aa;
      }
      return true;
    }
    case kHeightField: {
      const T* H = c.samples;
      const T* origin = s + F::kHeightField_origin;
      const T* spacing = s + F::kHeightField_spacing;
      const T* count = s + F::kHeightField_count;
      if (D == 2) {
        const int n = static_cast<int>(count[0]);
        const SampleCell<T> ci = sample_cell(y[0], origin[0], spacing[0], n);
        const T h0 = H[ci.i], h1 = H[ci.i + 1];
        phi = y[1] - ((T(1) - ci.f) * h0 + ci.f * h1);
        g[0] = ci.inside ? -((h1 - h0) / spacing[0]) : T(0);
        g[1] = T(1);
        return true;
      }
      const int n0 = static_cast<int>(count[0]), n2 = static_cast<int>(count[1]);
      const SampleCell<T> ci = sample_cell(y[0], origin[0], spacing[0], n0);
      const SampleCell<T> cj = sample_cell(y[D - 1], origin[1], spacing[1], n2);
      const T* r0 = H + static_cast<int64_t>(ci.i) * n2 + cj.i;
      const T h00 = r0[0], h01 = r0[1], h10 = r0[n2], h11 = r0[n2 + 1];
      const T fi = ci.f, fj = cj.f;
      phi = y[1] - ((T(1) - fi) * ((T(1) - fj) * h00 + fj * h01) + fi * ((T(1) - fj) * h10 + fj * h11));
      g = Vec<T, D>::zero();
      g[0] = ci.inside ? -(((T(1) - fj) * (h10 - h00) + fj * (h11 - h01)) / spacing[0]) : T(0);
      g[1] = T(1);
      g[D - 1] = cj.inside ? -(((T(1) - fi) * (h01 - h00) + fi * (h11 - h10)) / spacing[1]) : T(0);
      if (J != nullptr && ci.inside && cj.inside) {
        const T mixed = -(((h11 - h01) - (h10 - h00)) / (spacing[0] * spacing[1]));
        (*J)(0, D - 1) = mixed;
        (*J)(D - 1, 0) = mixed;
      }
      return true;
    }
    case kSdfGrid: {
      const T* origin = s + F::kSdfGrid_origin;
      const T* spacing = s + F::kSdfGrid_spacing;
      const T* count = s + F::kSdfGrid_count;
      SampleCell<T> cell[D];
      int64_t stride[D];
      int64_t idx = 0;
      for (int d = D - 1; d >= 0; --d) {
        const int n = static_cast<int>(count[d]);
        cell[d] = sample_cell(y[d], origin[d], spacing[d], n);
        if (!cell[d].inside) return false;  // no contact outside the sampled box
        stride[d] = d == D - 1 ? 1 : stride[d + 1] * static_cast<int64_t>(count[d + 1]);
      }
      for (int d = 0; d < D; ++d) idx += cell[d].i * stride[d];
      // Corner c (bit d: the upper sample on axis d) has weight prod_d w_d(c).
      // The gradient and its Jacobian sum weighted differences of samples, so
      // that a cell of equal samples gives exactly zero (and the frame's axis 1
      // as the normal) instead of rounding noise.
      auto weight = [&](int corner, int skip_a, int skip_b) {
        T w = T(1);
        for (int d = 0; d < D; ++d)
          if (d != skip_a && d != skip_b) w *= (corner >> d) & 1 ? cell[d].f : T(1) - cell[d].f;
        return w;
      };
      auto sample = [&](int corner) {
        int64_t off = idx;
        for (int d = 0; d < D; ++d) off += (corner >> d) & 1 ? stride[d] : 0;
        return c.samples[off];
      };
      phi = T(0);
      for (int corner = 0; corner < (1 << D); ++corner) phi += weight(corner, -1, -1) * sample(corner);
      for (int k = 0; k < D; ++k) {
        T gk = T(0);
        for (int corner = 0; corner < (1 << D); ++corner) {
          if ((corner >> k) & 1) continue;
          gk += weight(corner, k, -1) * (sample(corner | (1 << k)) - sample(corner));
          if (J != nullptr)
            for (int l = 0; l < D; ++l) {
              if (l == k || ((corner >> l) & 1)) continue;
              const T mixed = (sample(corner | (1 << k) | (1 << l)) - sample(corner | (1 << l))) -
                              (sample(corner | (1 << k)) - sample(corner));
              (*J)(k, l) += weight(corner, k, l) * mixed / (spacing[k] * spacing[l]);
            }
        }
        g[k] = gk / spacing[k];
      }
      return true;
    }
  }
  return false;  // not reached: every kind returns above
}

// The position i * dx of grid node i.
template <typename T, int D>
TMPM_HD Vec<T, D> node_position(const int* node, T dx) {
  Vec<T, D> x;
  for (int d = 0; d < D; ++d) x[d] = T(node[d]) * dx;
  return x;
}

// v_c = u + w x r (2D: w (-r_y, r_x)).
template <typename T, int D>
TMPM_HD Vec<T, D> collider_velocity(const Collider<T, D>& c, const Vec<T, D>& r) {
  Vec<T, D> vc = c.u;
  if (D == 2) {
    vc[0] += -c.w[0] * r[1];
    vc[1] += c.w[0] * r[0];
  } else {
    vc[0] += c.w[1] * r[D - 1] - c.w[2] * r[1];
    vc[1] += c.w[2] * r[0] - c.w[0] * r[D - 1];
    vc[D - 1] += c.w[0] * r[1] - c.w[1] * r[0];
  }
  return vc;
}

// The contact geometry of a collider at a node x: whether the node is inside or
// on it (phi <= 0), and there the unit normal n = Q g / |Q g| and v_c. With
// the optional outputs, also what the VJP needs: r = x - t, the local gradient
// g (e_1 where it vanishes), |Q g| and J = dg/dy.
template <typename T, int D>
struct ContactTape {
  Vec<T, D> r, g;
  T m_norm;
  Mat<T, D> J;
};

template <typename T, int D>
TMPM_HD bool collider_contact(const Collider<T, D>& c, const Vec<T, D>& x, Vec<T, D>& n, Vec<T, D>& vc,
                              ContactTape<T, D>* tape = nullptr) {
  Vec<T, D> r;
  for (int d = 0; d < D; ++d) r[d] = x[d] - c.t[d];
  if (c.kind == kHalfSpace) {
    for (int d = 0; d < D; ++d) n[d] = c.shape[ShapeField::kHalfSpace_normal + d];
    if (dot(r, n) > T(0)) return false;
    if (tape != nullptr) tape->r = r;
  } else {
    const Vec<T, D> y = matvec_t(c.Q, r);
    T phi;
    Vec<T, D> g;
    if (!local_sdf(c, y, phi, g, tape != nullptr ? &tape->J : nullptr) || !(phi <= T(0))) return false;
    bool zero = true;
    for (int d = 0; d < D; ++d) zero = zero && g[d] == T(0);
    if (zero) {  // a sphere's centre, a capsule's axis: the frame's axis 1
      g = axis_normal<T, D>(1, 1);
      if (tape != nullptr) tape->J = Mat<T, D>::zero();
    }
    const Vec<T, D> m = matvec(c.Q, g);
    const T mn = sqrt(dot(m, m));
    for (int d = 0; d < D; ++d) n[d] = m[d] / mn;
    if (tape != nullptr) {
      tape->r = r;
      tape->g = g;
      tape->m_norm = mn;
    }
  }
  vc = collider_velocity(c, r);
  return true;
}

// A conservative world-space region outside which a collider has no contact:
// the box [lo, hi] (infinite on unbounded axes), and for unbounded shapes the
// half-space plane_n . x <= plane_o. Used to skip colliders cheaply (culling);
// never to decide a contact.
template <typename T, int D>
struct ColliderBounds {
  Vec<T, D> lo, hi, plane_n;
  T plane_o;
  bool has_plane;
};

template <typename T, int D>
TMPM_HD ColliderBounds<T, D> collider_bounds(const Collider<T, D>& c) {
  using F = ShapeField;
  ColliderBounds<T, D> bb;
  const T inf = std::numeric_limits<T>::infinity();
  const T* s = c.shape;
  bb.has_plane = false;
  bb.plane_o = T(0);
  Vec<T, D> half = Vec<T, D>::zero(), center = Vec<T, D>::zero();  // of a local box holding the shape
  bool bounded = true;
  switch (c.kind) {
    case kSphere:
      for (int d = 0; d < D; ++d) half[d] = s[F::kSphere_radius];
      break;
    case kBox:
      for (int d = 0; d < D; ++d) half[d] = s[F::kBox_half_extents + d];
      break;
    case kCapsule:
      for (int d = 0; d < D; ++d) half[d] = fabs(s[F::kCapsule_half_axis + d]) + s[F::kCapsule_radius];
      break;
    case kSdfGrid:
      for (int d = 0; d < D; ++d) {
        half[d] = T(0.5) * (s[F::kSdfGrid_count + d] - T(1)) * s[F::kSdfGrid_spacing + d];
        center[d] = s[F::kSdfGrid_origin + d] + half[d];
      }
      break;
    case kHalfSpace:
    case kHeightField:
      bounded = false;
      break;
  }
  if (bounded) {
    const Vec<T, D> wc = matvec(c.Q, center);
    for (int i = 0; i < D; ++i) {
      T e = T(0);
      for (int j = 0; j < D; ++j) e += fabs(c.Q(i, j)) * half[j];
      bb.lo[i] = c.t[i] + wc[i] - e;
      bb.hi[i] = c.t[i] + wc[i] + e;
    }
    return bb;
  }
  for (int d = 0; d < D; ++d) {
    bb.lo[d] = -inf;
    bb.hi[d] = inf;
  }
  bb.has_plane = true;
  if (c.kind == kHalfSpace) {
    for (int d = 0; d < D; ++d) bb.plane_n[d] = s[F::kHalfSpace_normal + d];
    bb.plane_o = dot(bb.plane_n, c.t);
  } else {  // height field: y_up = (Q e_1) . (x - t) <= max H
    const T* n = s + F::kHeightField_count;
    const int64_t count = static_cast<int64_t>(n[0]) * (D == 3 ? static_cast<int64_t>(n[1]) : 1);
    T hmax = c.samples[0];
    for (int64_t i = 1; i < count; ++i) hmax = c.samples[i] > hmax ? c.samples[i] : hmax;
    for (int d = 0; d < D; ++d) bb.plane_n[d] = c.Q(d, 1);
    bb.plane_o = dot(bb.plane_n, c.t) + hmax;
  }
  return bb;
}

// v <- v_c + project(v - v_c, n) at a node in contact.
template <typename T, int D>
TMPM_HD Vec<T, D> collider_project(const Collider<T, D>& c, const Vec<T, D>& n, const Vec<T, D>& vc,
                                   const Vec<T, D>& v) {
  Vec<T, D> rel;
  for (int d = 0; d < D; ++d) rel[d] = v[d] - vc[d];
  const Vec<T, D> p = friction_project(rel, n, c.friction, c.sticky);
  Vec<T, D> out;
  for (int d = 0; d < D; ++d) out[d] = vc[d] + p[d];
  return out;
}

// Cotangents of one collider's t, Q, u, w (2D: w[0]).
template <typename T, int D>
struct ColliderGrad {
  Vec<T, D> t, u;
  Mat<T, D> Q;
  T w[3];
  TMPM_HD static ColliderGrad zero() {
    ColliderGrad g;
    g.t = Vec<T, D>::zero();
    g.u = Vec<T, D>::zero();
    g.Q = Mat<T, D>::zero();
    g.w[0] = g.w[1] = g.w[2] = T(0);
    return g;
  }
};

// Adds one collider's ColliderGrad into its packed gradient row (fields
// [kGradBegin, kGradEnd) of a kStride row; 2D uses the leading entries).
template <typename Acc, typename T, int D>
TMPM_HD void add_collider_grad(Acc* row, const ColliderGrad<T, D>& g) {
  using L = ColliderLayout;
  for (int i = 0; i < D; ++i) {
    row[L::kT + i] += g.t[i];
    row[L::kU + i] += g.u[i];
    for (int j = 0; j < D; ++j) row[L::kQ + 3 * i + j] += g.Q(i, j);
  }
  for (int i = 0; i < (D == 2 ? 1 : 3); ++i) row[L::kW + i] += g.w[i];
}

// VJP of collider_project at a node x in contact, velocity v before the
// collider, cotangent gout of the velocity after it: returns dL/dv; with gp
// non-null, adds dL/d(t, Q, u, w) to it.
template <typename T, int D>
TMPM_HD Vec<T, D> collider_project_vjp(const Collider<T, D>& c, const Vec<T, D>& x, const Vec<T, D>& v,
                                       const Vec<T, D>& gout, ColliderGrad<T, D>* gp) {
  Vec<T, D> n = Vec<T, D>::zero(), vc = Vec<T, D>::zero();
  ContactTape<T, D> tape;
  collider_contact(c, x, n, vc, &tape);
  Vec<T, D> rel;
  for (int d = 0; d < D; ++d) rel[d] = v[d] - vc[d];
  Vec<T, D> g_n = Vec<T, D>::zero();
  const Vec<T, D> g_rel = friction_project_vjp(rel, n, c.friction, c.sticky, gout, gp != nullptr ? &g_n : nullptr);
  if (gp == nullptr) return g_rel;
  Vec<T, D> g_vc;
  for (int d = 0; d < D; ++d) g_vc[d] = gout[d] - g_rel[d];
  const Vec<T, D>& r = tape.r;
  // v_c = u + w x r, r = x - t.
  Vec<T, D> g_r;
  for (int d = 0; d < D; ++d) gp->u[d] += g_vc[d];
  if (D == 2) {
    gp->w[0] += r[0] * g_vc[1] - r[1] * g_vc[0];
    g_r[0] = c.w[0] * g_vc[1];
    g_r[1] = -c.w[0] * g_vc[0];
  } else {
    gp->w[0] += r[1] * g_vc[D - 1] - r[D - 1] * g_vc[1];
    gp->w[1] += r[D - 1] * g_vc[0] - r[0] * g_vc[D - 1];
    gp->w[2] += r[0] * g_vc[1] - r[1] * g_vc[0];
    // d(w x r)/dr^T g = g x w
    g_r[0] = g_vc[1] * c.w[2] - g_vc[D - 1] * c.w[1];
    g_r[1] = g_vc[D - 1] * c.w[0] - g_vc[0] * c.w[2];
    g_r[D - 1] = g_vc[0] * c.w[1] - g_vc[1] * c.w[0];
  }
  if (c.kind != kHalfSpace) {
    // n = m / |m|, m = Q g(y), y = Q^T r.
    const T gnn = dot(g_n, n);
    Vec<T, D> g_m;
    for (int d = 0; d < D; ++d) g_m[d] = (g_n[d] - gnn * n[d]) / tape.m_norm;
    const Vec<T, D> g_g = matvec_t(c.Q, g_m);
    const Vec<T, D> g_y = matvec_t(tape.J, g_g);
    const Vec<T, D> q_gy = matvec(c.Q, g_y);
    for (int i = 0; i < D; ++i) {
      for (int j = 0; j < D; ++j) gp->Q(i, j) += g_m[i] * tape.g[j] + r[i] * g_y[j];
      g_r[i] += q_gy[i];
    }
  }
  for (int d = 0; d < D; ++d) gp->t[d] -= g_r[d];
  return g_rel;
}

// The impulse a collider receives from the grid (docs/physics.md, "Free rigid
// bodies"): one row per collider of J (the linear impulse, [kJ, kJ + D)) and L
// (the angular impulse about the collider's t: [kL, kL + 3), 2D: the scalar
// at kL), and the mass of the nodes it touched (kMass; no gradient: a
// diagnostic for the mass-ratio warning). A node in contact gains
// dp = m (v' - v) from the projection; the collider receives J = -sum dp,
// L = -sum (x - t) x dp.
struct ImpulseLayout {
  static constexpr int kJ = 0, kL = 3, kMass = 6, kStride = 8;
};

// Adds one node's share -dp, -(r x dp) into a collider's impulse row.
template <typename Acc, typename T, int D>
TMPM_HD void add_collider_impulse(Acc* row, T m, const Vec<T, D>& r, const Vec<T, D>& v, const Vec<T, D>& v_new) {
  using I = ImpulseLayout;
  Vec<T, D> dp;
  for (int d = 0; d < D; ++d) {
    dp[d] = m * (v_new[d] - v[d]);
    row[I::kJ + d] -= dp[d];
  }
  if (D == 2) {
    row[I::kL] -= r[0] * dp[1] - r[1] * dp[0];
  } else {
    row[I::kL + 0] -= r[1] * dp[D - 1] - r[D - 1] * dp[1];
    row[I::kL + 1] -= r[D - 1] * dp[0] - r[0] * dp[D - 1];
    row[I::kL + 2] -= r[0] * dp[1] - r[1] * dp[0];
  }
  row[I::kMass] += m;
}

// VJP of add_collider_impulse for the impulse cotangent row gi (gJ, gL) of the
// collider: with a = gJ + gL x r (2D: gJ + gL (-r_y, r_x)) the node's share of
// gJ . J + gL . L is s = -m (v' - v) . a, so ds/dv' = -m a (returned through
// g_new, which is added to), ds/dv = m a (added to g_v), ds/dm = -(v' - v) . a
// (added to g_m) and ds/dt = dp x gL (2D: gL (dp_y, -dp_x); added to g_t, as
// r = x - t).
template <typename T, int D>
TMPM_HD void collider_impulse_vjp(const T* gi, T m, const Vec<T, D>& r, const Vec<T, D>& v, const Vec<T, D>& v_new,
                                  Vec<T, D>& g_new, Vec<T, D>& g_v, T& g_m, Vec<T, D>* g_t) {
  using I = ImpulseLayout;
  Vec<T, D> a, dp;
  for (int d = 0; d < D; ++d) {
    a[d] = gi[I::kJ + d];
    dp[d] = m * (v_new[d] - v[d]);
  }
  if (D == 2) {
    a[0] += -gi[I::kL] * r[1];
    a[1] += gi[I::kL] * r[0];
  } else {
    const T* gL = gi + I::kL;
    a[0] += gL[1] * r[D - 1] - gL[2] * r[1];
    a[1] += gL[2] * r[0] - gL[0] * r[D - 1];
    a[D - 1] += gL[0] * r[1] - gL[1] * r[0];
  }
  T dva = T(0);
  for (int d = 0; d < D; ++d) {
    g_new[d] -= m * a[d];
    g_v[d] += m * a[d];
    dva += (v_new[d] - v[d]) * a[d];
  }
  g_m -= dva;
  if (g_t == nullptr) return;
  if (D == 2) {
    (*g_t)[0] += gi[I::kL] * dp[1];
    (*g_t)[1] -= gi[I::kL] * dp[0];
  } else {
    const T* gL = gi + I::kL;
    (*g_t)[0] += dp[1] * gL[2] - dp[D - 1] * gL[1];
    (*g_t)[1] += dp[D - 1] * gL[0] - dp[0] * gL[2];
    (*g_t)[D - 1] += dp[0] * gL[1] - dp[1] * gL[0];
  }
}

// The colliders of a node for apply_colliders on the device: get(k) is
// collider k of batch element b, decoded from its packed row; get.near(k)
// whether it may touch the node (a CPU table culls by node rows; here: always).
template <typename T, int D>
struct ColliderLoader {
  ColliderSet<T> set;
  int64_t b;
  TMPM_HD Collider<T, D> operator()(int k) const { return load_collider<T, D>(set.row(b, k), set.data); }
  TMPM_HD bool near(int) const { return true; }
};

// The colliders of a node, in order: get(k) gives collider k (decoded once per
// step on the CPU, from the packed row on the device); colliders with
// !get.near(k) surely miss the node and are skipped.
template <typename T, int D, typename Get>
TMPM_HD Vec<T, D> apply_colliders(int count, Get&& get, const Vec<T, D>& x, const Vec<T, D>& v_in) {
  Vec<T, D> v = v_in;
  for (int k = 0; k < count; ++k) {
    if (!get.near(k)) continue;
    const auto& c = get(k);  // a reference on the CPU (decoded table), a value on the device
    Vec<T, D> n, vc;
    if (collider_contact(c, x, n, vc)) v = collider_project(c, n, vc, v);
  }
  return v;
}

// apply_colliders that also adds each contacting collider's impulse from this
// node (mass m) into impulse(k), an ImpulseLayout row. Same velocity, bitwise.
template <typename T, int D, typename Get, typename Rows>
TMPM_HD Vec<T, D> apply_colliders_impulse(int count, Get&& get, const Vec<T, D>& x, const Vec<T, D>& v_in, T m,
                                          Rows&& impulse) {
  Vec<T, D> v = v_in;
  for (int k = 0; k < count; ++k) {
    if (!get.near(k)) continue;
    const auto& c = get(k);
    Vec<T, D> n, vc;
    if (!collider_contact(c, x, n, vc)) continue;
    const Vec<T, D> v_new = collider_project(c, n, vc, v);
    Vec<T, D> r;
    for (int d = 0; d < D; ++d) r[d] = x[d] - c.t[d];
    add_collider_impulse(impulse(k), m, r, v, v_new);
    v = v_new;
  }
  return v;
}

// VJP of apply_colliders: returns dL/dv_in; with need_params, calls
// sink(k, grad) with the pose/velocity cotangent of every collider in contact.
template <typename T, int D, typename Get, typename Sink>
TMPM_HD Vec<T, D> apply_colliders_vjp(int count, Get&& get, const Vec<T, D>& x, const Vec<T, D>& v_in,
                                      const Vec<T, D>& g_out, bool need_params, Sink&& sink) {
  // The velocity before each contacting collider, for the first kCache of them;
  // a node inside more colliders recomputes them from v_in (O(count^2), rare).
  constexpr int kCache = 8;
  int hit[kCache];
  Vec<T, D> stage[kCache];
  int n_hit = 0;
  bool overflow = false;
  Vec<T, D> v = v_in;
  for (int k = 0; k < count; ++k) {
    if (!get.near(k)) continue;
    const auto& c = get(k);  // a reference on the CPU (decoded table), a value on the device
    Vec<T, D> n, vc;
    if (!collider_contact(c, x, n, vc)) continue;
    if (n_hit < kCache) {
      hit[n_hit] = k;
      stage[n_hit] = v;
      ++n_hit;
    } else {
      overflow = true;
    }
    v = collider_project(c, n, vc, v);
  }
  Vec<T, D> g = g_out;
  auto step_back = [&](int k, const Collider<T, D>& c, const Vec<T, D>& v_before) {
    ColliderGrad<T, D> gp = ColliderGrad<T, D>::zero();
    g = collider_project_vjp(c, x, v_before, g, need_params ? &gp : nullptr);
    if (need_params) sink(k, gp);
  };
  if (!overflow) {
    for (int h = n_hit - 1; h >= 0; --h) step_back(hit[h], get(hit[h]), stage[h]);
    return g;
  }
  for (int k = count - 1; k >= 0; --k) {
    if (!get.near(k)) continue;
    const auto& c = get(k);  // a reference on the CPU (decoded table), a value on the device
    Vec<T, D> n, vc;
    if (!collider_contact(c, x, n, vc)) continue;
    step_back(k, c, apply_colliders<T, D>(k, get, x, v_in));
  }
  return g;
}

// apply_colliders_vjp with the cotangents g_impulse ([count][ImpulseLayout::kStride],
// this batch element's) of the impulses the colliders receive from this node
// (mass m) as well: their VJP (collider_impulse_vjp) enters each collider's
// stage, their dL/dm is added into g_m and their dL/dt into the collider's
// cotangent. A separate function, so that apply_colliders_vjp (the step
// without free bodies) compiles and rounds exactly as it does alone.
template <typename T, int D, typename Get, typename Sink>
TMPM_HD Vec<T, D> apply_colliders_impulse_vjp(int count, Get&& get, const Vec<T, D>& x, const Vec<T, D>& v_in,
                                              const Vec<T, D>& g_out, bool need_params, Sink&& sink,
                                              const T* g_impulse, T m, T& g_m) {
  // The velocity before each contacting collider, for the first kCache of them;
  // a node inside more colliders recomputes them from v_in (O(count^2), rare).
  constexpr int kCache = 8;
  int hit[kCache];
  Vec<T, D> stage[kCache];
  int n_hit = 0;
  bool overflow = false;
  Vec<T, D> v = v_in;
  for (int k = 0; k < count; ++k) {
    if (!get.near(k)) continue;
    const auto& c = get(k);  // a reference on the CPU (decoded table), a value on the device
    Vec<T, D> n, vc;
    if (!collider_contact(c, x, n, vc)) continue;
    if (n_hit < kCache) {
      hit[n_hit] = k;
      stage[n_hit] = v;
      ++n_hit;
    } else {
      overflow = true;
    }
    v = collider_project(c, n, vc, v);
  }
  Vec<T, D> g = g_out;
  auto step_back = [&](int k, const Collider<T, D>& c, const Vec<T, D>& v_before) {
    ColliderGrad<T, D> gp = ColliderGrad<T, D>::zero();
    Vec<T, D> n = Vec<T, D>::zero(), vc = Vec<T, D>::zero(), r;
    collider_contact(c, x, n, vc);  // in contact: the forward loop found it so
    const Vec<T, D> v_after = collider_project(c, n, vc, v_before);
    for (int d = 0; d < D; ++d) r[d] = x[d] - c.t[d];
    Vec<T, D> g_before = Vec<T, D>::zero();
    collider_impulse_vjp(g_impulse + k * ImpulseLayout::kStride, m, r, v_before, v_after, g, g_before, g_m,
                         need_params ? &gp.t : nullptr);
    g = collider_project_vjp(c, x, v_before, g, need_params ? &gp : nullptr);
    for (int d = 0; d < D; ++d) g[d] += g_before[d];
    if (need_params) sink(k, gp);
  };
  if (!overflow) {
    for (int h = n_hit - 1; h >= 0; --h) step_back(hit[h], get(hit[h]), stage[h]);
    return g;
  }
  for (int k = count - 1; k >= 0; --k) {
    if (!get.near(k)) continue;
    const auto& c = get(k);  // a reference on the CPU (decoded table), a value on the device
    Vec<T, D> n, vc;
    if (!collider_contact(c, x, n, vc)) continue;
    step_back(k, c, apply_colliders<T, D>(k, get, x, v_in));
  }
  return g;
}

}  // namespace torchmpm
