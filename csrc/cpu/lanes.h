// SIMD lanes for the CPU kernels: one value per particle of a batch, so the
// shared per-particle math of csrc/include (written over a value type V) runs
// on kLanes<T> particles at once. Arithmetic is element-wise; there is no
// cross-lane operation, so a particle's result does not depend on which batch
// or lane it lands in.
#pragma once

#include <cmath>
#include <cstdint>

#include "torchmpm/linalg.h"

#if defined(__AVX2__) || defined(__AVX512F__)
#include <immintrin.h>
#endif

namespace torchmpm {
namespace cpu {

// Lanes per batch: one 512-bit register where AVX-512 is on, else 256 bits.
#if defined(__AVX512F__)
constexpr int kVectorBytes = 64;
#else
constexpr int kVectorBytes = 32;
#endif
template <typename T>
constexpr int kLanes = kVectorBytes / static_cast<int>(sizeof(T));

template <typename T, int L>
struct Lanes {
  typedef T vec_t __attribute__((vector_size(sizeof(T) * L)));
  vec_t v;

  Lanes() = default;
  Lanes(T s) : v(vec_t{} + s) {}  // NOLINT: broadcast, so scalar constants mix in
  static Lanes of(vec_t x) {
    Lanes r;
    r.v = x;
    return r;
  }
  T operator[](int l) const { return v[l]; }
  void set(int l, T x) { v[l] = x; }

