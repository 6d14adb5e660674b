// Host side of one CUDA step: scratch buffers and the kernel sequence.
//
// Templated on `Dev`, the thing that launches kernels, scans and copies:
// CudaDev (cuda_dev.cuh) on a GPU, and a std::thread emulation in
// .ci/cuda_emu that runs the very same sequence and kernels on the CPU.
//
// Dev must provide:
//   void launch(kernel, unsigned grid, unsigned block, size_t smem, args...);
//   void exclusive_scan(const int* in, int* out, int n, const at::TensorOptions& opts);
//   bool grid_check_enabled();                 // false: skip the out-of-grid sync
//   void copy_to_host(void* dst, const void* src, size_t bytes);  // synchronising
//   unsigned max_tile_blocks();                // blocks of the tile kernels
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

// Scratch of the binning, all int32 in one allocation.
struct Bins {
  at::Tensor ints, flags;
  int* count;       // [n_tiles + 1] particles per tile
  int* tile_start;  // [n_tiles + 1] exclusive scan of count
  int* active;      // [n_tiles]     occupied tiles, in no particular order
  int* n_active;    // [1]
  int* key;         // [B*N] tile of each particle, -1 out of the grid
  int* rank;        // [B*N] slot within the tile
  int* order;       // [B*N] sorted slot -> flat particle index
  unsigned long long* bad;  // [2] out-of-grid count and first flat index
  bool checked;     // whether the out-of-grid check ran (and passed)
};

template <typename T, int D, typename Dev>
Bins bin_particles(Dev& dev, const StepParams<T>& p, const StepArgs& a, const Tiling& tl, const T* x,
                   const at::TensorOptions& opts) {
  const int64_t n = p.batch * p.n_particles;
  const int64_t nt = tl.total;
  Bins b;
  b.ints = at::empty({3 * (nt + 1) + 3 * n}, opts.dtype(at::kInt));
  b.flags = at::empty({2}, opts.dtype(at::kLong));
  b.count = b.ints.data_ptr<int>();
  b.tile_start = b.count + (nt + 1);
  b.active = b.tile_start + (nt + 1);
  b.n_active = b.active + nt;
  b.key = b.n_active + 1;
  b.rank = b.key + n;
  b.order = b.rank + n;
  b.bad = reinterpret_cast<unsigned long long*>(b.flags.data_ptr<int64_t>());

  dev.launch(bin_init_kernel, blocks_for(nt + 1, kBinThreads), kBinThreads, 0, static_cast<int>(nt), b.count,
             b.n_active, b.bad);
  dev.launch(bin_kernel<T, D>, blocks_for(n, kBinThreads), kBinThreads, 0, p, tl, x, b.count, b.key, b.rank, b.bad);
  dev.exclusive_scan(b.count, b.tile_start, static_cast<int>(nt + 1), opts);
  dev.launch(bin_scatter_kernel, blocks_for(std::max(n, nt), kBinThreads), kBinThreads, 0, n, static_cast<int>(nt),
             b.key, b.rank, b.tile_start, b.order, b.active, b.n_active);

  b.checked = dev.grid_check_enabled();
  if (b.checked) {
    // The one host synchronisation of a step: the out-of-grid error must be
    // raised here, with the CPU's message, and only the device knows the count.
    // It sits right after the (short) binning kernels so that the host goes
    // back to queueing work while P2G/G2P run. Skipped under CUDA-graph capture
    // and with TORCHMPM_CUDA_SKIP_GRID_CHECK=1 (out-of-grid particles then get
    // NaN outputs instead, see nan_out_of_grid_kernel).
    unsigned long long h[2] = {0, 0};
    dev.copy_to_host(h, b.bad, sizeof(h));
    TORCH_CHECK_VALUE(h[0] == 0, out_of_grid_message(static_cast<int64_t>(h[0]), static_cast<int64_t>(h[1]),
                                                     p.n_particles, a.grid_res));
  }
  return b;
}

template <typename T>
void add_nan_target(NanTargets<T>& t, T* ptr, int width) {
  if (ptr == nullptr) return;
  t.ptr[t.n] = ptr;
  t.width[t.n] = width;
  ++t.n;
}

