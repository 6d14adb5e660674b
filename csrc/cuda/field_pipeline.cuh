// Host side of one CUDA step with multi-field contact (field_kernels.cuh): the
// sequence of pipeline.cuh over the batch of B K field grids. Included by
// pipeline.cuh (run_forward / run_backward hand a step with fields here).
#pragma once

#include "field_kernels.cuh"
#include "pipeline.cuh"

namespace torchmpm {
namespace gpu {

// The tiling of the field grids seen per batch element (its K grids' tiles,
// which are consecutive): for the reductions over a batch element's tiles.
inline Tiling per_batch_element(Tiling tl, int n_fields) {
  tl.per_batch *= n_fields;
  return tl;
}

template <typename T, int D, typename Dev>
void run_forward_fields(Dev& dev, const StepParams<T>& p, const StepArgs& a, const ForwardIO<T>& io,
                        const at::TensorOptions& opts) {
  const int64_t n = p.batch * p.n_particles;
  const int K = io.fields.contact.count;
  const Tiling tl = make_tiling<D>(p.res, p.batch * K);
  const Bins b = bin_particles<T, D>(dev, p, a, tl, io.in.x, opts, io.fields.field, K);
  using Stage = P2GStage<T, D, false, true>;
  constexpr int H = TileShape<D>::kHaloNodes;
  at::Tensor halo_t = at::empty({b.n_slots * Stage::K * H}, opts);
  T* halo = halo_t.data_ptr<T>();
  const unsigned nb = tile_blocks(dev, b);
  dev.launch(p2g_kernel<T, D, false, true>, nb, kTileThreads, Stage::kBytes, p, tl, io.in, Cotangents<T>{},
             b.view(), halo);
  constexpr int IS = ImpulseLayout::kStride;
  const int64_t NC = p.colliders.count;
  const NodeShareScratch<T> imp_scratch(io.impulse != nullptr, b.n_slots, NC, H, IS, opts);
  const ColliderGradScratch<T> imp = imp_scratch.view;
  dev.launch(g2p_fields_kernel<T, D>, nb, kTileThreads, sizeof(T) * H * D, p, tl, io.in, b.view(),
             static_cast<const T*>(halo), io.out, imp, io.fields.contact);
  if (io.impulse != nullptr) {
    const int64_t n_out = p.batch * NC * IS;
    dev.launch(collider_grad_reduce_kernel<T>, blocks_for(n_out, kBinThreads), kBinThreads, 0,
               per_batch_element(tl, K), b.view(), static_cast<int>(NC), IS, p.batch, p.batch,
               static_cast<const double*>(imp.tile), io.impulse);
  }
  if (!b.checked) nan_forward_outputs<T, D>(dev, io.out, n, tl, b);
}

template <typename T, int D, typename Dev>
void run_backward_fields(Dev& dev, const StepParams<T>& p, const StepArgs& a, const BackwardIO<T>& io,
                         const at::TensorOptions& opts) {
  const int64_t n = p.batch * p.n_particles;
  const int K = io.fields.contact.count;
  const Tiling tl = make_tiling<D>(p.res, p.batch * K);
  const Bins b = bin_particles<T, D>(dev, p, a, tl, io.in.x, opts, io.fields.field, K);
  using Stage = P2GStage<T, D, true, true>;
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
  dev.launch(p2g_kernel<T, D, true, true>, nb, kTileThreads, Stage::kBytes, p, tl, io.in, gout, b.view(), halo);
  constexpr int S = ColliderLayout::kStride;
  const int64_t NC = p.colliders.count;
  const NodeShareScratch<T> cg_scratch(io.grads.colliders != nullptr, b.n_slots, NC, H, S, opts);
  const ColliderGradScratch<T> cg = cg_scratch.view;
  at::Tensor gc_node_t, gc_tile_t;
  CoefficientGradScratch<T> gcs{nullptr, nullptr};
  if (io.g_friction != nullptr) {
    gc_node_t = at::empty({b.n_slots * H * K}, opts);
    gc_tile_t = at::empty({b.n_slots * K}, opts.dtype(at::kDouble));
    gcs = CoefficientGradScratch<T>{gc_node_t.data_ptr<T>(), gc_tile_t.data_ptr<double>()};
  }
  dev.launch(backward_fields_kernel<T, D>, nb, kTileThreads, sizeof(T) * H * (3 * D + 1), p, tl, io.need, io.in,
             gout, b.view(), static_cast<const T*>(halo), io.grads, cg, io.g_impulse, io.fields.contact, gcs);
  if (io.grads.colliders != nullptr) {
    const int64_t n_out = p.colliders.batch * NC * S;
    dev.launch(collider_grad_reduce_kernel<T>, blocks_for(n_out, kBinThreads), kBinThreads, 0,
               per_batch_element(tl, K), b.view(), static_cast<int>(NC), S, p.colliders.batch, p.batch,
               static_cast<const double*>(cg.tile), io.grads.colliders);
  }
  if (io.g_friction != nullptr)
    dev.launch(coefficient_grad_reduce_kernel<T>, blocks_for(int64_t(K) * K, kBinThreads), kBinThreads, 0, tl,
               b.view(), K, p.batch, static_cast<const double*>(gcs.tile), io.g_friction);
  if (!b.checked) nan_backward_outputs<T, D>(dev, io.grads, n, tl, b);
}

}  // namespace gpu
}  // namespace torchmpm
