// CUDA kernels of one MLS-MPM step (shared/PHYSICS.md), forward and backward.
//
// Every formula a particle or a node computes comes from the shared headers
// (csrc/include/torchmpm: make_stencil, total_pk1, affine_momentum,
// affine_contribution, node_velocity, apply_boundary(_vjp), g2p,
// g2p_output_cotangents, particle_backward); this file only decides where data
// lives and which thread does what.
//
// Layout of the work: the grid is cut into tiles of kCells^dim cells (a cell is
// named by its lowest stencil node, "base"). Particles are binned by the tile of
// their base cell with a counting sort (bin_* kernels). A block takes one
// occupied tile at a time; all stencil nodes of its particles lie in the tile's
// halo of (kCells + 2)^dim nodes, which the block keeps in shared memory:
//
//   P2G  scatter: each thread adds its particles' N (m, m v + G dpos) to the
//        shared halo with shared-memory atomics, then the block adds the halo to
//        the global grid with one global atomic per non-zero node value.
//   G2P  the block loads its halo from the global grid, applies the grid update
//        and the boundary there (node_velocity, apply_boundary: a node shared by
//        several tiles is updated by each, which is cheaper than another pass
//        over the grid), and every particle gathers from shared memory.
//
// Why scatter-to-shared rather than the CPU's gather (one thread per node
// summing the particles of its 3^dim cells): on a GPU the gather re-reads each
// particle's record from L1/L2 once per stencil node (27x in 3D), and its
// per-node loops over variable-length cell lists diverge within a warp. The
// shared-memory scatter reads each particle once, computes its stress once,
// keeps the 27 x (dim+1) accumulations on-chip, and leaves only ~dim+1 global
// atomics per particle (halo flush: 64 nodes per 64 particles in 3D) instead of
// 27 x (dim+1) for a plain global-atomic scatter, whose L2 atomic throughput is
// the bottleneck of naive GPU MPM (Gao et al. 2018, Hu et al. 2019's Taichi
// block-local storage, Wang et al. 2020 use the same structure). Small tiles
// (2^3 cells in 3D, 4^2 in 2D; ~64 particles at 8 resp. 4 per cell) give enough
// blocks to fill an H100 already at 64k particles; larger tiles cut the halo
// overhead but leave most SMs idle on mid-size scenes.
//
// Cost: float atomics make sums order-dependent, so results are reproducible to
// rounding only (the CPU backend is bitwise deterministic); tests compare CUDA
// against the CPU with a relative tolerance.
#pragma once

#include <cstdint>
#include <limits>

#include "compat.cuh"
#include "io.h"
#include "torchmpm/boundary.h"
#include "torchmpm/stencil.h"
#include "torchmpm/step_math.h"

namespace torchmpm {
namespace gpu {

constexpr int kBinThreads = 256;   // threads of the per-particle binning kernels
constexpr int kTileThreads = 64;   // threads of a tile block (about one per particle)

template <int D>
struct TileShape {
  static constexpr int kCells = D == 2 ? 4 : 2;  // cells per tile and axis
  static constexpr int kHalo = kCells + 2;       // stencil nodes per tile and axis
  static constexpr int kHaloNodes = D == 2 ? kHalo * kHalo : kHalo * kHalo * kHalo;
};

// The tiling of one batch element's cells (bases 0 .. R-3 on each axis).
struct Tiling {
  int n[3];       // tiles per axis
  int per_batch;  // tiles per batch element
  int total;      // batch * per_batch
};

// Lowest node (= lowest cell) of tile `local` of a batch element, axis 0 slowest.
template <int D>
TMPM_HD void tile_origin(const Tiling& tl, int local, int* origin) {
  for (int d = D - 1; d >= 0; --d) {
    origin[d] = (local % tl.n[d]) * TileShape<D>::kCells;
    local /= tl.n[d];
  }
}

// Node q of a tile's halo (axis 0 slowest, the order of node_index with
// res = kHalo); false when it lies outside the grid (no particle reaches it).
template <int D>
TMPM_HD bool halo_node(int q, const int* origin, const int* res, int* node) {
  bool inside = true;
  for (int d = D - 1; d >= 0; --d) {
    node[d] = origin[d] + q % TileShape<D>::kHalo;
    q /= TileShape<D>::kHalo;
    inside = inside && node[d] < res[d];
  }
  return inside;
}

// Backward of the grid update v_pre = p/m + dt g at a node with m > 0: given
// dL/dv_pre, the cotangents of the node momentum and mass. The same expressions,
// in the same order, as the node op of cpu/step_cpu.cpp's backward.
template <typename T, int D>
TMPM_HD void grid_update_vjp(T m, const Vec<T, D>& vhat, const Vec<T, D>& g_vpre, Vec<T, D>& g_mom, T& g_m) {
  T dot = T(0);
  for (int d = 0; d < D; ++d) {
    g_mom[d] = g_vpre[d] / m;
    dot += g_vpre[d] * vhat[d];
  }
  g_m = -dot / m;
}

// ---------------------------------------------------------------------------
// Binning: a counting sort of the particles by tile.
//
// flags[0]: number of particles whose stencil leaves the grid (or whose position
// is not finite), flags[1]: the smallest such flat index (as the CPU reports).

static __global__ void bin_init_kernel(int n_tiles, int* count, int* n_active, unsigned long long* flags) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i <= n_tiles) count[i] = 0;  // count[n_tiles] stays 0: the scan's total
  if (i == 0) {
    *n_active = 0;
    flags[0] = 0ull;
    flags[1] = ~0ull;
  }
}

