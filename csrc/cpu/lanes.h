// SIMD lanes for the CPU kernels: one value per particle of a batch, so the
// shared per-particle math of csrc/include (written over a value type V) runs
// on kLanes<T> particles at once. Arithmetic is element-wise; there is no
// cross-lane operation, so a particle's result does not depend on which batch
// or lane it lands in.
#pragma once

#include <cmath>
#include <cstdint>
#include <type_traits>

#include "torchmpm/linalg.h"
#include "torchmpm/select.h"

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
  Lanes& operator/=(const Lanes& b) {
    v /= b.v;
    return *this;
  }
};

// The per-lane result of a comparison: all bits set where it holds. The shared
// iterative math (svd.h, polar.h) combines masks with &&, || and ! and picks
// values with select, as the scalar code does with bool.
template <typename T, int L>
struct LaneMask {
  typedef typename std::conditional<sizeof(T) == 8, int64_t, int32_t>::type int_t;
  typedef int_t vec_t __attribute__((vector_size(sizeof(T) * L)));
  vec_t v;
  static LaneMask of(vec_t x) {
    LaneMask r;
    r.v = x;
    return r;
  }
  LaneMask() = default;
  LaneMask(bool b) : v(vec_t{} + (b ? int_t(-1) : int_t(0))) {}  // NOLINT: a scalar bool broadcasts
  friend LaneMask operator&&(const LaneMask& a, const LaneMask& b) { return of(a.v & b.v); }
  friend LaneMask operator||(const LaneMask& a, const LaneMask& b) { return of(a.v | b.v); }
  friend LaneMask operator!(const LaneMask& a) { return of(~a.v); }
};

#define TORCHMPM_LANE_COMPARE(op)                                                          \
  template <typename T, int L>                                                             \
  inline LaneMask<T, L> operator op(const Lanes<T, L>& a, const Lanes<T, L>& b) {          \
    return LaneMask<T, L>::of(a.v op b.v);                                                 \
  }                                                                                        \
  template <typename T, int L>                                                             \
  inline LaneMask<T, L> operator op(const Lanes<T, L>& a, T b) { return a op Lanes<T, L>(b); } \
  template <typename T, int L>                                                             \
  inline LaneMask<T, L> operator op(T a, const Lanes<T, L>& b) { return Lanes<T, L>(a) op b; }
TORCHMPM_LANE_COMPARE(<)
TORCHMPM_LANE_COMPARE(>)
TORCHMPM_LANE_COMPARE(<=)
TORCHMPM_LANE_COMPARE(>=)
TORCHMPM_LANE_COMPARE(==)
TORCHMPM_LANE_COMPARE(!=)
#undef TORCHMPM_LANE_COMPARE

// Per lane: a where m holds, else b (a blend; exact).
template <typename T, int L>
inline Lanes<T, L> select(const LaneMask<T, L>& m, const Lanes<T, L>& a, const Lanes<T, L>& b) {
  return Lanes<T, L>::of(m.v ? a.v : b.v);
}
template <typename T, int L>
inline LaneMask<T, L> select(const LaneMask<T, L>& m, const LaneMask<T, L>& a, const LaneMask<T, L>& b) {
  return LaneMask<T, L>::of((m.v & a.v) | (~m.v & b.v));
}

template <typename T, int L>
inline bool any_lane(const LaneMask<T, L>& m) {
  typename LaneMask<T, L>::int_t acc = 0;
  for (int l = 0; l < L; ++l) acc |= m.v[l];
  return acc != 0;
}

// |x| by clearing the sign bit: bitwise std::fabs.
template <typename T, int L>
inline Lanes<T, L> fabs(const Lanes<T, L>& x) {
  using M = LaneMask<T, L>;
  const typename M::vec_t bits = __builtin_bit_cast(typename M::vec_t, x.v);
  const typename M::vec_t mag = bits & ~(typename M::vec_t{} + (typename M::int_t(1) << (8 * sizeof(T) - 1)));
  return Lanes<T, L>::of(__builtin_bit_cast(typename Lanes<T, L>::vec_t, mag));
}

}  // namespace cpu

