// CUDA kernels of one MLS-MPM step (docs/physics.md), forward and backward.
//
// Every formula a particle or a node computes comes from the shared headers
// (csrc/include/torchmpm: make_stencil, stencil_weight, stencil_dpos,
// particle_total_pk1, affine_momentum, affine_contribution, node_velocity,
// apply_boundary(_vjp), g2p, particle_return_map(_vjp), g2p_output_cotangents,
// particle_backward); this
// file only decides where data lives and which thread does what.
//
// Layout of the work. The grid's cells (a cell is named by its lowest stencil
// node, "base") are cut into tiles of kCells^dim cells. All stencil nodes of a
// tile's particles lie in the tile's halo of (kCells + 2)^dim nodes. Particles
// are sorted by tile (a stable radix sort, so by index within a tile). A block
// takes one occupied tile at a time:
//
//   P2G  gather, per tile: the block stages a chunk of its particles in shared
//        memory (stencil, m, m v, G: the stress is computed once per particle),
//        then each thread, owning one halo node, sums N (m, m v + G dpos) over
//        the staged particles in index order. The halo sums go to a per-tile
//        buffer (no atomics, no dense grid to clear).
//   G2P  the block rebuilds its halo's node values by adding the buffers of the
//        (at most 2^dim) occupied tiles whose halos hold each node, in a fixed
//        tile order, applies the grid update and the boundary there
//        (node_velocity, apply_boundary), and every particle gathers from
//        shared memory (g2p). The backward does the same with the grid VJP and
//        particle_backward.
//
// Why this form: it is deterministic (bitwise identical results run to run, as
// the CPU backend; torch.autograd.gradcheck's reentrancy check needs that) and
// it has no atomics in the hot loop. The alternative, scattering with shared-
// memory atomics and flushing halos with global atomics (Gao et al. 2018; Hu et
// al. 2019's block-local storage), does 27 x (dim+1) atomic adds per particle
// whose order, and so rounding, changes run to run; shared-memory float atomic
// adds with the 2-8 way address conflicts of particles sharing a cell serialise.
// The gather pays instead for lanes that skip particles whose stencil misses
// their node (64 node threads x particles, 27/64 useful in 3D), in registers and
// shared memory. The one-thread-per-node gather over global cell lists (the CPU
// form) would re-read every particle record from L2 once per stencil node and
// diverge on the varying cell lengths. Small tiles (2^3 cells in 3D, 4^2 in 2D:
// ~64 particles at 8 resp. 4 per cell) give enough blocks to fill an H100
// already at 64k particles.
#pragma once

#include <cstdint>
#include <limits>

#include "compat.cuh"
#include "io.h"
#include "torchmpm/boundary.h"
#include "torchmpm/colliders.h"
#include "torchmpm/material_step.h"
#include "torchmpm/multi_field.h"
#include "torchmpm/stencil.h"
#include "torchmpm/step_math.h"