// key[i]: tile of particle i (batch offset included), -1 when out of the grid;
// rank[i]: its slot among the tile's particles; count[tile] += 1.
template <typename T, int D>
__global__ void __launch_bounds__(kBinThreads)
    bin_kernel(const StepParams<T> p, const Tiling tl, const T* __restrict__ x, int* __restrict__ count,
               int* __restrict__ key, int* __restrict__ rank, unsigned long long* __restrict__ flags) {
  const int64_t n = p.batch * p.n_particles;
  const int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  int k = -1;
  if (i < n) {
    Stencil<T, D> s;
    if (make_stencil<T, D>(x + i * D, p.inv_dx, p.res, s)) {
      int tc[D];
      for (int d = 0; d < D; ++d) tc[d] = s.base[d] / TileShape<D>::kCells;
      k = static_cast<int>((i / p.n_particles) * tl.per_batch + node_index<D>(tc, tl.n));
    } else {
      atomicAdd(&flags[0], 1ull);
      atomicMin(&flags[1], static_cast<unsigned long long>(i));
    }
  }
  int r = 0;
#if defined(__CUDA_ARCH__)
  // Warp-aggregated increment: particles arrive roughly in spatial order, so a
  // warp's lanes mostly share a few tiles; one atomic per distinct tile instead
  // of one per lane. Every lane of every warp gets here (no early exit above),
  // as the full-mask intrinsics require; the launch uses whole warps.
  const unsigned peers = __match_any_sync(0xffffffffu, k);
  const int lane = threadIdx.x & 31;
  const int leader = __ffs(peers) - 1;
  int first = 0;
  if (lane == leader && k >= 0) first = atomicAdd(&count[k], __popc(peers));
  first = __shfl_sync(0xffffffffu, first, leader);
  r = first + __popc(peers & ((1u << lane) - 1u));
#else
  if (k >= 0) r = atomicAdd(&count[k], 1);
#endif
  if (i < n) {
    key[i] = k;
    rank[i] = r;
  }
}

// order[tile_start[key] + rank] = i, and the list of occupied tiles.
static __global__ void bin_scatter_kernel(int64_t n, int n_tiles, const int* __restrict__ key,
                                          const int* __restrict__ rank, const int* __restrict__ tile_start,
                                          int* __restrict__ order, int* __restrict__ active,
                                          int* __restrict__ n_active) {
  const int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i < n) {
    const int k = key[i];
    if (k >= 0) order[tile_start[k] + rank[i]] = static_cast<int>(i);
  }
  if (i < n_tiles && tile_start[i + 1] > tile_start[i]) active[atomicAdd(n_active, 1)] = static_cast<int>(i);
}

// The tile kernels below loop over the occupied tiles (active[0 .. *n_active)),
// a fixed number of blocks striding through the list: the count is only known
// on the device, and launching one block per tile of the whole grid would
// spend most of the time on blocks of empty tiles.

// Zeroes the halo nodes of the occupied tiles: the only grid nodes P2G adds to
// and G2P reads, so the rest of the grid buffer is never touched.
template <typename T, int D>
__global__ void __launch_bounds__(kTileThreads)
    zero_tiles_kernel(const StepParams<T> p, const Tiling tl, const int* __restrict__ active,
                      const int* __restrict__ n_active, int K, T* __restrict__ grid) {
  using TS = TileShape<D>;
  const int na = *n_active;
  for (int w = blockIdx.x; w < na; w += gridDim.x) {
    const int tile = active[w];
    const int64_t b = tile / tl.per_batch;
    int origin[D];
    tile_origin<D>(tl, tile % tl.per_batch, origin);
    for (int q = threadIdx.x; q < TS::kHaloNodes; q += blockDim.x) {
      int node[D];
      if (!halo_node<D>(q, origin, p.res, node)) continue;
      T* g = grid + (b * p.n_nodes + node_index<D>(node, p.res)) * K;
      for (int c = 0; c < K; ++c) g[c] = T(0);
    }
  }
}