  friend Lanes operator+(const Lanes& a, const Lanes& b) { return of(a.v + b.v); }
  friend Lanes operator-(const Lanes& a, const Lanes& b) { return of(a.v - b.v); }
  friend Lanes operator*(const Lanes& a, const Lanes& b) { return of(a.v * b.v); }
  friend Lanes operator/(const Lanes& a, const Lanes& b) { return of(a.v / b.v); }
  friend Lanes operator-(const Lanes& a) { return of(-a.v); }
  Lanes& operator+=(const Lanes& b) {
    v += b.v;
    return *this;
  }
  Lanes& operator-=(const Lanes& b) {
    v -= b.v;
    return *this;
  }
  Lanes& operator*=(const Lanes& b) {
    v *= b.v;
    return *this;
  }
};

// Element-wise log, found by argument-dependent lookup from the shared material
// code (neo-Hookean's log J). Lane by lane through std::log, so each lane
// rounds exactly like the scalar code.
template <typename T, int L>
inline Lanes<T, L> log(const Lanes<T, L>& x) {
  Lanes<T, L> r;
  for (int l = 0; l < L; ++l) r.set(l, std::log(x[l]));
  return r;
}

// Per-lane int32 element offsets (into a particle array, or into one batch
// element's grid).
template <int L>
struct LaneIndex {
  typedef int32_t vec_t __attribute__((vector_size(4 * L)));
  vec_t v;
  static LaneIndex of(vec_t x) {
    LaneIndex r;
    r.v = x;
    return r;
  }
  friend LaneIndex operator+(const LaneIndex& a, int32_t s) { return of(a.v + s); }
  friend LaneIndex operator*(const LaneIndex& a, int32_t s) { return of(a.v * s); }
  friend LaneIndex operator+(const LaneIndex& a, const LaneIndex& b) { return of(a.v + b.v); }
};

// Truncation toward zero (floor for the non-negative values it is used on).
template <typename T, int L>
inline LaneIndex<L> truncate_to_index(const Lanes<T, L>& x) {
  return LaneIndex<L>::of(__builtin_convertvector(x.v, typename LaneIndex<L>::vec_t));
}

template <typename T, int L>
inline Lanes<T, L> index_to_lanes(const LaneIndex<L>& i) {
  return Lanes<T, L>::of(__builtin_convertvector(i.v, typename Lanes<T, L>::vec_t));
}

// r[l] = base[idx[l]].
template <typename T, int L>
inline Lanes<T, L> gather(const T* base, const LaneIndex<L>& idx) {
  using V = Lanes<T, L>;
#if defined(__AVX512F__)
  if constexpr (sizeof(T) == 4 && L == 16) {
    return V::of(reinterpret_cast<typename V::vec_t>(
        _mm512_i32gather_ps(reinterpret_cast<__m512i>(idx.v), base, 4)));
  } else if constexpr (sizeof(T) == 8 && L == 8) {
    return V::of(reinterpret_cast<typename V::vec_t>(
        _mm512_i32gather_pd(reinterpret_cast<__m256i>(idx.v), base, 8)));
  }
#endif
#if defined(__AVX2__)
  if constexpr (sizeof(T) == 4 && L == 8) {
    return V::of(reinterpret_cast<typename V::vec_t>(
        _mm256_i32gather_ps(reinterpret_cast<const float*>(base), reinterpret_cast<__m256i>(idx.v), 4)));
  } else if constexpr (sizeof(T) == 8 && L == 4) {
    return V::of(reinterpret_cast<typename V::vec_t>(
        _mm256_i32gather_pd(reinterpret_cast<const double*>(base), reinterpret_cast<__m128i>(idx.v), 8)));
  }
#endif
  V r;
  for (int l = 0; l < L; ++l) r.set(l, base[idx.v[l]]);
  return r;
}

// base[idx[l]] = x[l]. Lanes with equal indices must hold equal values (the
// padding lanes of a batch repeat its last particle), so their order is moot.
template <typename T, int L>
inline void scatter(T* base, const LaneIndex<L>& idx, const Lanes<T, L>& x) {
#if defined(__AVX512F__)
  if constexpr (sizeof(T) == 4 && L == 16) {
    _mm512_i32scatter_ps(base, reinterpret_cast<__m512i>(idx.v), reinterpret_cast<__m512>(x.v), 4);
    return;
  } else if constexpr (sizeof(T) == 8 && L == 8) {
    _mm512_i32scatter_pd(base, reinterpret_cast<__m256i>(idx.v), reinterpret_cast<__m512d>(x.v), 8);
    return;
  }
#endif
  for (int l = 0; l < L; ++l) base[idx.v[l]] = x[l];
}

// fx and weights of a batch's stencils, one lane per particle: what the shared
// stencil loops read of a Stencil.
template <typename V, int D>
struct LaneStencil {
  V fx[D];
  V w[3][D];
};

// Lane l of a lane vector or matrix from D or D*D scalars, and back.
template <typename V, int D, typename T>
inline void set_lane(Vec<V, D>& r, int l, const T* src) {
  for (int a = 0; a < D; ++a) r[a].set(l, src[a]);
}
template <typename V, int D, typename T>
inline void set_lane(Mat<V, D>& r, int l, const T* src) {
  for (int a = 0; a < D; ++a)
    for (int b = 0; b < D; ++b) r(a, b).set(l, src[a * D + b]);
}
template <typename V, int D, typename T>
inline void get_lane(const Vec<V, D>& r, int l, T* dst) {
  for (int a = 0; a < D; ++a) dst[a] = r[a][l];
}
template <typename V, int D, typename T>
inline void get_lane(const Mat<V, D>& r, int l, T* dst) {
  for (int a = 0; a < D; ++a)
    for (int b = 0; b < D; ++b) dst[a * D + b] = r(a, b)[l];
}

// Lane l reads particle idx[l] of an array of D (or D*D) values per particle.
template <typename T, int L, int D>
inline void gather_lanes(Vec<Lanes<T, L>, D>& r, const T* src, const LaneIndex<L>& idx) {
  const LaneIndex<L> o = idx * D;
  for (int a = 0; a < D; ++a) r[a] = gather(src + a, o);
}
template <typename T, int L, int D>
inline void gather_lanes(Mat<Lanes<T, L>, D>& r, const T* src, const LaneIndex<L>& idx) {
  const LaneIndex<L> o = idx * (D * D);
  for (int a = 0; a < D; ++a)
    for (int b = 0; b < D; ++b) r(a, b) = gather(src + a * D + b, o);
}
template <typename T, int L, int D>
inline void scatter_lanes(T* dst, const LaneIndex<L>& idx, const Vec<Lanes<T, L>, D>& r) {
  const LaneIndex<L> o = idx * D;
  for (int a = 0; a < D; ++a) scatter(dst + a, o, r[a]);
}
template <typename T, int L, int D>
inline void scatter_lanes(T* dst, const LaneIndex<L>& idx, const Mat<Lanes<T, L>, D>& r) {
  const LaneIndex<L> o = idx * (D * D);
  for (int a = 0; a < D; ++a)
    for (int b = 0; b < D; ++b) scatter(dst + a * D + b, o, r(a, b));
}

}  // namespace cpu
}  // namespace torchmpm