namespace torchmpm {
namespace gpu {

constexpr int kBinThreads = 256;  // threads of the per-particle / per-tile binning kernels
constexpr int kTileThreads = 64;  // threads of a tile block: a chunk of particles, one halo node each

template <int D>
struct TileShape {
  static constexpr int kCells = D == 2 ? 4 : 2;  // cells per tile and axis
  static constexpr int kHalo = kCells + 2;       // stencil nodes per tile and axis
  static constexpr int kHaloNodes = D == 2 ? kHalo * kHalo : kHalo * kHalo * kHalo;  // 36 / 64
  static_assert(kHaloNodes <= kTileThreads, "one thread per halo node");
};

// The tiling of one batch element's cells (bases 0 .. R-3 on each axis).
struct Tiling {
  int n[3];       // tiles per axis
  int per_batch;  // tiles per batch element
  int total;      // batch * per_batch
};

// Scratch of the binning (see pipeline.cuh). flags: [0] number of particles
// whose stencil leaves the grid (or whose position is not finite), [1] the
// smallest such flat index (what the CPU reports), [2] number of occupied tiles.
struct BinView {
  const int* tile_start;         // [n_tiles + 1]
  const int* active;             // [n_tiles] occupied tiles; slot s holds tile active[s]
  const int* tile_slot;          // [n_tiles] slot of each tile, -1 when empty
  const int* order;              // [B*N] sorted position -> flat particle index
  const unsigned long long* flags;
};

// Lowest node (= lowest cell) of tile `local` of a batch element, axis 0 slowest.
template <int D>
TMPM_HD void tile_coords(const Tiling& tl, int local, int* tc) {
  for (int d = D - 1; d >= 0; --d) {
    tc[d] = local % tl.n[d];
    local /= tl.n[d];
  }
}

// Batch element and lowest node of (global) tile `tile`.
template <int D>
TMPM_HD int64_t tile_origin(const Tiling& tl, int tile, int* origin) {
  tile_coords<D>(tl, tile % tl.per_batch, origin);
  for (int d = 0; d < D; ++d) origin[d] *= TileShape<D>::kCells;
  return tile / tl.per_batch;
}

// Grid node of halo node ql of the tile at `origin`; false when it lies past the
// grid's upper faces (no particle reaches such a node).
template <int D>
TMPM_HD bool halo_node(const int* origin, const int* ql, const int* res, int* node) {
  bool inside = true;
  for (int d = 0; d < D; ++d) {
    node[d] = origin[d] + ql[d];
    inside = inside && node[d] < res[d];
  }
  return inside;
}

// Local coordinates of halo node q (axis 0 slowest, the order of node_index
// with res = kHalo).
template <int D>
TMPM_HD void halo_coords(int q, int* ql) {
  for (int d = D - 1; d >= 0; --d) {
    ql[d] = q % TileShape<D>::kHalo;
    q /= TileShape<D>::kHalo;
  }
}

// ---------------------------------------------------------------------------
// Binning: tile keys, a histogram, the occupied-tile list; the stable sort and
// the scan of the histogram are cub calls between these kernels.

static __global__ void bin_init_kernel(int n_tiles, int* count, unsigned long long* flags) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i <= n_tiles) count[i] = 0;  // count[n_tiles] stays 0: the scan's total
  if (i == 0) {
    flags[0] = 0ull;
    flags[1] = ~0ull;
    flags[2] = 0ull;
  }
}

// key[i]: tile of particle i (batch offset included), n_tiles when its stencil
// leaves the grid (sorted last, never processed); idx[i] = i; count[tile] += 1.
// kFields: tiles of the field grids (multi-field contact), particle i in grid
// (i / N) n_fields + field[i] of the batch of grids tl tiles; else field is unread.
template <typename T, int D, bool kFields>
__global__ void __launch_bounds__(kBinThreads)
    bin_kernel(const StepParams<T> p, const Tiling tl, const T* __restrict__ x, int* __restrict__ count,
               unsigned* __restrict__ key, int* __restrict__ idx, unsigned long long* __restrict__ flags,
               const int32_t* __restrict__ field, int n_fields) {
  const int64_t n = p.batch * p.n_particles;
  const int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  int k = -1;  // tile to count, -1: none
  if (i < n) {
    Stencil<T, D> s;
    if (make_stencil<T, D>(x + i * D, p.inv_dx, p.res, s)) {
      int tc[D];
      for (int d = 0; d < D; ++d) tc[d] = s.base[d] / TileShape<D>::kCells;
      int64_t grid = i / p.n_particles;
      if constexpr (kFields) grid = grid * n_fields + field[i];
      k = static_cast<int>(grid * tl.per_batch + node_index<D>(tc, tl.n));
    } else {
      atomicAdd(&flags[0], 1ull);
      atomicMin(&flags[1], static_cast<unsigned long long>(i));
    }
    key[i] = k >= 0 ? static_cast<unsigned>(k) : static_cast<unsigned>(tl.total);
    idx[i] = static_cast<int>(i);
  }
#if defined(__CUDA_ARCH__)
  // Warp-aggregated increment: particles usually arrive in spatial order, so a
  // warp's lanes share a few tiles; one atomic per distinct tile. Every lane of
  // every warp gets here (no early exit above; the launch uses whole warps), as
  // the full-mask intrinsics require. Counts are order-independent.
  const unsigned peers = __match_any_sync(0xffffffffu, k);
  if (k >= 0 && (threadIdx.x & 31) == __ffs(peers) - 1) atomicAdd(&count[k], __popc(peers));
#else
  if (k >= 0) atomicAdd(&count[k], 1);
#endif
}

// The occupied tiles, in no particular order (the slot only names a halo
// buffer; every sum over tiles runs in tile order).
static __global__ void bin_tiles_kernel(int n_tiles, const int* __restrict__ count, int* __restrict__ active,
                                        int* __restrict__ tile_slot, unsigned long long* __restrict__ flags) {
  const int t = blockIdx.x * blockDim.x + threadIdx.x;
  if (t >= n_tiles) return;
  int slot = -1;
  if (count[t] > 0) {
    slot = static_cast<int>(atomicAdd(&flags[2], 1ull));
    active[slot] = t;
  }
  tile_slot[t] = slot;
}

