// Host side of one CUDA step: scratch buffers and the kernel sequence.
//
// Templated on `Dev`, the thing that launches kernels, sorts, scans and
// copies: CudaDev (cuda_dev.cuh) on a GPU, and a std::thread emulation in
// .ci/cuda_emu that runs the very same sequence and kernels on the CPU.
//
// Dev must provide:
//   void launch(kernel, unsigned grid, unsigned block, size_t smem, args...);
//   void exclusive_scan(const int* in, int* out, int n, const at::TensorOptions& opts);
//   void sort_pairs(const unsigned* keys_in, unsigned* keys_out, const int* vals_in, int* vals_out, int n,
//                   int end_bit, const at::TensorOptions& opts);   // stable, keys < 2^end_bit
//   bool grid_check_enabled();                 // false: skip the out-of-grid sync
//   void copy_to_host(void* dst, const void* src, size_t bytes);  // synchronising
//   unsigned max_tile_blocks();                // blocks of a tile kernel when the tile count is unknown
#pragma once

#include <ATen/core/Tensor.h>
#include <ATen/ops/empty.h>
#include <c10/util/Exception.h>

#include <algorithm>
#include <climits>
#include <cstdint>

#include "../step_host.h"
#include "kernels.cuh"

namespace torchmpm {
namespace gpu {

template <int D>
Tiling make_tiling(const int* res, int64_t batch) {
  Tiling tl{};
  int64_t per_batch = 1;
  for (int d = 0; d < 3; ++d) {
    tl.n[d] = d < D ? (res[d] - 2 + TileShape<D>::kCells - 1) / TileShape<D>::kCells : 1;
    per_batch *= tl.n[d];
  }
  TORCH_CHECK(per_batch * batch < INT_MAX / 2, "torchmpm: grid too large for the CUDA kernels (", per_batch * batch,
              " tiles)");
  tl.per_batch = static_cast<int>(per_batch);
  tl.total = static_cast<int>(per_batch * batch);
  return tl;
}

inline unsigned blocks_for(int64_t n, int threads) { return static_cast<unsigned>((n + threads - 1) / threads); }

// Binning scratch: int32 arrays in one allocation, the flags in another.
struct Bins {
  at::Tensor ints_t, flags_t;
  int* count;        // [n_tiles + 1] particles per tile
  int* tile_start;   // [n_tiles + 1] exclusive scan of count
  int* active;       // [n_tiles]     occupied tiles
  int* tile_slot;    // [n_tiles]     their slots, -1 when empty
  unsigned* key;     // [B*N] tile of each particle, n_tiles when out of the grid
  unsigned* key_sorted;
  int* idx;          // [B*N] 0 .. B*N-1
  int* order;        // [B*N] sorted position -> flat particle index (stable: by index within a tile)
  unsigned long long* flags;  // [3] out-of-grid count, first out-of-grid index, occupied tiles
  int64_t n_slots;   // occupied tiles when known on the host, else an upper bound
  bool checked;      // whether the out-of-grid check ran (and passed)
  BinView view() const { return BinView{tile_start, active, tile_slot, order, flags}; }
};

// field (non-null, with fields): particle i goes to grid (i / N) n_fields + field[i]
// of tl's batch of grids (multi-field contact).
template <typename T, int D, typename Dev>
Bins bin_particles(Dev& dev, const StepParams<T>& p, const StepArgs& a, const Tiling& tl, const T* x,
                   const at::TensorOptions& opts, const int32_t* field = nullptr, int n_fields = 1) {
  const int64_t n = p.batch * p.n_particles;
  const int64_t nt = tl.total;
  Bins b;
  b.ints_t = at::empty({2 * (nt + 1) + 2 * nt + 4 * n}, opts.dtype(at::kInt));
  b.flags_t = at::empty({3}, opts.dtype(at::kLong));
  b.count = b.ints_t.data_ptr<int>();
  b.tile_start = b.count + (nt + 1);
  b.active = b.tile_start + (nt + 1);
  b.tile_slot = b.active + nt;
  b.key = reinterpret_cast<unsigned*>(b.tile_slot + nt);
  b.key_sorted = b.key + n;
  b.idx = reinterpret_cast<int*>(b.key_sorted + n);
  b.order = b.idx + n;
  b.flags = reinterpret_cast<unsigned long long*>(b.flags_t.data_ptr<int64_t>());

  dev.launch(bin_init_kernel, blocks_for(nt + 1, kBinThreads), kBinThreads, 0, static_cast<int>(nt), b.count,
             b.flags);
  if (field != nullptr)
    dev.launch(bin_kernel<T, D, true>, blocks_for(n, kBinThreads), kBinThreads, 0, p, tl, x, b.count, b.key, b.idx,
               b.flags, field, n_fields);
  else
    dev.launch(bin_kernel<T, D, false>, blocks_for(n, kBinThreads), kBinThreads, 0, p, tl, x, b.count, b.key, b.idx,
               b.flags, field, n_fields);
  dev.exclusive_scan(b.count, b.tile_start, static_cast<int>(nt + 1), opts);
  dev.launch(bin_tiles_kernel, blocks_for(nt, kBinThreads), kBinThreads, 0, static_cast<int>(nt), b.count, b.active,
             b.tile_slot, b.flags);
  int end_bit = 1;
  while (end_bit < 32 && (int64_t(1) << end_bit) <= nt) ++end_bit;  // keys are 0 .. nt
  dev.sort_pairs(b.key, b.key_sorted, b.idx, b.order, static_cast<int>(n), end_bit, opts);

  b.checked = dev.grid_check_enabled();
  b.n_slots = std::max<int64_t>(1, std::min(nt, n));
  if (b.checked) {
    // The one host synchronisation of a step: the out-of-grid error must be
    // raised here, with the CPU's message, and only the device knows the count.
    // The same copy brings the number of occupied tiles, which sizes the halo
    // buffers and the tile kernels' grids exactly. It sits right after the
    // (short) binning kernels so that the host goes back to queueing work while
    // P2G/G2P run. Skipped under CUDA-graph capture and with
    // TORCHMPM_CUDA_SKIP_GRID_CHECK=1: out-of-grid particles then get NaN outputs
    // (nan_out_of_grid_kernel) and the buffers are sized for the worst case.
    unsigned long long h[3] = {0, 0, 0};
    dev.copy_to_host(h, b.flags, sizeof(h));
    TORCH_CHECK_VALUE(h[0] == 0, out_of_grid_message(static_cast<int64_t>(h[0]), static_cast<int64_t>(h[1]),
                                                     p.n_particles, a.grid_res));
    b.n_slots = std::max<int64_t>(1, static_cast<int64_t>(h[2]));
  }
  return b;
}

template <typename Dev>
unsigned tile_blocks(Dev& dev, const Bins& b) {
  return b.checked ? static_cast<unsigned>(b.n_slots)
                   : std::min<unsigned>(static_cast<unsigned>(b.n_slots), dev.max_tile_blocks());
}

template <typename T>
void add_nan_target(NanTargets<T>& t, T* ptr, int width) {
  if (ptr == nullptr) return;
  t.ptr[t.n] = ptr;
  t.width[t.n] = width;
  ++t.n;
}

// Without the out-of-grid check: NaN for the outputs of the particles that were
// never binned (nan_out_of_grid_kernel).
template <typename T, int D, typename Dev>
void nan_forward_outputs(Dev& dev, const StateOut<T>& out, int64_t n, const Tiling& tl, const Bins& b) {
  NanTargets<T> t{};
  add_nan_target(t, out.x, D);
  add_nan_target(t, out.v, D);
  add_nan_target(t, out.C, D * D);
  add_nan_target(t, out.F, D * D);
  add_nan_target(t, out.F_trial, D * D);
  add_nan_target(t, out.Jp, 1);
  dev.launch(nan_out_of_grid_kernel<T>, blocks_for(n, kBinThreads), kBinThreads, 0, n,
             static_cast<unsigned>(tl.total), static_cast<const unsigned*>(b.key), t);
}

template <typename T, int D, typename Dev>
void nan_backward_outputs(Dev& dev, const GradsOut<T>& g, int64_t n, const Tiling& tl, const Bins& b) {
  NanTargets<T> t{};
  add_nan_target(t, g.x, D);
  add_nan_target(t, g.v, D);
  add_nan_target(t, g.C, D * D);
  add_nan_target(t, g.F, D * D);
  add_nan_target(t, g.mass, 1);
  add_nan_target(t, g.volume, 1);
  add_nan_target(t, g.mu, 1);
  add_nan_target(t, g.lam, 1);
  add_nan_target(t, g.S, D * D);
  add_nan_target(t, g.plastic, PlasticParams<T>::kSize);
  add_nan_target(t, g.Jp, 1);
  dev.launch(nan_out_of_grid_kernel<T>, blocks_for(n, kBinThreads), kBinThreads, 0, n,
             static_cast<unsigned>(tl.total), static_cast<const unsigned*>(b.key), t);
}

template <typename T, int D, typename Dev>
void run_forward_fields(Dev& dev, const StepParams<T>& p, const StepArgs& a, const ForwardIO<T>& io,
                        const at::TensorOptions& opts);
template <typename T, int D, typename Dev>
void run_backward_fields(Dev& dev, const StepParams<T>& p, const StepArgs& a, const BackwardIO<T>& io,
                         const at::TensorOptions& opts);

// Scratch of per-node shares and per-tile sums (ColliderGradScratch): `count` rows of `stride` values per
// halo node and per tile of each of n_slots slots, allocated when wanted (the tensors hold it for the
// launches; view is null pointers otherwise).
template <typename T>
struct NodeShareScratch {
  at::Tensor node_t, tile_t;
  ColliderGradScratch<T> view{nullptr, nullptr};