template <typename T, int D, typename Dev>
void run_forward(Dev& dev, const StepParams<T>& p, const StepArgs& a, const ForwardIO<T>& io,
                 const at::TensorOptions& opts) {
  const int64_t n = p.batch * p.n_particles;
  const Tiling tl = make_tiling<D>(p.res, p.batch);
  const Bins b = bin_particles<T, D>(dev, p, a, tl, io.in.x, opts);
  constexpr int K = 1 + D;
  // Uninitialised: zero_tiles_kernel clears only the halos of occupied tiles.
  at::Tensor grid_t = at::empty({p.batch * p.n_nodes * K}, opts);
  T* grid = grid_t.data_ptr<T>();
  const unsigned nb = std::min<unsigned>(static_cast<unsigned>(tl.total), dev.max_tile_blocks());
  constexpr int H = TileShape<D>::kHaloNodes;
  dev.launch(zero_tiles_kernel<T, D>, nb, kTileThreads, 0, p, tl, b.active, b.n_active, K, grid);
  dev.launch(p2g_kernel<T, D, false>, nb, kTileThreads, sizeof(T) * H * K, p, tl, io.in, Cotangents<T>{}, b.order,
             b.tile_start, b.active, b.n_active, grid);
  dev.launch(g2p_kernel<T, D>, nb, kTileThreads, sizeof(T) * H * D, p, tl, io.in, b.order, b.tile_start, b.active,
             b.n_active, static_cast<const T*>(grid), io.out);
  if (!b.checked) {
    NanTargets<T> t{};
    add_nan_target(t, io.out.x, D);
    add_nan_target(t, io.out.v, D);
    add_nan_target(t, io.out.C, D * D);
    add_nan_target(t, io.out.F, D * D);
    dev.launch(nan_out_of_grid_kernel<T>, blocks_for(n, kBinThreads), kBinThreads, 0, n, b.key, t);
  }
}

template <typename T, int D, typename Dev>
void run_backward(Dev& dev, const StepParams<T>& p, const StepArgs& a, const BackwardIO<T>& io,
                  const at::TensorOptions& opts) {
  const int64_t n = p.batch * p.n_particles;
  const Tiling tl = make_tiling<D>(p.res, p.batch);
  const Bins b = bin_particles<T, D>(dev, p, a, tl, io.in.x, opts);
  constexpr int K = 1 + 2 * D;
  at::Tensor grid_t = at::empty({p.batch * p.n_nodes * K}, opts);
  T* grid = grid_t.data_ptr<T>();
  const unsigned nb = std::min<unsigned>(static_cast<unsigned>(tl.total), dev.max_tile_blocks());
  constexpr int H = TileShape<D>::kHaloNodes;
  dev.launch(zero_tiles_kernel<T, D>, nb, kTileThreads, 0, p, tl, b.active, b.n_active, K, grid);
  dev.launch(p2g_kernel<T, D, true>, nb, kTileThreads, sizeof(T) * H * K, p, tl, io.in, io.gout, b.order,
             b.tile_start, b.active, b.n_active, grid);
  dev.launch(backward_kernel<T, D>, nb, kTileThreads, sizeof(T) * H * (2 * D + 1), p, tl, io.need, io.in, io.gout,
             b.order, b.tile_start, b.active, b.n_active, static_cast<const T*>(grid), io.grads);
  if (!b.checked) {
    NanTargets<T> t{};
    add_nan_target(t, io.grads.x, D);
    add_nan_target(t, io.grads.v, D);
    add_nan_target(t, io.grads.C, D * D);
    add_nan_target(t, io.grads.F, D * D);
    add_nan_target(t, io.grads.mass, 1);
    add_nan_target(t, io.grads.volume, 1);
    add_nan_target(t, io.grads.mu, 1);
    add_nan_target(t, io.grads.lam, 1);
    add_nan_target(t, io.grads.S, D * D);
    dev.launch(nan_out_of_grid_kernel<T>, blocks_for(n, kBinThreads), kBinThreads, 0, n, b.key, t);
  }
}

}  // namespace gpu
}  // namespace torchmpm