// P2G (PHYSICS.md steps 1-4). grid: [B * n_nodes][K], K = 1 + D (mass,
// momentum); with kBackward, K = 1 + 2 D: the backward also scatters the
// cotangent of the grid velocity v* from G2P's output cotangents,
// dL/dv*_i = sum_p N (gv_tot + 4/dx^2 gC_tot dpos), in the same pass (it needs
// only the particle inputs and the output cotangents, like P2G itself).
template <typename T, int D, bool kBackward>
__global__ void __launch_bounds__(kTileThreads)
    p2g_kernel(const StepParams<T> p, const Tiling tl, const ParticleIn<T> in, const Cotangents<T> gout,
               const int* __restrict__ order, const int* __restrict__ tile_start, const int* __restrict__ active,
               const int* __restrict__ n_active, T* __restrict__ grid) {
  using TS = TileShape<D>;
  constexpr int K = kBackward ? 1 + 2 * D : 1 + D;
  TMPM_SHARED_BYTES(smem);
  T* tile_grid = reinterpret_cast<T*>(smem);  // [kHaloNodes][K]
  int halo_res[D];
  for (int d = 0; d < D; ++d) halo_res[d] = TS::kHalo;
  const T c4 = T(4) * p.inv_dx * p.inv_dx;
  const int na = *n_active;
  for (int w = blockIdx.x; w < na; w += gridDim.x) {
    const int tile = active[w];
    const int64_t b = tile / tl.per_batch;
    int origin[D];
    tile_origin<D>(tl, tile % tl.per_batch, origin);
    for (int q = threadIdx.x; q < TS::kHaloNodes * K; q += blockDim.x) tile_grid[q] = T(0);
    __syncthreads();

    const int j_end = tile_start[tile + 1];
    for (int j = tile_start[tile] + static_cast<int>(threadIdx.x); j < j_end; j += blockDim.x) {
      const int64_t i = order[j];
      Stencil<T, D> s;
      make_stencil<T, D>(in.x + i * D, p.inv_dx, p.res, s);  // succeeds: binned particles are in the grid
      const Mat<T, D> F = Mat<T, D>::load(in.F + i * D * D);
      const Mat<T, D> C = Mat<T, D>::load(in.C + i * D * D);
      const T m = in.mass[i];
      const Mat<T, D> P = total_pk1<T, D>(p, F, in.mu[i], in.lam[i], in.S ? in.S + i * D * D : nullptr);
      const Mat<T, D> G = affine_momentum<T, D>(p, P, F, C, m, in.volume[i]);
      T mv[D], Gm[D * D];
      for (int d = 0; d < D; ++d) mv[d] = m * in.v[i * D + d];
      G.store(Gm);
      T ga[kBackward ? D : 1], gM[kBackward ? D * D : 1];
      if constexpr (kBackward) {
        Vec<T, D> gv_tot;
        Mat<T, D> gC_tot;
        g2p_output_cotangents<T, D>(p, F, gout.x + i * D, gout.v + i * D, gout.C + i * D * D, gout.F + i * D * D,
                                    gv_tot, gC_tot);
        gv_tot.store(ga);
        (c4 * gC_tot).store(gM);
      }
      int lbase[D];  // base relative to the tile's origin: in [0, kCells)
      for (int d = 0; d < D; ++d) lbase[d] = s.base[d] - origin[d];
      // Fully unrolled (offset_of then folds to constants, the weights stay in
      // registers); nvcc leaves the outer loop of for_each_offset rolled in 3D.
#pragma unroll
      for (int k = 0; k < StencilSize<D>::value; ++k) {
        int o[D], node[D];
        offset_of<D>(k, o);
        for (int d = 0; d < D; ++d) node[d] = lbase[d] + o[d];
        T* cell = tile_grid + node_index<D>(node, halo_res) * K;
        const T nw = stencil_weight(s, o);
        const Vec<T, D> dpos = stencil_dpos(s, o, p.dx);
        const Vec<T, D> mom = affine_contribution<T, D>(nw, mv, Gm, dpos);
        atomicAdd(cell, nw * m);
        for (int d = 0; d < D; ++d) atomicAdd(cell + 1 + d, mom[d]);
        if constexpr (kBackward) {
          const Vec<T, D> gvs = affine_contribution<T, D>(nw, ga, gM, dpos);
          for (int d = 0; d < D; ++d) atomicAdd(cell + 1 + D + d, gvs[d]);
        }
      }
    }
    __syncthreads();

    // Halo -> global grid. Nodes of one tile are distinct, so the only
    // collisions are with the up to 2^dim - 1 neighbouring tiles' halos.
    for (int q = threadIdx.x; q < TS::kHaloNodes; q += blockDim.x) {
      int node[D];
      if (!halo_node<D>(q, origin, p.res, node)) continue;
      const T* cell = tile_grid + q * K;
      T* dst = grid + (b * p.n_nodes + node_index<D>(node, p.res)) * K;
      for (int c = 0; c < K; ++c)
        if (cell[c] != T(0)) atomicAdd(dst + c, cell[c]);
    }
    __syncthreads();  // before the next tile clears the shared halo
  }
}

