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
// batches are fixed blocks of each model's list, whatever the thread count.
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

// order: the particle indices [0, B*N), model by model, increasing within a
// model; start[k] .. start[k + 1]: model k's, and start[kNumMaterials] ..
// start[kNumMaterials + 1] the ids outside the table (their formulas give NaN).
struct ModelGroups {
  std::vector<int32_t> order;
  std::array<int64_t, kNumMaterials + 2> start{};
};

template <typename T>
ModelGroups group_by_model(const StepParams<T>& p, const StepInputs<T>& in) {
  const int64_t n = p.batch * p.n_particles;
  auto slot = [&](int64_t i) {
    const int id = particle_model(p, in, i);
    return known_material(id) ? id : int(kNumMaterials);
  };
  ModelGroups g;
  std::array<int64_t, kNumMaterials + 2> next{};
  for (int64_t i = 0; i < n; ++i) ++next[slot(i) + 1];
  for (int k = 0; k <= kNumMaterials; ++k) next[k + 1] += next[k];
  g.start = next;
  g.order.resize(n);
  for (int64_t i = 0; i < n; ++i) g.order[next[slot(i)]++] = static_cast<int32_t>(i);
  return g;
}

// fn(idx, n, id) for every batch of up to L particles of one model, for each
// model with wants(id); id -1 for the ids outside the table. Padding lanes
// repeat the batch's last particle.
template <int L, typename Wants, typename Fn>
void for_each_model_batch(const ModelGroups& g, const Wants& wants, const Fn& fn) {
  constexpr int64_t kBlock = 64 * L;  // particles per parallel piece, whole batches
  for (int k = 0; k <= kNumMaterials; ++k) {
    const int id = k < kNumMaterials ? k : -1;
    const int64_t lo = g.start[k], n = g.start[k + 1] - lo;
    if (n == 0 || !wants(id)) continue;
    step_parallel_for(0, (n + kBlock - 1) / kBlock, 1, [&](int64_t b0, int64_t b1) {
      const int64_t end = lo + std::min(n, b1 * kBlock);
      for (int64_t i = lo + b0 * kBlock; i < end; i += L) {
        const int m = static_cast<int>(std::min<int64_t>(L, end - i));
        LaneIndex<L> idx;
        for (int l = 0; l < L; ++l) idx.v[l] = g.order[i + (l < m ? l : m - 1)];
        fn(idx, m, id);
      }
    });
  }
}

}  // namespace cpu
}  // namespace torchmpm