// The tile kernels loop over the occupied tiles, blocks striding through the
// list (one tile per block when the host knows the count).

// P2G (docs/physics.md steps 1-4) of every occupied tile into its halo buffer
// halo[slot][c][q], c < K, q < kHaloNodes: c = 0 mass, 1..D momentum; with
// kBackward also 1+D..2D: the cotangent of the grid velocity v* from G2P's
// output cotangents, dL/dv*_i = sum_p N (gv_tot + 4/dx^2 gC_tot dpos), which
// needs only the particle inputs and output cotangents, like P2G itself.
// A staged particle: its stencil (base relative to the tile) and m, m v, G
// [, gv_tot, 4/dx^2 gC_tot], padded to 16-byte multiples so that the node loop
// reads them with vector loads (they are read once per halo node).
template <typename T, int D>
struct alignas(16) StagedStencil {
  Stencil<T, D> s;
};

// kMoments (multi-field contact): D channels more, the mass moment
// a_i = sum_p N m dpos (multi_field.h), after the others.
template <typename T, int D, bool kBackward, bool kMoments = false>
struct P2GStage {
  static constexpr int kMomentAt = kBackward ? 1 + 2 * D : 1 + D;
  static constexpr int K = kMomentAt + (kMoments ? D : 0);
  static constexpr int kRecUsed = 1 + D + D * D + (kBackward ? D + D * D : 0);
  static constexpr int kPer16 = 16 / sizeof(T);
  static constexpr int kRec = (kRecUsed + kPer16 - 1) / kPer16 * kPer16;
  static constexpr size_t kStencilBytes = sizeof(StagedStencil<T, D>) * kTileThreads;
  static constexpr size_t kBytes = kStencilBytes + sizeof(T) * kRec * kTileThreads;
};

template <typename T, int D, bool kBackward, bool kMoments = false>
__global__ void __launch_bounds__(kTileThreads)
    p2g_kernel(const StepParams<T> p, const Tiling tl, const ParticleIn<T> in, const Cotangents<T> gout,
               const BinView bins, T* __restrict__ halo) {
  using TS = TileShape<D>;
  using Stage = P2GStage<T, D, kBackward, kMoments>;
  constexpr int K = Stage::K, R = Stage::kRec, H = TS::kHaloNodes;
  TMPM_SHARED_BYTES(smem);
  StagedStencil<T, D>* st = reinterpret_cast<StagedStencil<T, D>*>(smem);  // [kTileThreads]
  T* rec = reinterpret_cast<T*>(smem + Stage::kStencilBytes);                // [kTileThreads][R]
  const int tid = threadIdx.x;
  int ql[D];
  halo_coords<D>(tid, ql);
  const T c4 = T(4) * p.inv_dx * p.inv_dx;
  const int na = static_cast<int>(bins.flags[2]);
  for (int w = blockIdx.x; w < na; w += gridDim.x) {
    const int tile = bins.active[w];
    int origin[D];
    tile_origin<D>(tl, tile, origin);
    T acc[K];
    for (int c = 0; c < K; ++c) acc[c] = T(0);
    const int j_end = bins.tile_start[tile + 1];
    for (int j0 = bins.tile_start[tile]; j0 < j_end; j0 += kTileThreads) {
      const int j = j0 + tid;
      if (j < j_end) {
        const int64_t i = bins.order[j];
        Stencil<T, D> s;
        make_stencil<T, D>(in.x + i * D, p.inv_dx, p.res, s);  // succeeds: binned particles are in the grid
        for (int d = 0; d < D; ++d) s.base[d] -= origin[d];   // relative to the tile: in [0, kCells)
        st[tid].s = s;
        const Mat<T, D> F = Mat<T, D>::load(in.F + i * D * D);
        const Mat<T, D> C = Mat<T, D>::load(in.C + i * D * D);
        const T m = in.mass[i];
        const Mat<T, D> P = particle_total_pk1<T, D>(p, in, i, F);
        Mat<T, D> G = affine_momentum<T, D>(p, P, F, C, m, in.volume[i]);
        if (p.has_viscosity) add_viscous_momentum<T, T, D>(p, F, C, in.volume[i], in.viscosity[i], G);
        T* r = rec + tid * R;
        r[0] = m;
        for (int d = 0; d < D; ++d) r[1 + d] = m * in.v[i * D + d];
        G.store(r + 1 + D);
        if constexpr (kBackward) {
          Vec<T, D> gv_tot;
          Mat<T, D> gC_tot;
          g2p_output_cotangents<T, D>(p, F, gout.x + i * D, gout.v + i * D, gout.C + i * D * D,
                                      gout.F + i * D * D, gv_tot, gC_tot);
          gv_tot.store(r + 1 + D + D * D);
          (c4 * gC_tot).store(r + 1 + 2 * D + D * D);
        }
      }
      __syncthreads();
      if (tid < H) {
        const int n_here = j_end - j0 < kTileThreads ? j_end - j0 : kTileThreads;
        for (int jj = 0; jj < n_here; ++jj) {
          const Stencil<T, D>& s = st[jj].s;
          int o[D];
          bool reach = true;
          for (int d = 0; d < D; ++d) {
            o[d] = ql[d] - s.base[d];
            reach = reach && o[d] >= 0 && o[d] <= 2;
          }
          if (!reach) continue;
          const T* r = rec + jj * R;
          const T nw = stencil_weight(s, o);
          const Vec<T, D> dpos = stencil_dpos(s, o, p.dx);
          const Vec<T, D> mom = affine_contribution<T, D>(nw, r + 1, r + 1 + D, dpos);
          acc[0] += nw * r[0];
          for (int d = 0; d < D; ++d) acc[1 + d] += mom[d];
          if constexpr (kBackward) {
            const Vec<T, D> gvs = affine_contribution<T, D>(nw, r + 1 + D + D * D, r + 1 + 2 * D + D * D, dpos);
            for (int d = 0; d < D; ++d) acc[1 + D + d] += gvs[d];
          }
          if constexpr (kMoments) {
            const Vec<T, D> am = mass_moment_contribution<T, D>(nw, r[0], dpos);
            for (int d = 0; d < D; ++d) acc[Stage::kMomentAt + d] += am[d];
          }
        }
      }
      __syncthreads();  // before the next chunk overwrites the stage
    }
    if (tid < H)
      for (int c = 0; c < K; ++c) halo[(int64_t(w) * K + c) * H + tid] = acc[c];
  }
}

