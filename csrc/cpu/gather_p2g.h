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

// What a particle contributes, stored in sorted order for the gather:
// node mass += N s (when kMass), node vector += N (a + M dpos).
template <typename T, int D>
struct ScatterRecord {
  T fx[D];
  T w[3][D];
  T s;
  T a[D];
  T M[D * D];
};

template <typename T, int D>
void set_stencil(ScatterRecord<T, D>& r, const Stencil<T, D>& s) {
  for (int d = 0; d < D; ++d) {
    r.fx[d] = s.fx[d];
    for (int o = 0; o < 3; ++o) r.w[o][d] = s.w[o][d];
  }
}

// For every node near a particle calls node_op(b, node[D], lin, mass, vec).
// Nodes no particle reaches are not visited.
template <typename T, int D, bool kMass, typename NodeOp>
void gather_to_grid(const StepParams<T>& p, const Bins& bins, const ScatterRecord<T, D>* rec,
                    NodeOp node_op) {
  const int R_last = p.res[D - 1];
  const int64_t n_rows = bins.n_rows;
  at::parallel_for(0, p.batch * n_rows, 4, [&](int64_t lo, int64_t hi) {
    for (int64_t br = lo; br < hi; ++br) {
      const int64_t b = br / n_rows, r = br % n_rows;
      int rc[D > 1 ? D - 1 : 1];  // coordinates of the node row
      {
        int64_t t = r;
        for (int d = D - 2; d >= 0; --d) {
          rc[d] = static_cast<int>(t % p.res[d]);
          t /= p.res[d];
        }
      }
      // Cell rows reaching this node row, with their offsets.
      constexpr int kRows = D == 2 ? 3 : 9;
      int64_t src_row[kRows];
      int src_off[kRows][D > 1 ? D - 1 : 1];
      int n_src = 0, k_lo = INT_MAX, k_hi = -1;
      for (int q = 0; q < kRows; ++q) {
        int o[D - 1];
        int t = q;
        bool ok = true;
        int64_t row = 0;
        for (int d = D - 2; d >= 0; --d) {
          o[d] = t % 3;
          t /= 3;
        }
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
        T mass = T(0);
        Vec<T, D> vec = Vec<T, D>::zero();
        for (int q = 0; q < n_src; ++q) {
          const int row_lo = bins.row_lo[src_row[q]], row_hi = bins.row_hi[src_row[q]];
          for (int ol = 0; ol < 3; ++ol) {
            const int c = k - ol;
            if (c < row_lo || c > row_hi) continue;
            const int64_t cell = src_row[q] * R_last + c;
            int o[D];
            for (int d = 0; d < D - 1; ++d) o[d] = src_off[q][d];
            o[D - 1] = ol;
            for (int64_t j = bins.cell_start[cell]; j < bins.cell_start[cell + 1]; ++j) {
              const ScatterRecord<T, D>& pr = rec[j];
              T n = T(1);
              Vec<T, D> dpos;
              for (int d = 0; d < D; ++d) {
                n *= pr.w[o[d]][d];
                dpos[d] = (T(o[d]) - pr.fx[d]) * p.dx;
              }
              if (kMass) mass += n * pr.s;
              const Vec<T, D> c_ = affine_contribution<T, D>(n, pr.a, pr.M, dpos);
              for (int d = 0; d < D; ++d) vec[d] += c_[d];
            }
          }
        }
        int node[D];
        for (int d = 0; d < D - 1; ++d) node[d] = rc[d];
        node[D - 1] = k;
        node_op(b, node, b * p.n_nodes + r * R_last + k, mass, vec);
      }
    }
  });
}

}  // namespace cpu
}  // namespace torchmpm