// The shared g2p and particle_backward index grid arrays as
// node_index(base + o, p.res): with base made relative to the tile's origin and
// res the halo's extent they read the tile's shared copy instead. Same math,
// other storage.
template <typename T, int D>
TMPM_HD StepParams<T> tile_params(const StepParams<T>& p) {
  StepParams<T> pt = p;
  for (int d = 0; d < D; ++d) pt.res[d] = TileShape<D>::kHalo;
  return pt;
}

// Grid update + boundary + G2P (steps 5-7) for the particles of each tile.
// grid: [B * n_nodes][1 + D] from p2g_kernel<false>.
template <typename T, int D>
__global__ void __launch_bounds__(kTileThreads)
    g2p_kernel(const StepParams<T> p, const Tiling tl, const ParticleIn<T> in, const int* __restrict__ order,
               const int* __restrict__ tile_start, const int* __restrict__ active, const int* __restrict__ n_active,
               const T* __restrict__ grid, const StateOut<T> out) {
  using TS = TileShape<D>;
  constexpr int K = 1 + D;
  TMPM_SHARED_BYTES(smem);
  T* tile_v = reinterpret_cast<T*>(smem);  // [kHaloNodes][D]: v*
  const StepParams<T> pt = tile_params<T, D>(p);
  const int na = *n_active;
  for (int w = blockIdx.x; w < na; w += gridDim.x) {
    const int tile = active[w];
    const int64_t b = tile / tl.per_batch;
    int origin[D];
    tile_origin<D>(tl, tile % tl.per_batch, origin);
    for (int q = threadIdx.x; q < TS::kHaloNodes; q += blockDim.x) {
      int node[D];
      Vec<T, D> v = Vec<T, D>::zero();
      if (halo_node<D>(q, origin, p.res, node)) {
        const T* g = grid + (b * p.n_nodes + node_index<D>(node, p.res)) * K;
        const T m = g[0];
        if (m > T(0)) {
          Vec<T, D> vhat;
          for (int d = 0; d < D; ++d) vhat[d] = g[1 + d] / m;
          v = apply_boundary<T, D>(node_velocity<T, D>(p, m, vhat), node, p.boundary);
        }
      }
      v.store(tile_v + q * D);
    }
    __syncthreads();

    const int j_end = tile_start[tile + 1];
    for (int j = tile_start[tile] + static_cast<int>(threadIdx.x); j < j_end; j += blockDim.x) {
      const int64_t i = order[j];
      Stencil<T, D> s;
      make_stencil<T, D>(in.x + i * D, p.inv_dx, p.res, s);
      for (int d = 0; d < D; ++d) s.base[d] -= origin[d];
      Vec<T, D> xn, vn;
      Mat<T, D> Cn, Fn;
      g2p<T, D>(pt, s, tile_v, Vec<T, D>::load(in.x + i * D), Mat<T, D>::load(in.F + i * D * D), xn, vn, Cn, Fn);
      xn.store(out.x + i * D);
      vn.store(out.v + i * D);
      Cn.store(out.C + i * D * D);
      Fn.store(out.F + i * D * D);
    }
    __syncthreads();  // before the next tile overwrites tile_v
  }
}