// Node (global coordinates `node`, in the grid) of batch element b: the sum of
// the halo buffers of the occupied tiles whose halos contain it, in tile order
// (so every tile rebuilding the node gets the same bits). With `first` non-null,
// also the first of those tiles: the node's owner, the one tile that counts it
// in a reduction over nodes.
template <typename T, int D, int K>
TMPM_HD void gather_node(const Tiling& tl, const BinView& bins, const T* halo, int64_t b, const int* node, T* out,
                         int* first = nullptr) {
  using TS = TileShape<D>;
  constexpr int H = TS::kHaloNodes;
  int halo_res[D];
  for (int d = 0; d < D; ++d) halo_res[d] = TS::kHalo;
  for (int c = 0; c < K; ++c) out[c] = T(0);
  for (int e = 0; e < (1 << D); ++e) {  // tile floor(node / kCells) - 1 + e_d per axis
    int t[D], ql[D];
    bool ok = true;
    for (int d = 0; d < D; ++d) {
      t[d] = node[d] / TS::kCells - 1 + ((e >> (D - 1 - d)) & 1);
      ql[d] = node[d] - t[d] * TS::kCells;
      ok = ok && t[d] >= 0 && t[d] < tl.n[d] && ql[d] <= TS::kHalo - 1;
    }
    if (!ok) continue;
    const int tile = static_cast<int>(b * tl.per_batch + node_index<D>(t, tl.n));
    const int slot = bins.tile_slot[tile];
    if (slot < 0) continue;
    if (first != nullptr && *first < 0) *first = tile;
    const T* src = halo + int64_t(slot) * K * H + node_index<D>(ql, halo_res);
    for (int c = 0; c < K; ++c) out[c] += src[c * H];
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

// Scratch of the collider gradients of a backward, or of the colliders'
// impulses in a forward (null pointers: none needed). node:
// [slot][count][kHaloNodes][stride], each owned halo node's share (the
// cotangents of every collider's (t, Q, u, w): stride kStride; the impulses:
// ImpulseLayout::kStride); tile: [slot][count][stride], their sums over the
// tile's nodes in node order (double).
template <typename T>
struct ColliderGradScratch {
  T* node;
  double* tile;
};

// Sums of the owned halo nodes' shares of scratch `sc` ([slot][count][H][S])
// per tile w, in node order (the whole block, after the halo pass).
template <typename T, int H, int S>
TMPM_HD void tile_scratch_sums(const ColliderGradScratch<T>& sc, int w, int count, int tid, int threads) {
  for (int i = tid; i < count * S; i += threads) {
    const T* src = sc.node + (int64_t(w) * count + i / S) * H * S + i % S;
    double sum = 0.0;
    for (int q = 0; q < H; ++q) sum += double(src[q * S]);
    sc.tile[int64_t(w) * count * S + i] = sum;
  }
}

// Zeroes the shares of halo node `tid` of tile w in scratch rows [slot][count][H][S] (the node pass writes
// only the nodes it owns; the tile sums read them all).
template <typename T>
TMPM_HD void zero_node_shares(T* scratch, int w, int count, int H, int S, int tid) {
  T* row = scratch + (int64_t(w) * count * H + tid) * S;
  for (int k = 0; k < count; ++k)
    for (int f = 0; f < S; ++f) row[int64_t(k) * H * S + f] = T(0);
}

// A node's velocity after the colliders and the walls (steps 5-6 after the grid update), from v, the velocity
// after the grid update, of a field (or the grid) of mass m at node `node` of batch element b; imp_node: this
// node's impulse shares [count][H][ImpulseLayout::kStride] (null: none summed here).
template <typename T, int D>
TMPM_HD Vec<T, D> node_colliders_and_walls(const StepParams<T>& p, int64_t b, const int* node, Vec<T, D> v, T m,
                                           T* imp_node, int H) {
  const int NC = p.colliders.count;
  if (NC > 0) {
    constexpr int IS = ImpulseLayout::kStride;
    const ColliderLoader<T, D> get{p.colliders, b};
    const Vec<T, D> xi = node_position<T, D>(node, p.dx);
    if (imp_node == nullptr)
      v = apply_colliders<T, D>(NC, get, xi, v);
    else
      v = apply_colliders_impulse<T, D>(NC, get, xi, v, m, [&](int k) { return imp_node + int64_t(k) * H * IS; });
  }
  return apply_boundary<T, D>(v, node, p.boundary);
}

// The VJP of node_colliders_and_walls for the cotangent g_out of its result, at velocity vc: returns the
// cotangent of vc, sets v_out (the result) and adds the impulses' share of dL/dm into gm_impulse; the
// colliders' cotangents go to cg_row ([count][H][kStride], null: not wanted); gimp_b: the impulses'
// cotangents of batch element b (null: none).
template <typename T, int D>
TMPM_HD Vec<T, D> node_colliders_and_walls_vjp(const StepParams<T>& p, int64_t b, const int* node,
                                               const Vec<T, D>& vc, T m, const Vec<T, D>& g_out, T* cg_row,
                                               const T* gimp_b, int H, Vec<T, D>& v_out, T& gm_impulse) {
  constexpr int S = ColliderLayout::kStride;
  const int NC = p.colliders.count;
  const Vec<T, D> xi = node_position<T, D>(node, p.dx);
  const ColliderLoader<T, D> get{p.colliders, b};
  Vec<T, D> vcol = vc;
  if (NC > 0) vcol = apply_colliders<T, D>(NC, get, xi, vc);
  v_out = apply_boundary<T, D>(vcol, node, p.boundary);
  Vec<T, D> gvc = apply_boundary_vjp<T, D>(vcol, node, p.boundary, g_out);
  auto sink = [&](int k, const ColliderGrad<T, D>& c) { add_collider_grad(cg_row + int64_t(k) * H * S, c); };
  if (NC > 0 && gimp_b != nullptr)
    gvc = apply_colliders_impulse_vjp<T, D>(NC, get, xi, vc, gvc, cg_row != nullptr, sink, gimp_b, m, gm_impulse);
  else if (NC > 0)
    gvc = apply_colliders_vjp<T, D>(NC, get, xi, vc, gvc, cg_row != nullptr, sink);
  return gvc;
}

// G2P (step 7) and the return map of particle i from the tile's shared velocities tile_v (origin: the tile's
// first node; pt: tile_params).
template <typename T, int D>
TMPM_HD void tile_particle_g2p(const StepParams<T>& p, const StepParams<T>& pt, const ParticleIn<T>& in,
                               const StateOut<T>& out, const int* origin, const T* tile_v, int64_t i) {
  Stencil<T, D> s;
  make_stencil<T, D>(in.x + i * D, p.inv_dx, p.res, s);
  for (int d = 0; d < D; ++d) s.base[d] -= origin[d];
  Vec<T, D> xn, vn;
  Mat<T, D> Cn, Fn;
  g2p<T, D>(pt, s, tile_v, Vec<T, D>::load(in.x + i * D), Mat<T, D>::load(in.F + i * D * D), xn, vn, Cn, Fn);
  if (uses_material_path(p)) particle_return_map<T, D>(p, in, i, Fn, out.F_trial, out.Jp);
  xn.store(out.x + i * D);
  vn.store(out.v + i * D);
  Cn.store(out.C + i * D * D);
  Fn.store(out.F + i * D * D);
}

// After a tile's node pass (and the block's barrier): the tile's impulse sums (imp.tile null: none), then
// G2P of its particles, thread tid of `threads`.
template <typename T, int D>
TMPM_HD void g2p_tile(const StepParams<T>& p, const StepParams<T>& pt, const ParticleIn<T>& in,
                      const StateOut<T>& out, const BinView& bins, const ColliderGradScratch<T>& imp, int w,
                      int tile, const int* origin, const T* tile_v, int tid, int threads) {
  if (imp.tile != nullptr)
    tile_scratch_sums<T, TileShape<D>::kHaloNodes, ImpulseLayout::kStride>(imp, w, p.colliders.count, tid,
                                                                           threads);
  const int j_end = bins.tile_start[tile + 1];
  for (int j = bins.tile_start[tile] + tid; j < j_end; j += threads)
    tile_particle_g2p<T, D>(p, pt, in, out, origin, tile_v, bins.order[j]);
}

// The particle backward of particle i from the tile's shared halo (tile_v, tile_gp, tile_gm), with its
// stencil s relative to the tile's origin: its gradients g and dL/d eta.
template <typename T, int D>
TMPM_HD void tile_particle_backward(const StepParams<T>& pt, const GradMask& need, const Stencil<T, D>& s,
                                    const T* tile_v, const T* tile_gp, const T* tile_gm, const ParticleIn<T>& in,
                                    const Cotangents<T>& gout, const GradsOut<T>& out, int64_t i,
                                    ParticleGrads<T, D>& g, T& g_eta) {
  const MaterialGradArrays<T> ga{out.mu, out.lam, out.plastic, out.Jp};
  if (pt.has_viscosity)
    particle_backward<T, D, true>(pt, need, s, tile_v, tile_gp, tile_gm, in, i, gout.x + i * D, gout.v + i * D,
                                  gout.C + i * D * D, gout.F + i * D * D, ga, g, g_eta);
  else
    particle_backward<T, D, false>(pt, need, s, tile_v, tile_gp, tile_gm, in, i, gout.x + i * D, gout.v + i * D,
                                   gout.C + i * D * D, gout.F + i * D * D, ga, g, g_eta);
}

// Stores particle i's gradients (the ones wanted).
template <typename T, int D>
TMPM_HD void store_particle_grads(const GradMask& need, const GradsOut<T>& out, int64_t i,
                                  const ParticleGrads<T, D>& g, T g_eta) {
  if (need.x) g.x.store(out.x + i * D);
  if (need.v) g.v.store(out.v + i * D);
  if (need.C) g.C.store(out.C + i * D * D);
  if (need.F) g.F.store(out.F + i * D * D);
  if (need.mass) out.mass[i] = g.mass;
  if (need.volume) out.volume[i] = g.volume;
  if (need.mu) out.mu[i] = g.mu;
  if (need.lam) out.lam[i] = g.lam;
  if (need.actuation) g.S.store(out.S + i * D * D);
  if (need.viscosity) out.viscosity[i] = g_eta;
}

// Grid update + boundary + G2P (steps 5-7) of the particles of each tile. With
// imp.node, also the impulses the colliders receive, per owned node and per
// tile (summed over the tiles by collider_grad_reduce_kernel).
template <typename T, int D>
__global__ void __launch_bounds__(kTileThreads)
    g2p_kernel(const StepParams<T> p, const Tiling tl, const ParticleIn<T> in, const BinView bins,
               const T* __restrict__ halo, const StateOut<T> out, const ColliderGradScratch<T> imp) {
  using TS = TileShape<D>;
  constexpr int K = 1 + D, H = TS::kHaloNodes;
  TMPM_SHARED_BYTES(smem);
  T* tile_v = reinterpret_cast<T*>(smem);  // [kHaloNodes][D]: v*
  const StepParams<T> pt = tile_params<T, D>(p);
  const int tid = threadIdx.x;
  int ql[D];
  halo_coords<D>(tid, ql);
  const int na = static_cast<int>(bins.flags[2]);
  for (int w = blockIdx.x; w < na; w += gridDim.x) {
    const int tile = bins.active[w];
    int origin[D];
    const int64_t b = tile_origin<D>(tl, tile, origin);
    if (tid < H) {
      int node[D];
      const bool inside = halo_node<D>(origin, ql, p.res, node);
      Vec<T, D> v = Vec<T, D>::zero();
      constexpr int IS = ImpulseLayout::kStride;
      const int NC = p.colliders.count;
      T* imp_node = nullptr;  // this node's impulse shares, when this tile owns it
      if (imp.node != nullptr) zero_node_shares(imp.node, w, NC, H, IS, tid);
      if (inside) {  // outside: no particle reaches the node
        T g[K];
        int owner = -1;
        gather_node<T, D, K>(tl, bins, halo, b, node, g, &owner);
        if (imp.node != nullptr && owner == tile) imp_node = imp.node + (int64_t(w) * NC * H + tid) * IS;
        const T m = g[0];
        if (m > T(0)) {
          Vec<T, D> vhat;
          for (int d = 0; d < D; ++d) vhat[d] = g[1 + d] / m;
          v = node_colliders_and_walls<T, D>(p, b, node, node_velocity<T, D>(p, vhat), m, imp_node, H);
        }
      }
      v.store(tile_v + tid * D);
    }
    __syncthreads();
    g2p_tile<T, D>(p, pt, in, out, bins, imp, w, tile, origin, tile_v, tid, blockDim.x);
    __syncthreads();  // before the next tile overwrites tile_v
  }
}

// Backward: grid update, colliders and walls and their VJP at the halo nodes,
// then particle_backward for the particles of each tile. halo from
// p2g_kernel<true>. Collider gradients: every node counts once, in the tile that
// owns it (gather_node), summed per tile in node order (then over tiles in tile
// order by collider_grad_reduce_kernel): deterministic, no atomics.
template <typename T, int D>
__global__ void __launch_bounds__(kTileThreads)
    backward_kernel(const StepParams<T> p, const Tiling tl, const GradMask need, const ParticleIn<T> in,
                    const Cotangents<T> gout, const BinView bins, const T* __restrict__ halo,
                    const GradsOut<T> out, const ColliderGradScratch<T> cg, const T* __restrict__ gimp) {
  using TS = TileShape<D>;
  constexpr int K = 1 + 2 * D, H = TS::kHaloNodes, S = ColliderLayout::kStride;
  const int NC = p.colliders.count;
  TMPM_SHARED_BYTES(smem);
  T* tile_v = reinterpret_cast<T*>(smem);  // [kHaloNodes][D]: v*
  T* tile_gp = tile_v + H * D;             // [kHaloNodes][D]: dL/d momentum
  T* tile_gm = tile_gp + H * D;            // [kHaloNodes]:    dL/d mass
  const StepParams<T> pt = tile_params<T, D>(p);
  const int tid = threadIdx.x;
  int ql[D];
  halo_coords<D>(tid, ql);
  const int na = static_cast<int>(bins.flags[2]);
  for (int w = blockIdx.x; w < na; w += gridDim.x) {
    const int tile = bins.active[w];
    int origin[D];
    const int64_t b = tile_origin<D>(tl, tile, origin);
    if (tid < H) {
      int node[D];
      const bool inside = halo_node<D>(origin, ql, p.res, node);
      Vec<T, D> v = Vec<T, D>::zero(), gp = Vec<T, D>::zero();
      T gm = T(0);
      T* cg_node = nullptr;  // this node's collider cotangents, when this tile owns it
      if (cg.node != nullptr) zero_node_shares(cg.node, w, NC, H, S, tid);
      if (inside) {
        T g[K];
        int owner = -1;
        gather_node<T, D, K>(tl, bins, halo, b, node, g, &owner);
        if (cg.node != nullptr && owner == tile) cg_node = cg.node + (int64_t(w) * NC * H + tid) * S;
        const T m = g[0];
        if (m > T(0)) {
          Vec<T, D> vhat;
          for (int d = 0; d < D; ++d) vhat[d] = g[1 + d] / m;
          T gm_impulse = T(0);
          const Vec<T, D> gvpre = node_colliders_and_walls_vjp<T, D>(
              p, b, node, node_velocity<T, D>(p, vhat), m, Vec<T, D>::load(g + 1 + D), cg_node,
              gimp != nullptr ? gimp + b * NC * ImpulseLayout::kStride : nullptr, H, v, gm_impulse);
          grid_update_vjp<T, D>(m, vhat, gvpre, gp, gm);
          gm += gm_impulse;
        }
      }
      v.store(tile_v + tid * D);
      gp.store(tile_gp + tid * D);
      tile_gm[tid] = gm;
    }
    __syncthreads();
    if (cg.tile != nullptr) tile_scratch_sums<T, H, S>(cg, w, NC, tid, blockDim.x);

    const int j_end = bins.tile_start[tile + 1];
    for (int j = bins.tile_start[tile] + tid; j < j_end; j += blockDim.x) {
      const int64_t i = bins.order[j];
      Stencil<T, D> s;
      make_stencil<T, D>(in.x + i * D, p.inv_dx, p.res, s);
      for (int d = 0; d < D; ++d) s.base[d] -= origin[d];
      ParticleGrads<T, D> g;
      T g_eta = T(0);
      tile_particle_backward<T, D>(pt, need, s, tile_v, tile_gp, tile_gm, in, gout, out, i, g, g_eta);
      store_particle_grads<T, D>(need, out, i, g, g_eta);
    }
    __syncthreads();  // before the next tile overwrites the shared halo
  }
}

// The collider gradients (stride kStride) or impulses (ImpulseLayout::kStride)
// out[pb][k][f] (pb < param_batch; 1: summed over the batch): the tile sums of
// backward_kernel or g2p_kernel added in tile order. One thread per (pb, k, f).
template <typename T>
__global__ void __launch_bounds__(kBinThreads)
    collider_grad_reduce_kernel(const Tiling tl, const BinView bins, int count, int S, int64_t param_batch,
                                int64_t batch, const double* __restrict__ tile_sums, T* __restrict__ out) {
  const int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= param_batch * count * S) return;
  const int64_t pb = i / (count * S), k = (i / S) % count, f = i % S;
  const int64_t b0 = param_batch == 1 ? 0 : pb, b1 = param_batch == 1 ? batch : pb + 1;
  double sum = 0.0;
  for (int64_t t = b0 * tl.per_batch; t < b1 * tl.per_batch; ++t) {
    const int slot = bins.tile_slot[t];
    if (slot >= 0) sum += tile_sums[(int64_t(slot) * count + k) * S + f];
  }
  out[i] = T(sum);
}

// The backward's first pass on the material path, one thread per particle:
// dL/dF* into gF_star and the return maps' parameter cotangents into out
// (particle_return_map_vjp); the backward kernel then reads gF_star as dL/dF.
template <typename T, int D>
__global__ void __launch_bounds__(kBinThreads)
    return_map_backward_kernel(const StepParams<T> p, const GradMask need, const ParticleIn<T> in,
                               const T* __restrict__ F_trial, const Cotangents<T> gout, T* __restrict__ gF_star,
                               const GradsOut<T> out) {
  const int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= p.batch * p.n_particles) return;
  particle_return_map_vjp<T, D>(p, need, in, i, F_trial, gout.F, gout.Jp, gF_star,
                                MaterialGradArrays<T>{out.mu, out.lam, out.plastic, out.Jp});
}

// Only when the out-of-grid check was skipped (CUDA-graph capture or
// TORCHMPM_CUDA_SKIP_GRID_CHECK): out-of-grid particles were never binned, so
// they contributed nothing; their outputs become NaN so the failure is visible.
template <typename T>
struct NanTargets {
  T* ptr[12];
  int width[12];  // values per particle
  int n;
};

template <typename T>
__global__ void __launch_bounds__(kBinThreads)
    nan_out_of_grid_kernel(int64_t n, unsigned bad_key, const unsigned* __restrict__ key, const NanTargets<T> t) {
  const int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= n || key[i] != bad_key) return;
  const T nan = std::numeric_limits<T>::quiet_NaN();
  for (int a = 0; a < t.n; ++a)
    for (int c = 0; c < t.width[a]; ++c) t.ptr[a][i * t.width[a] + c] = nan;
}

}  // namespace gpu
}  // namespace torchmpm
