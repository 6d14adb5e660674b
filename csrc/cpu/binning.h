// Counting sort of particles by stencil base cell, CPU. Gives every backend
// pass a cache-friendly particle order and the gather P2G its cell lists.
#pragma once

#include "parallel.h"

#include <algorithm>
#include <climits>
#include <cstdint>
#include <cstring>
#include <vector>

#include "torchmpm/stencil.h"
#include "torchmpm/step_params.h"
#include "workspace.h"

namespace torchmpm {
namespace cpu {

struct Bins {
  const int64_t* order = nullptr;        // [B*N] sorted position -> flat particle index b*N + p
  const int64_t* plane_start = nullptr;  // [B*res[0] + 1] first sorted position of each cell plane
  const int* row_lo = nullptr;           // [B*n_rows] occupied range of the last axis in each cell row
  const int* row_hi = nullptr;
  int64_t size = 0;                      // B*N
  int64_t n_rows = 0;                    // cell rows per batch element: prod(res[0..D-2])
  int64_t bad_count = 0, first_bad = -1;
};

// Cells share the node indexing (a cell is named by its base node). A stable
// counting sort, so particles of one cell stay in index order and the result is
// unique: the same whatever the thread count or chunking. Two levels, each a
// parallel linear pass: particles by plane (axis 0; batch elements count as
// further planes) from per-chunk plane histograms, then each plane by cell,
// counting over its occupied cell rows only. The first pass keeps each
// particle's plane, row in the plane and cell in the plane, so the later
// passes divide nothing (64-bit divisions were most of the binning's cost).
// Counters are bumped once per run of particles with the same key: consecutive
// particles mostly share a plane and often a cell, and an increment through
// memory per particle would chain each on the last one's store.
//
// Particles are grouped by element: by default their batch element b (particle
// i is of b = i / N); bin_particles_by takes element_of(i, b) instead, an
// element in [0, n_elements) (the fields' grids of multi-field contact: b K + f_i).
template <typename T, int D, typename ElementOf>
Bins bin_particles_by(const StepParams<T>& p, const T* x, int64_t n_elements, ElementOf&& element_of) {
  const int64_t BN = p.batch * p.n_particles;
  const int64_t n_planes = n_elements * p.res[0];
  const int64_t plane_cells = p.n_nodes / p.res[0];
  const int R_last = p.res[D - 1];
  const int64_t plane_rows = plane_cells / R_last;
  Bins bins;
  bins.size = BN;
  bins.n_rows = p.n_nodes / R_last;
  const bool serial = BN < 2 * particle_grain<D>();
  // Particle chunks for the first level; their histograms stay under 32 MB.
  const int64_t n_chunks = std::max<int64_t>(
      1, std::min<int64_t>({(BN + particle_grain<D>() - 1) / particle_grain<D>(),
                            4 * static_cast<int64_t>(at::get_num_threads()), (int64_t(1) << 22) / n_planes}));
  const int64_t chunk = (BN + n_chunks - 1) / n_chunks;
  // Per particle: plane (b * res[0] + base[0]), cell row within the plane
  // (base[1] in 3D, 0 in 2D) and cell within the plane; all below 2^31
  // (check_cpu_limits).
  int32_t* keys = workspace<int32_t>(kCells, 3 * BN);
  int32_t* plane = keys;
  int32_t* row = keys + BN;
  int32_t* cell = keys + 2 * BN;
  std::vector<int64_t> hist(n_chunks * n_planes, 0);  // [chunk][plane] counts, then first positions
  std::vector<int64_t> bad(n_chunks, 0), first_bad(n_chunks, BN);
  auto for_chunks = [&](auto&& fn) {
    step_parallel_for(0, n_chunks, serial ? n_chunks : 1, [&](int64_t c0, int64_t c1) {
      for (int64_t c = c0; c < c1; ++c) fn(c, c * chunk, std::min(BN, (c + 1) * chunk));
    });
  };
  for_chunks([&](int64_t c, int64_t lo, int64_t hi) {
    int64_t* h = hist.data() + c * n_planes;
    int64_t b = lo / p.n_particles, next_b = (b + 1) * p.n_particles;
    int base[D];
    int32_t run_q = 0;
    int64_t run_n = 0;
    for (int64_t i = lo; i < hi; ++i) {
      if (i == next_b) {
        ++b;
        next_b += p.n_particles;
      }
      if (stencil_base<T, D>(x + i * D, p.inv_dx, p.res, base)) {
        const int32_t q = static_cast<int32_t>(element_of(i, b) * p.res[0] + base[0]);
        plane[i] = q;
        row[i] = D == 3 ? base[1] : 0;
        cell[i] = D == 3 ? base[1] * R_last + base[D - 1] : base[D - 1];
        if (q != run_q) {
          h[run_q] += run_n;
          run_q = q;
          run_n = 0;
        }
        ++run_n;
      } else if (bad[c]++ == 0) {
        first_bad[c] = i;
      }
    }
    h[run_q] += run_n;
  });
  for (int64_t c = 0; c < n_chunks; ++c) {
    bins.bad_count += bad[c];
    if (bad[c] > 0 && bins.first_bad < 0) bins.first_bad = first_bad[c];
  }
  if (bins.bad_count > 0) return bins;
  // Plane-major, chunk-minor exclusive scan: where each chunk's particles of
  // each plane go.
  int64_t* plane_start = workspace<int64_t>(kCellStart, n_planes + 1);
  int64_t pos = 0;
  for (int64_t q = 0; q < n_planes; ++q) {
    plane_start[q] = pos;
    for (int64_t c = 0; c < n_chunks; ++c) {
      const int64_t n = hist[c * n_planes + q];
      hist[c * n_planes + q] = pos;
      pos += n;
    }
  }
  plane_start[n_planes] = BN;
  int64_t* by_plane = workspace<int64_t>(kFill, BN);
  for_chunks([&](int64_t c, int64_t lo, int64_t hi) {
    if (lo >= hi) return;
    int64_t* h = hist.data() + c * n_planes;
    int32_t q = plane[lo];
    int64_t at = h[q];
    for (int64_t i = lo; i < hi; ++i) {
      if (plane[i] != q) {
        h[q] = at;
        q = plane[i];
        at = h[q];
      }
      by_plane[at++] = i;
    }
  });
  // Second level: a counting sort of each plane's particles by cell, in cell
  // order over the occupied range of each occupied row.
  int* rows = workspace<int>(kRows, 2 * n_elements * bins.n_rows);
  int* row_lo = rows;
  int* row_hi = rows + n_elements * bins.n_rows;
  int64_t* order = workspace<int64_t>(kOrder, BN);
  step_parallel_for(0, n_planes, serial ? n_planes : 1, [&](int64_t q0, int64_t q1) {
    std::vector<int64_t> fill(plane_cells);
    for (int64_t q = q0; q < q1; ++q) {
      int* lo = row_lo + q * plane_rows;
      int* hi = row_hi + q * plane_rows;
      std::fill(lo, lo + plane_rows, INT_MAX);
      std::fill(hi, hi + plane_rows, -1);
      const int64_t k0 = plane_start[q], k1 = plane_start[q + 1];
      if (k0 == k1) continue;
      {
        int r0 = row[by_plane[k0]], lo0 = INT_MAX, hi0 = -1;  // the open run's row and range
        for (int64_t k = k0; k < k1; ++k) {
          const int64_t i = by_plane[k];
          const int r = row[i], kk = cell[i] - r * R_last;
          if (r != r0) {
            lo[r0] = std::min(lo[r0], lo0);
            hi[r0] = std::max(hi[r0], hi0);
            r0 = r, lo0 = INT_MAX, hi0 = -1;
          }
          lo0 = std::min(lo0, kk);
          hi0 = std::max(hi0, kk);
        }
        lo[r0] = std::min(lo[r0], lo0);
        hi[r0] = std::max(hi[r0], hi0);
      }
      for (int64_t r = 0; r < plane_rows; ++r)
        if (hi[r] >= 0) std::fill(fill.data() + r * R_last + lo[r], fill.data() + r * R_last + hi[r] + 1, 0);
      {
        int32_t c0 = cell[by_plane[k0]];
        int64_t n = 0;
        for (int64_t k = k0; k < k1; ++k) {
          const int32_t cc = cell[by_plane[k]];
          if (cc != c0) {
            fill[c0] += n;
            c0 = cc;
            n = 0;
          }
          ++n;
        }
        fill[c0] += n;
      }
      int64_t at = k0;
      for (int64_t r = 0; r < plane_rows; ++r) {
        for (int64_t lc = r * R_last + lo[r], e = r * R_last + hi[r]; lc <= e; ++lc) {
          const int64_t n = fill[lc];
          fill[lc] = at;
          at += n;
        }
      }
      int32_t c0 = cell[by_plane[k0]];
      int64_t pos = fill[c0];
      for (int64_t k = k0; k < k1; ++k) {
        const int64_t i = by_plane[k];
        if (cell[i] != c0) {
          fill[c0] = pos;
          c0 = cell[i];
          pos = fill[c0];
        }
        order[pos++] = i;
      }
    }
  });
  bins.order = order;
  bins.plane_start = plane_start;
  bins.row_lo = row_lo;
  bins.row_hi = row_hi;
  return bins;
}

template <typename T, int D>
Bins bin_particles(const StepParams<T>& p, const T* x) {
  return bin_particles_by<T, D>(p, x, p.batch, [](int64_t, int64_t b) { return b; });
}

}  // namespace cpu
}  // namespace torchmpm
