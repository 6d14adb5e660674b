// CUDA kernels of the step with multi-field contact (docs/physics.md,
// "Multi-field contact"), over the tiles of kernels.cuh.
//
// Field k of batch element b is grid e = b K + k of a batch of B K grids: the
// binning (bin_kernel<..., true>) tiles each particle on its field's grid, and
// P2G (p2g_kernel<..., kMoments>) adds the mass moments as D more halo channels.
// A tile of grid e rebuilds each of its halo nodes with every field of b at
// hand (gather_node on each field's tiles, in tile order: every tile that
// rebuilds the node gets the same bits), runs the grid update and the contact
// between fields there (multi_field.h), then the colliders and walls of its own
// field; its particles gather as in g2p_kernel. The backward does the same and
// the VJPs in reverse; a node's shares of reductions (collider gradients,
// impulses, dL/dc_kl) count once, in the tile of the owning field (for dL/dc_kl:
// field k's) that owns the node, summed per tile in node order and over tiles
// in tile order.
#pragma once

#include "kernels.cuh"
#include "torchmpm/multi_field.h"

namespace torchmpm {
namespace gpu {

// The node of grid element b (batch element) with every field's halo sums: the
// fields with mass as NodeFields (velocities after the grid update), each
// one's v_hat, and, with K_CH > 1 + 2 D, its G2P cotangent channels (backward)
// in gvs. own: this tile's field; own_j: its place in f (-1: no mass here);
// owner: the tile of own's grid that owns the node.
template <typename T, int D, int K_CH>
TMPM_HD void gather_field_node(const StepParams<T>& p, const Tiling& tl, const BinView& bins, const T* halo,
                               const FieldContact<T>& fc, int64_t b, int own, const int* node, int moment_at,
                               NodeFields<T, D>& f, Vec<T, D>* vhat, Vec<T, D>* gvs, int& own_j, int& owner) {
  f.n = 0;
  own_j = -1;
  owner = -1;
  for (int k = 0; k < fc.count; ++k) {
    T g[K_CH];
    gather_node<T, D, K_CH>(tl, bins, halo, b * fc.count + k, node, g, k == own ? &owner : nullptr);
    if (!(g[0] > T(0))) continue;
    const int j = f.n++;
    for (int d = 0; d < D; ++d) vhat[j][d] = g[1 + d] / g[0];
    f.id[j] = k;
    f.m[j] = g[0];
    f.v[j] = node_velocity<T, D>(p, vhat[j]);
    f.a[j] = Vec<T, D>::load(g + moment_at);
    if (gvs != nullptr) gvs[j] = Vec<T, D>::load(g + 1 + D);
    if (k == own) own_j = j;
  }
}

// Grid update, contact between fields, colliders, walls and G2P of the particles
// of each tile (g2p_kernel with fields). halo from p2g_kernel<T, D, false, true>.
template <typename T, int D>
__global__ void __launch_bounds__(kTileThreads)
    g2p_fields_kernel(const StepParams<T> p, const Tiling tl, const ParticleIn<T> in, const BinView bins,
                      const T* __restrict__ halo, const StateOut<T> out, const ColliderGradScratch<T> imp,
                      const FieldContact<T> fc) {
  using TS = TileShape<D>;
  using Stage = P2GStage<T, D, false, true>;
  constexpr int H = TS::kHaloNodes;
  TMPM_SHARED_BYTES(smem);
  T* tile_v = reinterpret_cast<T*>(smem);  // [kHaloNodes][D]: v* of this tile's field
  const StepParams<T> pt = tile_params<T, D>(p);
  const int tid = threadIdx.x;
  int ql[D];
  halo_coords<D>(tid, ql);
  const int na = static_cast<int>(bins.flags[2]);
  for (int w = blockIdx.x; w < na; w += gridDim.x) {
    const int tile = bins.active[w];
    int origin[D];
    const int64_t e = tile_origin<D>(tl, tile, origin), b = e / fc.count;
    const int own = static_cast<int>(e % fc.count);
    if (tid < H) {
      int node[D];
      const bool inside = halo_node<D>(origin, ql, p.res, node);
      Vec<T, D> v = Vec<T, D>::zero();
      constexpr int IS = ImpulseLayout::kStride;
      const int NC = p.colliders.count;
      T* imp_node = nullptr;  // this node's impulse shares, when this tile owns it
      if (imp.node != nullptr) zero_node_shares(imp.node, w, NC, H, IS, tid);
      if (inside) {  // outside: no particle reaches the node
        NodeFields<T, D> f;
        Vec<T, D> vhat[kMaxFields];
        int own_j, owner;
        gather_field_node<T, D, Stage::K>(p, tl, bins, halo, fc, b, own, node, Stage::kMomentAt, f, vhat, nullptr,
                                          own_j, owner);
        if (own_j >= 0) {
          contact_fields(fc, f);
          if (imp.node != nullptr && owner == tile) imp_node = imp.node + (int64_t(w) * NC * H + tid) * IS;
          v = node_colliders_and_walls<T, D>(p, b, node, f.v[own_j], f.m[own_j], imp_node, H);
        }
      }
      v.store(tile_v + tid * D);
    }
    __syncthreads();
    g2p_tile<T, D>(p, pt, in, out, bins, imp, w, tile, origin, tile_v, tid, blockDim.x);
    __syncthreads();  // before the next tile overwrites tile_v
  }
}

// Scratch of dL/dc_kl (null pointers: not wanted): node [slot][kHaloNodes][K],
// each owned halo node's dL/dc_{own, l}; tile [slot][K], their sums over the
// tile's nodes in node order (double).
template <typename T>
struct CoefficientGradScratch {
  T* node;
  double* tile;
};

// Backward with fields: the node pass (grid update, contact, colliders, walls)
// and its VJP at the halo nodes, then particle_backward and the mass moments'
// VJP for the particles of each tile. halo from p2g_kernel<T, D, true, true>.
template <typename T, int D>
__global__ void __launch_bounds__(kTileThreads)
    backward_fields_kernel(const StepParams<T> p, const Tiling tl, const GradMask need, const ParticleIn<T> in,
                           const Cotangents<T> gout, const BinView bins, const T* __restrict__ halo,
                           const GradsOut<T> out, const ColliderGradScratch<T> cg, const T* __restrict__ gimp,
                           const FieldContact<T> fc, const CoefficientGradScratch<T> gcs) {
  using TS = TileShape<D>;
  using Stage = P2GStage<T, D, true, true>;
  constexpr int H = TS::kHaloNodes, S = ColliderLayout::kStride;
  const int NC = p.colliders.count, K = fc.count;
  TMPM_SHARED_BYTES(smem);
  T* tile_v = reinterpret_cast<T*>(smem);  // [kHaloNodes][D]: v* of this tile's field
  T* tile_gp = tile_v + H * D;             // [kHaloNodes][D]: dL/d momentum
  T* tile_gm = tile_gp + H * D;            // [kHaloNodes]:    dL/d mass
  T* tile_ga = tile_gm + H;                // [kHaloNodes][D]: dL/d mass moment
  const StepParams<T> pt = tile_params<T, D>(p);
  const int tid = threadIdx.x;
  int ql[D];
  halo_coords<D>(tid, ql);
  int halo_res[D];
  for (int d = 0; d < D; ++d) halo_res[d] = TS::kHalo;
  const int na = static_cast<int>(bins.flags[2]);
  for (int w = blockIdx.x; w < na; w += gridDim.x) {
    const int tile = bins.active[w];
    int origin[D];
    const int64_t e = tile_origin<D>(tl, tile, origin), b = e / K;
    const int own = static_cast<int>(e % K);
    if (tid < H) {
      int node[D];
      const bool inside = halo_node<D>(origin, ql, p.res, node);
      Vec<T, D> v = Vec<T, D>::zero(), gp = Vec<T, D>::zero(), ga = Vec<T, D>::zero();
      T gm = T(0);
      T* cg_node = nullptr;  // this node's collider cotangents, when this tile owns it
      if (cg.node != nullptr) zero_node_shares(cg.node, w, NC, H, S, tid);
      T* gc_node = nullptr;  // this node's dL/dc_{own, l}, when this tile owns it
      if (gcs.node != nullptr)
        for (int l = 0; l < K; ++l) gcs.node[(int64_t(w) * H + tid) * K + l] = T(0);
      if (inside) {
        NodeFields<T, D> f;
        Vec<T, D> vhat[kMaxFields], gvs[kMaxFields];
        int own_j, owner;
        gather_field_node<T, D, Stage::K>(p, tl, bins, halo, fc, b, own, node, Stage::kMomentAt, f, vhat, gvs,
                                          own_j, owner);
        if (own_j >= 0) {
          if (owner == tile) {
            if (cg.node != nullptr) cg_node = cg.node + (int64_t(w) * NC * H + tid) * S;
            if (gcs.node != nullptr) gc_node = gcs.node + (int64_t(w) * H + tid) * K;
          }
          NodeFields<T, D> post;  // after the contact; a node of one field keeps f's velocities
          const Vec<T, D>* v_post = f.v;
          if (f.n >= 2) {
            post = f;
            contact_fields(fc, post);
            v_post = post.v;
          }
          Vec<T, D> g_v[kMaxFields], g_a[kMaxFields];
          T g_m[kMaxFields], gm_impulse = T(0);
          // Every field's colliders and walls, in reverse: the contact's VJP needs the
          // cotangents of all of them; only this tile's field adds to the colliders' gradients.
          for (int j = 0; j < f.n; ++j) {
            const bool mine = j == own_j;
            Vec<T, D> v_j;
            T gmi = T(0);
            g_v[j] = node_colliders_and_walls_vjp<T, D>(
                p, b, node, v_post[j], f.m[j], gvs[j], mine ? cg_node : nullptr,
                gimp != nullptr ? gimp + b * NC * ImpulseLayout::kStride : nullptr, H, v_j, gmi);
            if (mine) v = v_j, gm_impulse = gmi;
            g_m[j] = T(0);
            g_a[j] = Vec<T, D>::zero();
          }
          contact_fields_vjp(fc, f, g_v, g_m, g_a, [&](int k, int l, T gc) {
            if (gc_node != nullptr && k == own) gc_node[l] += gc;
          });
          grid_update_vjp<T, D>(f.m[own_j], vhat[own_j], g_v[own_j], gp, gm);
          gm += gm_impulse + g_m[own_j];
          ga = g_a[own_j];
        }
      }
      v.store(tile_v + tid * D);
      gp.store(tile_gp + tid * D);
      tile_gm[tid] = gm;
      ga.store(tile_ga + tid * D);
    }
    __syncthreads();
    if (cg.tile != nullptr) tile_scratch_sums<T, H, S>(cg, w, NC, tid, blockDim.x);
    if (gcs.tile != nullptr)
      for (int l = tid; l < K; l += blockDim.x) {
        double sum = 0.0;
        for (int q = 0; q < H; ++q) sum += double(gcs.node[(int64_t(w) * H + q) * K + l]);
        gcs.tile[int64_t(w) * K + l] = sum;
      }

    const int j_end = bins.tile_start[tile + 1];
    for (int j = bins.tile_start[tile] + tid; j < j_end; j += blockDim.x) {
      const int64_t i = bins.order[j];
      Stencil<T, D> s;
      make_stencil<T, D>(in.x + i * D, p.inv_dx, p.res, s);
      for (int d = 0; d < D; ++d) s.base[d] -= origin[d];
      ParticleGrads<T, D> g;
      T g_eta = T(0);
      tile_particle_backward<T, D>(pt, need, s, tile_v, tile_gp, tile_gm, in, gout, out, i, g, g_eta);
      if (need.x || need.mass) {
        const T* ga0 = tile_ga + node_index<D>(s.base, halo_res) * D;
        Vec<T, D> g_x = need.x ? g.x : Vec<T, D>::zero();
        T g_m = need.mass ? g.mass : T(0);
        mass_moment_vjp<T, T, D>(
            s, halo_res, p.dx, p.inv_dx, in.mass[i],
            [&](int64_t off, T (&ga)[D]) {
              for (int c = 0; c < D; ++c) ga[c] = ga0[off * D + c];
            },
            g_x, g_m);
        g.x = g_x;
        g.mass = g_m;
      }
      store_particle_grads<T, D>(need, out, i, g, g_eta);
    }
    __syncthreads();  // before the next tile overwrites the shared halo
  }
}

// dL/dc_kl, out [K][K] (entries k < l; the rest untouched): the tile sums of
// backward_fields_kernel over the tiles of field k's grids, batch elements in
// order, tiles in tile order. One thread per (k, l).
template <typename T>
__global__ void __launch_bounds__(kBinThreads)
    coefficient_grad_reduce_kernel(const Tiling tl, const BinView bins, int K, int64_t batch,
                                   const double* __restrict__ tile_sums, T* __restrict__ out) {
  const int64_t i = int64_t(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= int64_t(K) * K) return;
  const int k = static_cast<int>(i / K), l = static_cast<int>(i % K);
  if (l <= k) return;
  double sum = 0.0;
  for (int64_t b = 0; b < batch; ++b) {
    const int64_t t0 = (b * K + k) * tl.per_batch;
    for (int64_t t = t0; t < t0 + tl.per_batch; ++t) {
      const int slot = bins.tile_slot[t];
      if (slot >= 0) sum += tile_sums[int64_t(slot) * K + l];
    }
  }
  out[i] = T(sum);
}

}  // namespace gpu
}  // namespace torchmpm
