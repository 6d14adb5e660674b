// The colliders of a CPU step, decoded once from their packed rows (instead of
// at every node), and the deterministic reduction of their gradients.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "torchmpm/colliders.h"
#include "torchmpm/step_params.h"

namespace torchmpm {
namespace cpu {

// The colliders apply_colliders sees at one node: the batch element's decoded
// table, and per collider the node range [lo, hi] of the current node row where
// it may touch (outside: skipped without a test).
template <typename T, int D>
struct NodeColliders {
  const Collider<T, D>* base;
  const int* lo;
  const int* hi;
  int k;  // the node's last coordinate
  const Collider<T, D>& operator()(int i) const { return base[i]; }
  bool near(int i) const { return k >= lo[i] && k <= hi[i]; }
};

template <typename T, int D>
struct ColliderTable {
  std::vector<Collider<T, D>> rows;  // [batch][count]
  std::vector<ColliderBounds<T, D>> bounds;
  int count = 0;
  int64_t batch = 1;
  T dx;
  int R_last;

  ColliderTable(const StepParams<T>& p) : count(p.colliders.count), batch(p.colliders.batch), dx(p.dx),
                                          R_last(p.res[D - 1]) {
    rows.reserve(static_cast<size_t>(batch * count));
    for (int64_t b = 0; b < batch; ++b)
      for (int k = 0; k < count; ++k) {
        rows.push_back(load_collider<T, D>(p.colliders.row(b, k), p.colliders.data));
        bounds.push_back(collider_bounds(rows.back()));
      }
  }

  // Per-chunk culling state: the node row last seen and each collider's range on it.
  struct RowCull {
    std::vector<int64_t> row;  // [chunk]
    std::vector<int> range;    // [chunk][2][count]: lo, then hi
    std::vector<int> any;      // [chunk][2]: union of the ranges
  };
  RowCull row_cull(int64_t n_chunks) const {
    return RowCull{std::vector<int64_t>(n_chunks, -1), std::vector<int>(n_chunks * 2 * count),
                   std::vector<int>(n_chunks * 2)};
  }

  // The colliders of the node (node[D], lin) visited by `chunk`; .k < 0 when none
  // may touch it. Nodes of a row must come in a run (for_each_touched_node_chunked).
  NodeColliders<T, D> at(RowCull& rc, int64_t chunk, const int* node, int64_t lin, int64_t n_nodes) const {
    const int64_t b = (batch == 1 ? 0 : lin / n_nodes), row = lin / R_last;
    int* lo = rc.range.data() + chunk * 2 * count;
    int* hi = lo + count;
    int* any = rc.any.data() + chunk * 2;
    if (rc.row[chunk] != row) {
      rc.row[chunk] = row;
      any[0] = R_last;
      any[1] = -1;
      for (int i = 0; i < count; ++i) {
        row_range(bounds[b * count + i], node, lo[i], hi[i]);
        any[0] = std::min(any[0], lo[i]);
        any[1] = std::max(any[1], hi[i]);
      }
    }
    const int k = node[D - 1];
    return NodeColliders<T, D>{rows.data() + b * count, lo, hi, k >= any[0] && k <= any[1] ? k : -1};
  }

 private:
  // Nodes i * dx of the row (node[0..D-2] fixed) that may lie in the bounds, with
  // a margin of a node and a rounding allowance: [lo, hi], empty when lo > hi.
  void row_range(const ColliderBounds<T, D>& bb, const int* node, int& lo, int& hi) const {
    const T m = T(1e-3) * dx + T(1e-5);
    lo = 0;
    hi = R_last - 1;
    T A = T(0);
    for (int d = 0; d < D - 1; ++d) {
      const T x = T(node[d]) * dx;
      if (x < bb.lo[d] - m || x > bb.hi[d] + m) {
        lo = 1;
        hi = 0;
        return;
      }
      A += bb.has_plane ? bb.plane_n[d] * x : T(0);
    }
    auto clamp_k = [&](T k) { return static_cast<int>(std::max(T(-1), std::min(k, T(R_last)))); };
    if (bb.lo[D - 1] > -std::numeric_limits<T>::max()) lo = std::max(lo, clamp_k(std::floor((bb.lo[D - 1] - m) / dx)) - 1);
    if (bb.hi[D - 1] < std::numeric_limits<T>::max()) hi = std::min(hi, clamp_k(std::ceil((bb.hi[D - 1] + m) / dx)) + 1);
    if (bb.has_plane) {
      // plane_n . x <= plane_o + m along the row: A - o + B k <= m.
      A -= bb.plane_o;
      const T B = bb.plane_n[D - 1] * dx;
      if (B > T(0)) {
        hi = std::min(hi, clamp_k(std::floor((m - A) / B)) + 1);
      } else if (B < T(0)) {
        lo = std::max(lo, clamp_k(std::ceil((m - A) / B)) - 1);
      } else if (A > m) {
        lo = 1;
        hi = 0;
      }
    }
  }
};

// Where one step adds its collider gradients (S = ColliderLayout::kStride) or the
// impulses its colliders receive (S = ImpulseLayout::kStride): row(chunk, k) of
// its node chunks, the step's chunk 0 being chunk `first` of a ChunkSums. Null
// acc: not needed.
template <int S>
struct ChunkRows {
  double* acc = nullptr;
  int count = 0;
  double* row(int64_t chunk, int k) const { return acc + (chunk * count + k) * S; }
};

// Per-chunk partial sums, [chunk][count][S] doubles. Each chunk is filled by one
// thread in node order; reduce() adds the chunks in chunk order, so the result
// does not depend on the thread count.
template <int S>
struct ChunkSums {
  std::vector<double> acc;
  int count = 0;
  int64_t per_batch = 0;

  ChunkSums(int64_t n_chunks, int64_t chunks_per_batch, int count_)
      : acc(static_cast<size_t>(n_chunks * count_ * S), 0.0), count(count_), per_batch(chunks_per_batch) {}
  // From chunk `first` on (a batch element's chunks start at b * per_batch).
  ChunkRows<S> rows(int64_t first) {
    if (acc.empty()) return ChunkRows<S>{};
    return ChunkRows<S>{acc.data() + first * count * S, count};
  }

  // Into out [param_batch][count][S] (param_batch 1: summed over the batch).
  template <typename T>
  void reduce(T* out, int64_t param_batch) const {
    const int64_t n_chunks = static_cast<int64_t>(acc.size()) / (count * S);
    std::vector<double> total(static_cast<size_t>(param_batch * count * S), 0.0);
    for (int64_t c = 0; c < n_chunks; ++c) {
      const int64_t pb = param_batch == 1 ? 0 : c / per_batch;
      for (int64_t i = 0; i < count * S; ++i) total[pb * count * S + i] += acc[c * count * S + i];
    }
    for (size_t i = 0; i < total.size(); ++i) out[i] = T(total[i]);
  }
};

using ColliderGradRows = ChunkRows<ColliderLayout::kStride>;
using ColliderGradChunks = ChunkSums<ColliderLayout::kStride>;
using ImpulseRows = ChunkRows<ImpulseLayout::kStride>;
using ImpulseChunks = ChunkSums<ImpulseLayout::kStride>;

}  // namespace cpu
}  // namespace torchmpm