// Backward: grid update + boundary and their VJP at the halo nodes, then
// particle_backward for the particles of each tile. grid: [B * n_nodes][1 + 2D]
// from p2g_kernel<true> (mass, momentum, dL/dv*).
template <typename T, int D>
__global__ void __launch_bounds__(kTileThreads)
    backward_kernel(const StepParams<T> p, const Tiling tl, const GradMask need, const ParticleIn<T> in,
                    const Cotangents<T> gout, const int* __restrict__ order, const int* __restrict__ tile_start,
                    const int* __restrict__ active, const int* __restrict__ n_active, const T* __restrict__ grid,
                    const GradsOut<T> out) {
  using TS = TileShape<D>;
  constexpr int K = 1 + 2 * D;
  TMPM_SHARED_BYTES(smem);
  T* tile_v = reinterpret_cast<T*>(smem);          // [kHaloNodes][D]: v*
  T* tile_gp = tile_v + TS::kHaloNodes * D;        // [kHaloNodes][D]: dL/d momentum
  T* tile_gm = tile_gp + TS::kHaloNodes * D;       // [kHaloNodes]:    dL/d mass
  const StepParams<T> pt = tile_params<T, D>(p);
  const int na = *n_active;
  for (int w = blockIdx.x; w < na; w += gridDim.x) {
    const int tile = active[w];
    const int64_t b = tile / tl.per_batch;
    int origin[D];
    tile_origin<D>(tl, tile % tl.per_batch, origin);
    for (int q = threadIdx.x; q < TS::kHaloNodes; q += blockDim.x) {
      int node[D];
      Vec<T, D> v = Vec<T, D>::zero(), gp = Vec<T, D>::zero();
      T gm = T(0);
      if (halo_node<D>(q, origin, p.res, node)) {
        const T* g = grid + (b * p.n_nodes + node_index<D>(node, p.res)) * K;
        const T m = g[0];
        if (m > T(0)) {
          Vec<T, D> vhat;
          for (int d = 0; d < D; ++d) vhat[d] = g[1 + d] / m;
          const Vec<T, D> vpre = node_velocity<T, D>(p, m, vhat);
          v = apply_boundary<T, D>(vpre, node, p.boundary);
          const Vec<T, D> gvpre = apply_boundary_vjp<T, D>(vpre, node, p.boundary, Vec<T, D>::load(g + 1 + D));
          grid_update_vjp<T, D>(m, vhat, gvpre, gp, gm);
        }
      }
      v.store(tile_v + q * D);
      gp.store(tile_gp + q * D);
      tile_gm[q] = gm;
    }
    __syncthreads();

    const int j_end = tile_start[tile + 1];
    for (int j = tile_start[tile] + static_cast<int>(threadIdx.x); j < j_end; j += blockDim.x) {
      const int64_t i = order[j];
      Stencil<T, D> s;
      make_stencil<T, D>(in.x + i * D, p.inv_dx, p.res, s);
      for (int d = 0; d < D; ++d) s.base[d] -= origin[d];
      ParticleGrads<T, D> g;
      particle_backward<T, D>(pt, need, s, tile_v, tile_gp, tile_gm, Vec<T, D>::load(in.v + i * D),
                              Mat<T, D>::load(in.C + i * D * D), Mat<T, D>::load(in.F + i * D * D), in.mass[i],
                              in.volume[i], in.mu[i], in.lam[i], in.S ? in.S + i * D * D : nullptr, gout.x + i * D,
                              gout.v + i * D, gout.C + i * D * D, gout.F + i * D * D, g);
      if (need.x) g.x.store(out.x + i * D);
      if (need.v) g.v.store(out.v + i * D);
      if (need.C) g.C.store(out.C + i * D * D);
      if (need.F) g.F.store(out.F + i * D * D);
      if (need.mass) out.mass[i] = g.mass;
      if (need.volume) out.volume[i] = g.volume;
      if (need.mu) out.mu[i] = g.mu;
      if (need.lam) out.lam[i] = g.lam;
      if (need.actuation) g.S.store(out.S + i * D * D);
    }
    __syncthreads();  // before the next tile overwrites the shared halo
  }
}

// Only when the out-of-grid check was skipped (CUDA-graph capture or
// TORCHMPM_CUDA_SKIP_GRID_CHECK): out-of-grid particles were never binned, so
// they contributed nothing; their outputs become NaN so the failure is visible.
template <typename T>
struct NanTargets {
  T* ptr[9];
  int width[9];  // values per particle
  int n;
};

template <typename T>
__global__ void __launch_bounds__(kBinThreads)
    nan_out_of_grid_kernel(int64_t n, const int* __restrict__ key, const NanTargets<T> t) {
  const int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= n || key[i] >= 0) return;
  const T nan = std::numeric_limits<T>::quiet_NaN();
  for (int a = 0; a < t.n; ++a)
    for (int c = 0; c < t.width[a]; ++c) t.ptr[a][i * t.width[a] + c] = nan;
}

}  // namespace gpu
}  // namespace torchmpm
