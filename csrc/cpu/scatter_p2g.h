// Scatter-form P2G on the CPU without atomics, bitwise reproducible.
//
// Sorted particles are cut into chunks of whole grid planes (axis 0; the batch
// index counts as a further plane axis), each at least two planes thick, so a
// node is reached by particles of at most two adjacent chunks. Even chunks
// scatter in parallel, then odd ones: no two concurrent chunks share a node, and
// every node sums its particles in one fixed order (its even chunk's, then its
// odd chunk's, each in sorted order). The cut depends on the particles only, not
// on the thread count, so results are bitwise equal across runs and threads.
//
// A node holds W values (W = 4 or 8: a SIMD register of floats or doubles),
// and a particle adds N_ip (q_0 + sum_d o_d q_{1+d}) to the nodes of its
// stencil, with o the node's offset in the stencil: the affine form
// N (s, a + M dpos) with dpos = (o - fx) dx folded into q (set_affine_records).
#pragma once

#include "parallel.h"

#include <cstring>
#include <vector>

#include "binning.h"
#include "lane_batch.h"
#include "lanes.h"
#include "torchmpm/stencil.h"
#include "torchmpm/step_params.h"

namespace torchmpm {
namespace cpu {

template <typename T, int W>
using NodeLanes = Lanes<T, W>;

template <typename T, int W>
inline NodeLanes<T, W> load_node(const T* p) {
  NodeLanes<T, W> r;
  std::memcpy(&r.v, p, sizeof(r.v));
  return r;
}

template <typename T, int W>
inline void store_node(T* p, const NodeLanes<T, W>& x) {
  std::memcpy(p, &x.v, sizeof(x.v));
}

// What one particle adds to the W-wide nodes of its stencil:
// N_ip (q_0 + sum_d o_d q_{1+d}), weights w[o][d], base node `node` (flat,
// batch offset included).
template <typename T, int D, int W>
struct ScatterRecord {
  NodeLanes<T, W> q[D + 1];
  T w[3][D];
  int64_t node;
};

// Records of a lane batch: their weights and base nodes, q zeroed.
template <typename T, int D, int W>
void init_records(const StepParams<T>& p, const LaneBatch<T, D>& lb, ScatterRecord<T, D, W>* rec) {
  for (int l = 0; l < lb.n; ++l) {
    for (int d = 0; d <= D; ++d) rec[l].q[d] = NodeLanes<T, W>(T(0));
    for (int o = 0; o < 3; ++o)
      for (int d = 0; d < D; ++d) rec[l].w[o][d] = lb.s.w[o][d][l];
    rec[l].node = lb.b * p.n_nodes + lb.base.v[l];
  }
}

// Sets node lanes [lane0, lane0 + 1 + D) of the batch's records to the affine
// node values N (s, a + M dpos), dpos = (o - fx) dx: lane0 gets s, lane0 + 1 + i
// gets (a + M dpos)_i. V-valued inputs, one lane per record.
template <typename T, int D, int W, typename V>
void set_affine_records(const LaneBatch<T, D>& lb, ScatterRecord<T, D, W>* rec, int lane0, const V& s,
                        const Vec<V, D>& a, const Mat<V, D>& M, T dx) {
  V c0[D];
  for (int i = 0; i < D; ++i) {
    V mf = V(T(0));
    for (int k = 0; k < D; ++k) mf += M(i, k) * lb.s.fx[k];
    c0[i] = a[i] - mf * V(dx);
  }
  const Mat<V, D> Mdx = V(dx) * M;
  for (int l = 0; l < lb.n; ++l) {
    rec[l].q[0].set(lane0, s[l]);
    for (int i = 0; i < D; ++i) {
      rec[l].q[0].set(lane0 + 1 + i, c0[i][l]);
      for (int d = 0; d < D; ++d) rec[l].q[1 + d].set(lane0 + 1 + i, Mdx(i, d)[l]);
    }
  }
}

// The mass moment a_i += N m dpos of multi-field contact (multi_field.h) into
// node lanes [lane0 + 1, lane0 + 1 + D) of the batch's records, lane0 itself 0:
// the affine form with a = 0, M = m I.
template <typename T, int D, int W, typename V>
void set_moment_records(const LaneBatch<T, D>& lb, ScatterRecord<T, D, W>* rec, int lane0, const V& m, T dx) {
  Mat<V, D> M = Mat<V, D>::zero();
  for (int d = 0; d < D; ++d) M(d, d) = m;
  set_affine_records<T, D, W>(lb, rec, lane0, V(T(0)), Vec<V, D>::zero(), M, dx);
}

// Chunk c of the sorted particles is [start[c], start[c + 1]).
// phase[c] is c's index within its batch element, mod 2: the scatter runs all
// phase-0 chunks, then all phase-1 ones.
struct PlaneChunks {
  std::vector<int64_t> start;
  std::vector<int64_t> element;  // [count]: the element (grid) of chunk c's particles
  std::vector<int64_t> by_phase[2];
  int64_t count() const { return static_cast<int64_t>(start.size()) - 1; }
};

// Per batch element about kChunks chunks of equal particle counts, whole
// planes each, at least two planes thick. Chunks never span batch elements, so
// an element's result does not depend on the others in the batch. The elements
// are p.batch grids of bins' planes (with fields: each field's grid).
template <typename T, int D>
PlaneChunks plane_chunks(const StepParams<T>& p, const Bins& bins) {
  constexpr int64_t kChunks = 32;
  const int64_t R0 = p.res[0];
  const int64_t target = std::max<int64_t>(p.n_particles / kChunks, 1);
  PlaneChunks ch;
  ch.start.push_back(0);
  for (int64_t b = 0; b < p.batch; ++b) {
    int64_t first_plane = 0;  // of the open chunk
    int local = 0;
    for (int64_t pl = 0; pl + 1 < R0; ++pl) {
      const int64_t end = bins.plane_start[b * R0 + pl + 1];
      if (pl + 1 - first_plane >= 2 && R0 - (pl + 1) >= 2 && end - ch.start.back() >= target) {
        ch.by_phase[local++ % 2].push_back(ch.count());
        ch.element.push_back(b);
        ch.start.push_back(end);
        first_plane = pl + 1;
      }
    }
    ch.by_phase[local % 2].push_back(ch.count());
    ch.element.push_back(b);
    ch.start.push_back(bins.plane_start[(b + 1) * R0]);
  }
  return ch;
}

// Scatters every particle into grid [B * n_nodes, W], which must be zero on
// the nodes particles reach. make_records(lb, rec) fills the records of a lane
// batch (init_records, then set_affine_records); a chunk's particles are cut
// into such batches, and scattered one by one in sorted order.
template <typename T, int D, int W, typename MakeRecords>
void scatter_to_grid(const StepParams<T>& p, const Bins& bins, const PlaneChunks& ch, const T* x, T* grid,
                     MakeRecords&& make_records) {
  using NL = NodeLanes<T, W>;
  constexpr int L = kLanes<T>;
  auto run_chunk = [&](int64_t c) {
    ScatterRecord<T, D, W> rec[L];
    LaneBatch<T, D> lb{};
    for (int64_t j0 = ch.start[c]; j0 < ch.start[c + 1]; j0 += L) {
      lb.j0 = j0;
      lb.n = static_cast<int>(std::min<int64_t>(L, ch.start[c + 1] - j0));
      lb.b = ch.element[c];
      load_lane_batch<T, D>(p, bins, x, lb);
      init_records<T, D, W>(p, lb, rec);
      make_records(lb, rec);
      if (all_lanes_equal(lb.base)) {
        // Every particle of the batch has the same stencil (a lattice of 2^D per cell): each node is
        // read and written once, its particles' shares added in a register in the same order as below.
        T* g0 = grid + rec[0].node * W;
        stencil_row_offsets<D>(p.res, [&](int oi, int oj, int64_t off) {
          NL u[L];
          T wij[L];
          for (int l = 0; l < lb.n; ++l) {
            u[l] = rec[l].q[0] + NL(T(oj)) * rec[l].q[D - 1];
            if constexpr (D == 3) u[l] += NL(T(oi)) * rec[l].q[1];
            wij[l] = row_weight<T, D>(rec[l], oi, oj);
          }
          T* g = g0 + off * W;
          TMPM_UNROLL
          for (int k = 0; k < 3; ++k) {
            NL node = load_node<T, W>(g + k * W);
            for (int l = 0; l < lb.n; ++l) {
              const NL add = NL(wij[l] * rec[l].w[k][D - 1]) * (u[l] + NL(T(k)) * rec[l].q[D]);
              node = node + add;
            }
            store_node<T, W>(g + k * W, node);
          }
        });
        continue;
      }
      for (int l = 0; l < lb.n; ++l) {
        const ScatterRecord<T, D, W>& r = rec[l];
        T* g0 = grid + r.node * W;
        // Row (oi, oj) of 3 nodes along the last axis: node k gets
        // w_ij w_k (u + k q_D) with u = q_0 + oi q_1 + oj q_2 (3D), q_0 + oj q_1 (2D).
        stencil_row_offsets<D>(p.res, [&](int oi, int oj, int64_t off) {
          NL u = r.q[0] + NL(T(oj)) * r.q[D - 1];
          if constexpr (D == 3) u += NL(T(oi)) * r.q[1];
          const T wij = row_weight<T, D>(r, oi, oj);
          T* g = g0 + off * W;
          TMPM_UNROLL
          for (int k = 0; k < 3; ++k) {
            const NL add = NL(wij * r.w[k][D - 1]) * (u + NL(T(k)) * r.q[D]);
            store_node<T, W>(g + k * W, load_node<T, W>(g + k * W) + add);
          }
        });
      }
    }
  };
  // Small scenes run on the calling thread, in the same chunk order.
  const int64_t grain = bins.size < 4 * particle_grain<D>() ? ch.count() : 1;
  for (const std::vector<int64_t>& phase : ch.by_phase) {
    step_parallel_for(0, static_cast<int64_t>(phase.size()), grain, [&](int64_t lo, int64_t hi) {
      for (int64_t c = lo; c < hi; ++c) run_chunk(phase[c]);
    });
  }
}

}  // namespace cpu
}  // namespace torchmpm
