// Gather-form P2G on the CPU: every node sums the particles of the 3^dim cells
// whose stencils reach it, in sorted order. Each node is written by exactly one
// thread and its sum has a fixed order, so results are bitwise identical across
// runs and thread counts with no atomics.
#pragma once

#include <ATen/Parallel.h>

#include "binning.h"
#include "torchmpm/step_math.h"

namespace torchmpm {
namespace cpu {

// What one particle gives the nodes of its stencil, in sorted order:
//   node[c] += N_ip (q[0][c] + sum_d o_d q[1 + d][c]),  c = 0 (mass), 1..D (vector).
// That is N (s, a + M dpos) with dpos = (o - fx) dx folded into q, so the inner
// loop is a few (D+1)-wide multiply-adds per particle and node.
template <typename T, int D>
struct ScatterRecord {
  T w[3][D];
  T q[D + 1][D + 1];
};

// Fills a record for node values N (s, a + M dpos). M: row-major D x D.
template <typename T, int D>
void make_record(ScatterRecord<T, D>& r, const Stencil<T, D>& st, T s, const T* a, const T* M, T dx) {
  for (int d = 0; d < D; ++d)
    for (int o = 0; o < 3; ++o) r.w[o][d] = st.w[o][d];
  r.q[0][0] = s;
  for (int i = 0; i < D; ++i) {
    T mf = T(0);
    for (int k = 0; k < D; ++k) mf += M[i * D + k] * st.fx[k];
    r.q[0][1 + i] = a[i] - mf * dx;
  }
  for (int d = 0; d < D; ++d) {
    r.q[1 + d][0] = T(0);
    for (int i = 0; i < D; ++i) r.q[1 + d][1 + i] = M[i * D + d] * dx;
  }
}

// For every node near a particle calls node_op(node[D], lin, mass, vec), lin the
// flat node index including the batch offset. Nodes no particle reaches are not
// visited (nor written).
template <typename T, int D, typename NodeOp>
void gather_to_grid(const StepParams<T>& p, const Bins& bins, const ScatterRecord<T, D>* rec, NodeOp node_op) {
  constexpr int kC = D + 1;
  constexpr int kRows = D == 2 ? 3 : 9;  // cell rows whose stencils reach a node row
  const int R_last = p.res[D - 1];
  const int64_t n_rows = bins.n_rows;
  // Small scenes run on the calling thread: a parallel region costs more than
  // the work.
  const int64_t total = p.batch * n_rows;
  const int64_t grain = bins.size < 2 * particle_grain<D>() ? total : 4;
  at::parallel_for(0, total, grain, [&](int64_t lo, int64_t hi) {
    for (int64_t br = lo; br < hi; ++br) {
      const int64_t b = br / n_rows, r = br % n_rows;
      int rc[D - 1];  // coordinates of the node row
      {
        int64_t t = r;
        for (int d = D - 2; d >= 0; --d) {
          rc[d] = static_cast<int>(t % p.res[d]);
          t /= p.res[d];
        }
      }
      int64_t src_row[kRows];
      int src_off[kRows][D - 1];
      int n_src = 0, k_lo = INT_MAX, k_hi = -1;
      for (int q = 0; q < kRows; ++q) {
        int o[D - 1];
        int t = q;
        for (int d = D - 2; d >= 0; --d) {
          o[d] = t % 3;
          t /= 3;
        }
        bool ok = true;
        int64_t row = 0;
        for (int d = 0; d < D - 1; ++d) {
          const int c = rc[d] - o[d];
          if (c < 0) ok = false;
          row = row * p.res[d] + c;
        }
        if (!ok) continue;
        const int64_t grow = b * n_rows + row;
        if (bins.row_hi[grow] < 0) continue;
        src_row[n_src] = grow;
        for (int d = 0; d < D - 1; ++d) src_off[n_src][d] = o[d];
        k_lo = std::min(k_lo, bins.row_lo[grow]);
        k_hi = std::max(k_hi, bins.row_hi[grow] + 2);
        ++n_src;
      }
      if (n_src == 0) continue;
      k_hi = std::min(k_hi, R_last - 1);
      for (int k = k_lo; k <= k_hi; ++k) {
        T acc[kC];
        for (int c = 0; c < kC; ++c) acc[c] = T(0);
        for (int q = 0; q < n_src; ++q) {
          const int64_t row = src_row[q];
          const int lo_c = bins.row_lo[row], hi_c = bins.row_hi[row];
          for (int ol = 0; ol < 3; ++ol) {
            const int cc = k - ol;
            if (cc < lo_c || cc > hi_c) continue;
            const int64_t cell = row * R_last + cc;
            int o[D];
            for (int d = 0; d < D - 1; ++d) o[d] = src_off[q][d];
            o[D - 1] = ol;
            const int64_t j_end = bins.cell_start[cell + 1];
            for (int64_t j = bins.cell_start[cell]; j < j_end; ++j) {
              const ScatterRecord<T, D>& pr = rec[j];
              T n = pr.w[o[0]][0];
              for (int d = 1; d < D; ++d) n *= pr.w[o[d]][d];
              T val[kC];
              for (int c = 0; c < kC; ++c) val[c] = pr.q[0][c];
              for (int d = 0; d < D; ++d) {
                const T od = T(o[d]);
                for (int c = 0; c < kC; ++c) val[c] += od * pr.q[1 + d][c];
              }
              for (int c = 0; c < kC; ++c) acc[c] += n * val[c];
            }
          }
        }
        int node[D];
        for (int d = 0; d < D - 1; ++d) node[d] = rc[d];
        node[D - 1] = k;
        Vec<T, D> vec;
        for (int d = 0; d < D; ++d) vec[d] = acc[1 + d];
        node_op(node, b * p.n_nodes + r * R_last + k, acc[0], vec);
      }
    }
  });
}

}  // namespace cpu
}  // namespace torchmpm
