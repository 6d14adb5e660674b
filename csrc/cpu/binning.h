// Counting sort of particles by stencil base cell, CPU. Gives every backend
// pass a cache-friendly particle order and the gather P2G its cell lists.
#pragma once

#include <ATen/Parallel.h>

#include <algorithm>
#include <climits>
#include <cstdint>
#include <cstring>

#include "torchmpm/stencil.h"
#include "torchmpm/step_params.h"
#include "workspace.h"

namespace torchmpm {
namespace cpu {

struct Bins {
  const int64_t* order = nullptr;       // [B*N] sorted position -> flat particle index b*N + p
  const int64_t* cell_start = nullptr;  // [B*n_nodes + 1] first sorted position of each cell
  const int* row_lo = nullptr;          // [B*n_rows] occupied range of the last axis in each cell row
  const int* row_hi = nullptr;
  int64_t size = 0;                     // B*N
  int64_t n_rows = 0;                   // cell rows per batch element: prod(res[0..D-2])
  int64_t bad_count = 0, first_bad = -1;
};

// Cells share the node indexing (a cell is named by its base node). Stable, so
// particles of one cell stay in index order and every result is reproducible.
template <typename T, int D>
Bins bin_particles(const StepParams<T>& p, const T* x) {
  const int64_t BN = p.batch * p.n_particles;
  Bins bins;
  bins.size = BN;
  int64_t* cell = workspace<int64_t>(kCells, BN);
  at::parallel_for(0, BN, 2 * particle_grain<D>(), [&](int64_t lo, int64_t hi) {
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
  const int64_t n_rows = p.batch * bins.n_rows;
  int64_t* start = workspace<int64_t>(kCellStart, n_cells + 1);
  int* rows = workspace<int>(kRows, 2 * n_rows);
  int* row_lo = rows;
  int* row_hi = rows + n_rows;
  std::memset(start, 0, sizeof(int64_t) * (n_cells + 1));
  std::fill(row_lo, row_lo + n_rows, INT_MAX);
  std::fill(row_hi, row_hi + n_rows, -1);
  for (int64_t i = 0; i < BN; ++i) {
    const int64_t c = cell[i];
    if (c < 0) {
      if (bins.bad_count++ == 0) bins.first_bad = i;
      continue;
    }
    ++start[c + 1];
    const int64_t row = c / p.res[D - 1];
    const int k = static_cast<int>(c % p.res[D - 1]);
    row_lo[row] = std::min(row_lo[row], k);
    row_hi[row] = std::max(row_hi[row], k);
  }
  if (bins.bad_count > 0) return bins;
  for (int64_t c = 0; c < n_cells; ++c) start[c + 1] += start[c];
  int64_t* order = workspace<int64_t>(kOrder, BN);
  int64_t* fill = workspace<int64_t>(kFill, n_cells);
  std::memcpy(fill, start, sizeof(int64_t) * n_cells);
  for (int64_t i = 0; i < BN; ++i) order[fill[cell[i]]++] = i;
  bins.order = order;
  bins.cell_start = start;
  bins.row_lo = row_lo;
  bins.row_hi = row_hi;
  return bins;
}

}  // namespace cpu
}  // namespace torchmpm
