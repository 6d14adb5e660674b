// Counting sort of particles by stencil base cell, CPU. Gives every backend
// pass a cache-friendly particle order and the gather P2G its cell lists.
#pragma once

#include <ATen/Parallel.h>

#include <algorithm>
#include <climits>
#include <cstdint>
#include <vector>

#include "torchmpm/stencil.h"
#include "torchmpm/step_params.h"

namespace torchmpm {
namespace cpu {

struct Bins {
  std::vector<int64_t> order;       // [B*N] sorted position -> flat particle index b*N + p
  std::vector<int64_t> cell_start;  // [B*n_nodes + 1] first sorted position of each cell
  std::vector<int> row_lo, row_hi;  // [B*n_rows] occupied range of the last axis in each cell row
  int64_t n_rows = 0;               // cell rows per batch element: prod(res[0..D-2])
  int64_t bad_count = 0, first_bad = -1;
};

// Cells share the node indexing (a cell is named by its base node). Stable, so
// particles of one cell stay in index order and every result is reproducible.
template <typename T, int D>
Bins bin_particles(const StepParams<T>& p, const T* x) {
  const int64_t BN = p.batch * p.n_particles;
  Bins bins;
  std::vector<int64_t> cell(BN);
  at::parallel_for(0, BN, 2048, [&](int64_t lo, int64_t hi) {
    Stencil<T, D> s;
    for (int64_t i = lo; i < hi; ++i) {
      if (make_stencil<T, D>(x + i * D, p.inv_dx, p.res, s)) {
        cell[i] = (i / p.n_particles) * p.n_nodes + node_index<D>(s.base, p.res);
      } else {
        cell[i] = -1;
      }
    }
  });
  bins.n_rows = p.n_nodes / p.res[D - 1];
  const int64_t n_cells = p.batch * p.n_nodes;
  bins.cell_start.assign(n_cells + 1, 0);
  bins.row_lo.assign(p.batch * bins.n_rows, INT_MAX);
  bins.row_hi.assign(p.batch * bins.n_rows, -1);
  for (int64_t i = 0; i < BN; ++i) {
    const int64_t c = cell[i];
    if (c < 0) {
      if (bins.bad_count++ == 0) bins.first_bad = i;
      continue;
    }
    ++bins.cell_start[c + 1];
    const int64_t row = c / p.res[D - 1];
    const int k = static_cast<int>(c % p.res[D - 1]);
    bins.row_lo[row] = std::min(bins.row_lo[row], k);
    bins.row_hi[row] = std::max(bins.row_hi[row], k);
  }
  if (bins.bad_count > 0) return bins;
  for (int64_t c = 0; c < n_cells; ++c) bins.cell_start[c + 1] += bins.cell_start[c];
  bins.order.resize(BN);
  std::vector<int64_t> fill(bins.cell_start.begin(), bins.cell_start.end() - 1);
  for (int64_t i = 0; i < BN; ++i) bins.order[fill[cell[i]]++] = i;
  return bins;
}

}  // namespace cpu
}  // namespace torchmpm