template <typename T, int L>
struct ScalarOf<cpu::Lanes<T, L>> {
  using type = T;
};

namespace cpu {

// Element-wise log, found by argument-dependent lookup from the shared material
// code (neo-Hookean's log J). Lane by lane through std::log, so each lane
// rounds exactly like the scalar code.
template <typename T, int L>
inline Lanes<T, L> log(const Lanes<T, L>& x) {
  Lanes<T, L> r;
  for (int l = 0; l < L; ++l) r.set(l, std::log(x[l]));
  return r;
}

// The other element-wise functions the shared material code calls (the return
// maps and Hencky stress), lane by lane through the scalar library for the
// same reason.
#define TORCHMPM_LANE_FUNCTION(fn)                  \
  template <typename T, int L>                      \
  inline Lanes<T, L> fn(const Lanes<T, L>& x) {     \
    Lanes<T, L> r;                                  \
    for (int l = 0; l < L; ++l) r.set(l, std::fn(x[l])); \
    return r;                                       \
  }
TORCHMPM_LANE_FUNCTION(exp)
TORCHMPM_LANE_FUNCTION(expm1)
TORCHMPM_LANE_FUNCTION(log1p)
TORCHMPM_LANE_FUNCTION(cbrt)
TORCHMPM_LANE_FUNCTION(sin)
TORCHMPM_LANE_FUNCTION(cos)
#undef TORCHMPM_LANE_FUNCTION

// Element-wise square root, found by argument-dependent lookup from the shared
// code (the 2D polar rotation). IEEE sqrt rounds correctly, so each lane is
// bitwise the scalar std::sqrt.
template <typename T, int L>
inline Lanes<T, L> sqrt(const Lanes<T, L>& x) {
  using V = Lanes<T, L>;
#if defined(__AVX512F__)
  if constexpr (sizeof(T) == 4 && L == 16) {
    return V::of(reinterpret_cast<typename V::vec_t>(_mm512_sqrt_ps(reinterpret_cast<__m512>(x.v))));
  } else if constexpr (sizeof(T) == 8 && L == 8) {
    return V::of(reinterpret_cast<typename V::vec_t>(_mm512_sqrt_pd(reinterpret_cast<__m512d>(x.v))));
  }
#endif
#if defined(__AVX2__)
  if constexpr (sizeof(T) == 4 && L == 8) {
    return V::of(reinterpret_cast<typename V::vec_t>(_mm256_sqrt_ps(reinterpret_cast<__m256>(x.v))));
  } else if constexpr (sizeof(T) == 8 && L == 4) {
    return V::of(reinterpret_cast<typename V::vec_t>(_mm256_sqrt_pd(reinterpret_cast<__m256d>(x.v))));
  }
#endif
  V r;
  for (int l = 0; l < L; ++l) r.set(l, std::sqrt(x[l]));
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

// Lanes are gathered from scalar loads unless the build defines
// TORCHMPM_HW_GATHER=1. Hardware gathers are microcoded and slower than scalar
// loads on AMD cores before Zen 5, and Intel's Gather Data Sampling microcode
// mitigation (2023) slows them on most Intel cores since; GCC's generic tuning
// stopped emitting them for the same reasons. On an AMD EPYC Zen 1 VM they made
// the walker's step about 1.5x slower (measured when they were replaced: the
// git history of benchmarks/RESULTS.md).
#ifndef TORCHMPM_HW_GATHER
#define TORCHMPM_HW_GATHER 0
#endif

// r[l] = base[idx[l]].
template <typename T, int L>
inline Lanes<T, L> gather(const T* base, const LaneIndex<L>& idx) {
  using V = Lanes<T, L>;
#if TORCHMPM_HW_GATHER && defined(__AVX512F__)
  if constexpr (sizeof(T) == 4 && L == 16) {
    return V::of(reinterpret_cast<typename V::vec_t>(
        _mm512_i32gather_ps(reinterpret_cast<__m512i>(idx.v), base, 4)));
  } else if constexpr (sizeof(T) == 8 && L == 8) {
    return V::of(reinterpret_cast<typename V::vec_t>(
        _mm512_i32gather_pd(reinterpret_cast<__m256i>(idx.v), base, 8)));
  }
#endif
#if TORCHMPM_HW_GATHER && defined(__AVX2__)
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

#if defined(__AVX2__) && !defined(__AVX512F__)
// 2D records on AVX2 lanes: each particle's 2 or 4 values are one load, and
// the lanes a transpose of the loaded rows (fewer instructions than one load
// per value; the same bits).
inline void load_rows_transposed(Vec<Lanes<float, 8>, 2>& r, const float* src, const LaneIndex<8>& idx) {
  // 64-bit loads through __m128i / __m64, which may alias the floats.
  auto pair = [&](int l0, int l1) {
    const __m128 lo = _mm_castsi128_ps(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(src + 2 * int64_t(idx.v[l0]))));
    return _mm_loadh_pi(lo, reinterpret_cast<const __m64*>(src + 2 * int64_t(idx.v[l1])));
  };
  // q0 = x0 y0 x1 y1 | x4 y4 x5 y5, q1 = x2 y2 x3 y3 | x6 y6 x7 y7
  const __m256 q0 = _mm256_insertf128_ps(_mm256_castps128_ps256(pair(0, 1)), pair(4, 5), 1);
  const __m256 q1 = _mm256_insertf128_ps(_mm256_castps128_ps256(pair(2, 3)), pair(6, 7), 1);
  r[0] = Lanes<float, 8>::of(reinterpret_cast<Lanes<float, 8>::vec_t>(_mm256_shuffle_ps(q0, q1, 0x88)));
  r[1] = Lanes<float, 8>::of(reinterpret_cast<Lanes<float, 8>::vec_t>(_mm256_shuffle_ps(q0, q1, 0xDD)));
}
inline void load_rows_transposed(Mat<Lanes<float, 8>, 2>& r, const float* src, const LaneIndex<8>& idx) {
  auto row = [&](int l) { return _mm_loadu_ps(src + 4 * int64_t(idx.v[l])); };
  auto two = [&](int l0, int l1) { return _mm256_insertf128_ps(_mm256_castps128_ps256(row(l0)), row(l1), 1); };
  const __m256 t0 = two(0, 4), t1 = two(1, 5), t2 = two(2, 6), t3 = two(3, 7);
  const __m256 u0 = _mm256_unpacklo_ps(t0, t1), u1 = _mm256_unpackhi_ps(t0, t1);  // a0 a1 b0 b1, c0 c1 d0 d1
  const __m256 u2 = _mm256_unpacklo_ps(t2, t3), u3 = _mm256_unpackhi_ps(t2, t3);  // a2 a3 b2 b3, c2 c3 d2 d3
  auto of = [](__m256 x) { return Lanes<float, 8>::of(reinterpret_cast<Lanes<float, 8>::vec_t>(x)); };
  r(0, 0) = of(_mm256_shuffle_ps(u0, u2, 0x44));
  r(0, 1) = of(_mm256_shuffle_ps(u0, u2, 0xEE));
  r(1, 0) = of(_mm256_shuffle_ps(u1, u3, 0x44));
  r(1, 1) = of(_mm256_shuffle_ps(u1, u3, 0xEE));
}
inline void load_rows_transposed(Vec<Lanes<double, 4>, 2>& r, const double* src, const LaneIndex<4>& idx) {
  auto row = [&](int l) { return _mm_loadu_pd(src + 2 * int64_t(idx.v[l])); };
  const __m256d t0 = _mm256_insertf128_pd(_mm256_castpd128_pd256(row(0)), row(2), 1);  // x0 y0 | x2 y2
  const __m256d t1 = _mm256_insertf128_pd(_mm256_castpd128_pd256(row(1)), row(3), 1);  // x1 y1 | x3 y3
  r[0] = Lanes<double, 4>::of(reinterpret_cast<Lanes<double, 4>::vec_t>(_mm256_unpacklo_pd(t0, t1)));
  r[1] = Lanes<double, 4>::of(reinterpret_cast<Lanes<double, 4>::vec_t>(_mm256_unpackhi_pd(t0, t1)));
}
inline void load_rows_transposed(Mat<Lanes<double, 4>, 2>& r, const double* src, const LaneIndex<4>& idx) {
  auto row = [&](int l) { return _mm256_loadu_pd(src + 4 * int64_t(idx.v[l])); };
  const __m256d r0 = row(0), r1 = row(1), r2 = row(2), r3 = row(3);
  const __m256d t0 = _mm256_unpacklo_pd(r0, r1), t1 = _mm256_unpackhi_pd(r0, r1);  // a0 a1 c0 c1, b0 b1 d0 d1
  const __m256d t2 = _mm256_unpacklo_pd(r2, r3), t3 = _mm256_unpackhi_pd(r2, r3);  // a2 a3 c2 c3, b2 b3 d2 d3
  auto of = [](__m256d x) { return Lanes<double, 4>::of(reinterpret_cast<Lanes<double, 4>::vec_t>(x)); };
  r(0, 0) = of(_mm256_permute2f128_pd(t0, t2, 0x20));
  r(0, 1) = of(_mm256_permute2f128_pd(t1, t3, 0x20));
  r(1, 0) = of(_mm256_permute2f128_pd(t0, t2, 0x31));
  r(1, 1) = of(_mm256_permute2f128_pd(t1, t3, 0x31));
}
#endif

// Whether every lane holds the same index (a lane batch whose particles share one
// stencil base: a lattice of 2^D particles per cell, as robots and the benchmark
// bodies start).
template <int L>
inline bool all_lanes_equal(const LaneIndex<L>& a) {
  bool same = true;
  for (int l = 1; l < L; ++l) same &= a.v[l] == a.v[0];
  return same;
}

// Records of W values at per-lane element offsets (grid nodes: W = 4 in the
// forward, 8 in the backward), transposed into lanes: out[c][l] = base[off[l] + c].
// On AVX2 each lane's record is one or two vector loads and the lanes come from
// an in-register transpose, where a gather per value would take W scalar loads
// and inserts per lane (the same bits either way).
template <int W, typename T, int L>
inline void load_records(const T* base, const LaneIndex<L>& off, Lanes<T, L> (&out)[W]) {
  using V = Lanes<T, L>;
#if defined(__AVX2__) && !defined(__AVX512F__)
  [[maybe_unused]] auto of_ps = [](__m256 x) { return Lanes<float, 8>::of(reinterpret_cast<Lanes<float, 8>::vec_t>(x)); };
  [[maybe_unused]] auto of_pd = [](__m256d x) { return Lanes<double, 4>::of(reinterpret_cast<Lanes<double, 4>::vec_t>(x)); };
  if constexpr (sizeof(T) == 4 && L == 8 && W == 8) {
    __m256 r[8];
    for (int l = 0; l < 8; ++l) r[l] = _mm256_loadu_ps(reinterpret_cast<const float*>(base) + off.v[l]);
    const __m256 t0 = _mm256_unpacklo_ps(r[0], r[1]), t1 = _mm256_unpackhi_ps(r[0], r[1]);
    const __m256 t2 = _mm256_unpacklo_ps(r[2], r[3]), t3 = _mm256_unpackhi_ps(r[2], r[3]);
    const __m256 t4 = _mm256_unpacklo_ps(r[4], r[5]), t5 = _mm256_unpackhi_ps(r[4], r[5]);
    const __m256 t6 = _mm256_unpacklo_ps(r[6], r[7]), t7 = _mm256_unpackhi_ps(r[6], r[7]);
    // s_c: value c (low halves) and c + 4 (high halves) of lanes 0-3, then of lanes 4-7.
    const __m256 s0 = _mm256_shuffle_ps(t0, t2, 0x44), s1 = _mm256_shuffle_ps(t0, t2, 0xEE);
    const __m256 s2 = _mm256_shuffle_ps(t1, t3, 0x44), s3 = _mm256_shuffle_ps(t1, t3, 0xEE);
    const __m256 s4 = _mm256_shuffle_ps(t4, t6, 0x44), s5 = _mm256_shuffle_ps(t4, t6, 0xEE);
    const __m256 s6 = _mm256_shuffle_ps(t5, t7, 0x44), s7 = _mm256_shuffle_ps(t5, t7, 0xEE);
    out[0] = of_ps(_mm256_permute2f128_ps(s0, s4, 0x20));
    out[1] = of_ps(_mm256_permute2f128_ps(s1, s5, 0x20));
    out[2] = of_ps(_mm256_permute2f128_ps(s2, s6, 0x20));
    out[3] = of_ps(_mm256_permute2f128_ps(s3, s7, 0x20));
    out[4] = of_ps(_mm256_permute2f128_ps(s0, s4, 0x31));
    out[5] = of_ps(_mm256_permute2f128_ps(s1, s5, 0x31));
    out[6] = of_ps(_mm256_permute2f128_ps(s2, s6, 0x31));
    out[7] = of_ps(_mm256_permute2f128_ps(s3, s7, 0x31));
    return;
  } else if constexpr (sizeof(T) == 4 && L == 8 && W == 4) {
    auto row = [&](int l) { return _mm_loadu_ps(reinterpret_cast<const float*>(base) + off.v[l]); };
    auto two = [&](int l0, int l1) { return _mm256_insertf128_ps(_mm256_castps128_ps256(row(l0)), row(l1), 1); };
    const __m256 t0 = two(0, 4), t1 = two(1, 5), t2 = two(2, 6), t3 = two(3, 7);
    const __m256 u0 = _mm256_unpacklo_ps(t0, t1), u1 = _mm256_unpackhi_ps(t0, t1);
    const __m256 u2 = _mm256_unpacklo_ps(t2, t3), u3 = _mm256_unpackhi_ps(t2, t3);
    out[0] = of_ps(_mm256_shuffle_ps(u0, u2, 0x44));
    out[1] = of_ps(_mm256_shuffle_ps(u0, u2, 0xEE));
    out[2] = of_ps(_mm256_shuffle_ps(u1, u3, 0x44));
    out[3] = of_ps(_mm256_shuffle_ps(u1, u3, 0xEE));
    return;
  } else if constexpr (sizeof(T) == 8 && L == 4 && (W == 4 || W == 8)) {
    for (int h = 0; h < W; h += 4) {  // each half of a record: a 4 x 4 transpose
      auto row = [&](int l) { return _mm256_loadu_pd(reinterpret_cast<const double*>(base) + off.v[l] + h); };
      const __m256d r0 = row(0), r1 = row(1), r2 = row(2), r3 = row(3);
      const __m256d t0 = _mm256_unpacklo_pd(r0, r1), t1 = _mm256_unpackhi_pd(r0, r1);
      const __m256d t2 = _mm256_unpacklo_pd(r2, r3), t3 = _mm256_unpackhi_pd(r2, r3);
      out[h + 0] = of_pd(_mm256_permute2f128_pd(t0, t2, 0x20));
      out[h + 1] = of_pd(_mm256_permute2f128_pd(t1, t3, 0x20));
      out[h + 2] = of_pd(_mm256_permute2f128_pd(t0, t2, 0x31));
      out[h + 3] = of_pd(_mm256_permute2f128_pd(t1, t3, 0x31));
    }
    return;
  }
#endif
  for (int c = 0; c < W; ++c) out[c] = gather(base + c, off);
}

// Lane l reads particle idx[l] of an array of D (or D*D) values per particle.
template <typename T, int L, int D>
inline void gather_lanes(Vec<Lanes<T, L>, D>& r, const T* src, const LaneIndex<L>& idx) {
#if defined(__AVX2__) && !defined(__AVX512F__)
  if constexpr (D == 2 && L * sizeof(T) == 32) return load_rows_transposed(r, src, idx);
#endif
  const LaneIndex<L> o = idx * D;
  for (int a = 0; a < D; ++a) r[a] = gather(src + a, o);
}
template <typename T, int L, int D>
inline void gather_lanes(Mat<Lanes<T, L>, D>& r, const T* src, const LaneIndex<L>& idx) {
#if defined(__AVX2__) && !defined(__AVX512F__)
  if constexpr (D == 2 && L * sizeof(T) == 32) return load_rows_transposed(r, src, idx);
#endif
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
