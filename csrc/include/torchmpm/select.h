// Branch-free control for the shared per-particle math, written over a value
// type V that is either a scalar (float, double: CUDA, the CPU's scalar code)
// or a batch of SIMD lanes (cpu/lanes.h, one particle per lane). A comparison
// gives a mask (bool for a scalar); select picks per lane; any_lane tells an
// iteration whether a lane still needs it. An iteration that keeps a converged
// lane unchanged by select computes, lane by lane, bitwise what the scalar
// code computes, so the CPU's lanes and a CUDA thread agree to the last bit.
#pragma once

#include "linalg.h"
#include "macros.h"

namespace torchmpm {

// The scalar type of a value type (cpu/lanes.h specialises it for lanes).
template <typename V>
struct ScalarOf {
  using type = V;
};
template <typename V>
using scalar_of_t = typename ScalarOf<V>::type;

template <typename T>
TMPM_HD T select(bool m, const T& a, const T& b) {
  return m ? a : b;
}

TMPM_HD bool any_lane(bool m) { return m; }

// The mask type of a value type: bool for a scalar.
template <typename V>
using mask_t = decltype(V() < V());

// select entry by entry.
template <typename M, typename V, int D>
TMPM_HD Vec<V, D> blend(const M& m, const Vec<V, D>& a, const Vec<V, D>& b) {
  Vec<V, D> r;
  for (int i = 0; i < D; ++i) r[i] = select(m, a[i], b[i]);
  return r;
}
template <typename M, typename V, int D>
TMPM_HD Mat<V, D> blend(const M& m, const Mat<V, D>& a, const Mat<V, D>& b) {
  Mat<V, D> r;
  for (int i = 0; i < D; ++i)
    for (int j = 0; j < D; ++j) r(i, j) = select(m, a(i, j), b(i, j));
  return r;
}

}  // namespace torchmpm