  NodeShareScratch(bool wanted, int64_t n_slots, int64_t count, int64_t H, int64_t stride,
                   const at::TensorOptions& opts) {
    if (!wanted) return;
    node_t = at::empty({n_slots * count * H * stride}, opts);
    tile_t = at::empty({n_slots * count * stride}, opts.dtype(at::kDouble));
    view = ColliderGradScratch<T>{node_t.data_ptr<T>(), tile_t.data_ptr<double>()};
  }
};

template <typename T, int D, typename Dev>
void run_forward(Dev& dev, const StepParams<T>& p, const StepArgs& a, const ForwardIO<T>& io,
                 const at::TensorOptions& opts) {
  if (io.fields.field != nullptr) return run_forward_fields<T, D>(dev, p, a, io, opts);
  const int64_t n = p.batch * p.n_particles;
  const Tiling tl = make_tiling<D>(p.res, p.batch);
  const Bins b = bin_particles<T, D>(dev, p, a, tl, io.in.x, opts);
  using Stage = P2GStage<T, D, false>;
  constexpr int H = TileShape<D>::kHaloNodes;
  at::Tensor halo_t = at::empty({b.n_slots * Stage::K * H}, opts);  // every slot's halo is written by P2G
  T* halo = halo_t.data_ptr<T>();
  const unsigned nb = tile_blocks(dev, b);
  dev.launch(p2g_kernel<T, D, false>, nb, kTileThreads, Stage::kBytes, p, tl, io.in, Cotangents<T>{}, b.view(),
             halo);
  // Impulses: per owned node, then per tile (g2p_kernel), then over the tiles in
  // tile order (collider_grad_reduce_kernel), as the backward's collider gradients.
  constexpr int IS = ImpulseLayout::kStride;
  const int64_t NC = p.colliders.count;
  const NodeShareScratch<T> imp_scratch(io.impulse != nullptr, b.n_slots, NC, H, IS, opts);
  const ColliderGradScratch<T> imp = imp_scratch.view;
  dev.launch(g2p_kernel<T, D>, nb, kTileThreads, sizeof(T) * H * D, p, tl, io.in, b.view(),
             static_cast<const T*>(halo), io.out, imp);
  if (io.impulse != nullptr) {
    const int64_t n_out = p.batch * NC * IS;
    dev.launch(collider_grad_reduce_kernel<T>, blocks_for(n_out, kBinThreads), kBinThreads, 0, tl, b.view(),
               static_cast<int>(NC), IS, p.batch, p.batch, static_cast<const double*>(imp.tile), io.impulse);
  }
  if (!b.checked) nan_forward_outputs<T, D>(dev, io.out, n, tl, b);
}

template <typename T, int D, typename Dev>
void run_backward(Dev& dev, const StepParams<T>& p, const StepArgs& a, const BackwardIO<T>& io,
                  const at::TensorOptions& opts) {
  if (io.fields.field != nullptr) return run_backward_fields<T, D>(dev, p, a, io, opts);
  const int64_t n = p.batch * p.n_particles;
  const Tiling tl = make_tiling<D>(p.res, p.batch);
  const Bins b = bin_particles<T, D>(dev, p, a, tl, io.in.x, opts);
  using Stage = P2GStage<T, D, true>;
  constexpr int H = TileShape<D>::kHaloNodes;
  at::Tensor halo_t = at::empty({b.n_slots * Stage::K * H}, opts);
  T* halo = halo_t.data_ptr<T>();
  const unsigned nb = tile_blocks(dev, b);
  Cotangents<T> gout = io.gout;
  if (uses_material_path(p)) {  // dL/dF* through the return maps first: it is what flows into G2P
    dev.launch(return_map_backward_kernel<T, D>, blocks_for(n, kBinThreads), kBinThreads, 0, p, io.need, io.in,
               io.F_trial, io.gout, io.gF_star, io.grads);
    gout.F = io.gF_star;
  }
  dev.launch(p2g_kernel<T, D, true>, nb, kTileThreads, Stage::kBytes, p, tl, io.in, gout, b.view(), halo);
  // Collider gradients: per owned node, then per tile (backward_kernel), then
  // over the tiles in tile order (collider_grad_reduce_kernel).
  constexpr int S = ColliderLayout::kStride;
  const int64_t NC = p.colliders.count;
  const NodeShareScratch<T> cg_scratch(io.grads.colliders != nullptr, b.n_slots, NC, H, S, opts);
  const ColliderGradScratch<T> cg = cg_scratch.view;
  dev.launch(backward_kernel<T, D>, nb, kTileThreads, sizeof(T) * H * (2 * D + 1), p, tl, io.need, io.in, gout,
             b.view(), static_cast<const T*>(halo), io.grads, cg, io.g_impulse);
  if (io.grads.colliders != nullptr) {
    const int64_t n_out = p.colliders.batch * NC * S;
    dev.launch(collider_grad_reduce_kernel<T>, blocks_for(n_out, kBinThreads), kBinThreads, 0, tl, b.view(),
               static_cast<int>(NC), S, p.colliders.batch, p.batch, static_cast<const double*>(cg.tile),
               io.grads.colliders);
  }
  if (!b.checked) nan_backward_outputs<T, D>(dev, io.grads, n, tl, b);
}

}  // namespace gpu
}  // namespace torchmpm

#include "field_pipeline.cuh"
