// Counting sort of particles by stencil base cell, CPU. Gives every backend
// pass a cache-friendly particle order and the gather P2G its cell lists.
#pragma once

#include <ATen/Parallel.h>

#include <algorithm>
#include <climits>
#include <cstdint>
#include <cstring>
#include <mutex>
#include <vector>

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

// Cells share the node indexing (a cell is named by its base node). A stable
// counting sort, so particles of one cell stay in index order: the result is
// the same whatever the thread count. In parallel: the cell keys, then each
// thread sorts the particles of its own range of whole planes (axis 0), ranges
// balanced by a histogram of particles per plane.
template <typename T, int D>
Bins bin_particles(const StepParams<T>& p, const T* x) {
  const int64_t BN = p.batch * p.n_particles;
  const int64_t n_planes = p.batch * p.res[0];
  const int64_t plane_cells = p.n_nodes / p.res[0];
  const int R_last = p.res[D - 1];
  Bins bins;
  bins.size = BN;
  bins.n_rows = p.n_nodes / R_last;
  int64_t* cell = workspace<int64_t>(kCells, BN);
  // Particles per plane, summed over parallel chunks (integers: order-free).
  std::vector<int64_t> plane_count(n_planes, 0);
  std::mutex merge;
  int64_t bad_count = 0, first_bad = BN;
  at::parallel_for(0, BN, 2 * particle_grain<D>(), [&](int64_t lo, int64_t hi) {
    std::vector<int64_t> local(n_planes, 0);
    int64_t bad = 0, first = BN;
    Stencil<T, D> s;
    for (int64_t i = lo; i < hi; ++i) {
      if (make_stencil<T, D>(x + i * D, p.inv_dx, p.res, s)) {
        const int64_t b = i / p.n_particles;
        cell[i] = b * p.n_nodes + node_index<D>(s.base, p.res);
        ++local[b * p.res[0] + s.base[0]];
      } else {
        cell[i] = -1;
        if (bad++ == 0) first = i;
      }
    }
    std::lock_guard<std::mutex> g(merge);
    for (int64_t q = 0; q < n_planes; ++q) plane_count[q] += local[q];
    bad_count += bad;
    first_bad = std::min(first_bad, first);
  });
  if (bad_count > 0) {
    bins.bad_count = bad_count;
    bins.first_bad = first_bad;
    return bins;
  }
  // First sorted position of every plane.
  std::vector<int64_t> plane_start(n_planes + 1, 0);
  for (int64_t q = 0; q < n_planes; ++q) plane_start[q + 1] = plane_start[q] + plane_count[q];
  // Plane ranges of about equal particle counts, one per thread.
  const int64_t n_ranges = std::max<int64_t>(1, std::min<int64_t>(at::get_num_threads(), BN / particle_grain<D>()));
  std::vector<int64_t> range_plane(n_ranges + 1, n_planes);
  range_plane[0] = 0;
  for (int64_t r = 1, q = 0; r < n_ranges; ++r) {
    while (q < n_planes && plane_start[q] < BN * r / n_ranges) ++q;
    range_plane[r] = q;
  }
  const int64_t n_cells = p.batch * p.n_nodes;
  const int64_t n_rows = p.batch * bins.n_rows;
  int64_t* start = workspace<int64_t>(kCellStart, n_cells + 1);
  int* rows = workspace<int>(kRows, 2 * n_rows);
  int* row_lo = rows;
  int* row_hi = rows + n_rows;
  int64_t* order = workspace<int64_t>(kOrder, BN);
  int64_t* fill = workspace<int64_t>(kFill, n_cells);
  start[n_cells] = BN;
  at::parallel_for(0, n_ranges, 1, [&](int64_t r0, int64_t r1) {
    for (int64_t r = r0; r < r1; ++r) {
      const int64_t c_lo = range_plane[r] * plane_cells, c_hi = range_plane[r + 1] * plane_cells;
      if (c_lo == c_hi) continue;
      const int64_t w_lo = c_lo / R_last, w_hi = c_hi / R_last;  // cell rows
      // Counts per cell (in fill), occupied row ranges.
      std::memset(fill + c_lo, 0, sizeof(int64_t) * (c_hi - c_lo));
      std::fill(row_lo + w_lo, row_lo + w_hi, INT_MAX);
      std::fill(row_hi + w_lo, row_hi + w_hi, -1);
      for (int64_t i = 0; i < BN; ++i) {
        const int64_t c = cell[i];
        if (c < c_lo || c >= c_hi) continue;
        ++fill[c];
        const int64_t row = c / R_last;
        const int k = static_cast<int>(c % R_last);
        row_lo[row] = std::min(row_lo[row], k);
        row_hi[row] = std::max(row_hi[row], k);
      }
      int64_t pos = plane_start[range_plane[r]];
      for (int64_t c = c_lo; c < c_hi; ++c) {
        start[c] = pos;
        pos += fill[c];
        fill[c] = start[c];
      }
      for (int64_t i = 0; i < BN; ++i) {
        const int64_t c = cell[i];
        if (c >= c_lo && c < c_hi) order[fill[c]++] = i;
      }
    }
  });
  bins.order = order;
  bins.cell_start = start;
  bins.row_lo = row_lo;
  bins.row_hi = row_hi;
  return bins;
}

}  // namespace cpu
}  // namespace torchmpm
