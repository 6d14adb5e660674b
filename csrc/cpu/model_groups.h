// Particles grouped by material model for the passes whose work depends on the
// model: the stress, the return map and their VJPs. In a scene that mixes models
// particle by particle, a SIMD batch of consecutive particles would mix them too
// and run lane by lane; grouped, a batch shares one model and runs it on the
// lanes (lane_materials.h).
//
// Why this keeps the results bitwise: these passes compute every particle on
// its own (no sum over particles), and a lane's result does not depend on the
// other lanes of its batch (the SVD and polar iterations mask the lanes that
// have converged), so which particles share a batch changes no number. The
// batches are fixed by the particles' ids, whatever the thread count.
#pragma once

#include <algorithm>
#include <array>
#include <cstdint>
#include <vector>

#include "lanes.h"
#include "parallel.h"
#include "torchmpm/materials.h"
#include "torchmpm/particle_material.h"

namespace torchmpm {
namespace cpu {

// The particles in blocks of kBlock consecutive ones, each block's grouped by
// model: order lists them block by block, model by model, increasing within a
// model; block b's particles of model k are order[start[b * kSlots + k] ..
// start[b * kSlots + k + 1]), slot kNumMaterials holding the ids outside the
// table (their formulas give NaN). Blocks keep a pass's memory local: a batch
// reads particles of one block, not of the whole scene.
struct ModelGroups {
  static constexpr int64_t kBlock = 1024;
  static constexpr int kSlots = kNumMaterials + 1;
  std::vector<int32_t> order;
  std::vector<int64_t> start;
  int64_t blocks = 0;
};

template <typename T>
ModelGroups group_by_model(const StepParams<T>& p, const StepInputs<T>& in) {
  constexpr int K = ModelGroups::kSlots;
  const int64_t n = p.batch * p.n_particles;
  auto slot = [&](int64_t i) {
    const int id = particle_model(p, in, i);
    return known_material(id) ? id : int(kNumMaterials);
  };
  ModelGroups g;
  g.blocks = (n + ModelGroups::kBlock - 1) / ModelGroups::kBlock;
  g.order.resize(n);
  g.start.assign(g.blocks * K + 1, 0);
  for (int64_t i = 0; i < n; ++i) ++g.start[(i / ModelGroups::kBlock) * K + slot(i) + 1];
  for (size_t j = 1; j < g.start.size(); ++j) g.start[j] += g.start[j - 1];
  std::vector<int64_t> next(g.start.begin(), g.start.end() - 1);
  for (int64_t i = 0; i < n; ++i) g.order[next[(i / ModelGroups::kBlock) * K + slot(i)]++] = static_cast<int32_t>(i);
  return g;
}

// fn(idx, n, id) for every batch of up to L particles of one model in one
// block, for each model with wants(id); id -1 for the ids outside the table.
// Padding lanes repeat the batch's last particle.
template <int L, typename Wants, typename Fn>
void for_each_model_batch(const ModelGroups& g, const Wants& wants, const Fn& fn) {
  constexpr int K = ModelGroups::kSlots;
  step_parallel_for(0, g.blocks, 1, [&](int64_t b0, int64_t b1) {
    for (int64_t b = b0; b < b1; ++b) {
      for (int k = 0; k < K; ++k) {
        const int id = k < kNumMaterials ? k : -1;
        const int64_t lo = g.start[b * K + k], hi = g.start[b * K + k + 1];
        if (lo == hi || !wants(id)) continue;
        for (int64_t i = lo; i < hi; i += L) {
          const int m = static_cast<int>(std::min<int64_t>(L, hi - i));
          LaneIndex<L> idx;
          for (int l = 0; l < L; ++l) idx.v[l] = g.order[i + (l < m ? l : m - 1)];
          fn(idx, m, id);
        }
      }
    }
  });
}

}  // namespace cpu
}  // namespace torchmpm
