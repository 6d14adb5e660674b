// Grow-only scratch buffers reused across steps on the calling thread.
//
// Why: a fresh multi-megabyte allocation per step is an mmap, and first-touching
// its pages from several worker threads serialises on the kernel's page-fault
// lock; on a 2-core VM that made 2 threads slower than 1. Reusing the pages
// removes the faults. Memory stays reserved until the thread exits.
#pragma once

#include <cstddef>
#include <memory>
#include <vector>

namespace torchmpm {
namespace cpu {

enum WorkspaceSlot : int {
  kCells, kCellStart, kRows, kOrder, kStress, kParticleStress, kGrid, kFill, kNodeRows, kMoments, kNumSlots
};

// Particles per parallel chunk. A parallel region costs tens of microseconds
// (far more when cores are oversubscribed), so scenes smaller than a few chunks
// run on the calling thread. With the per-particle work on SIMD lanes a 2D
// particle costs about as much as a 3D one did before; one grain for both
// (measured on cube2d-6k: 2048 beats 8192 by ~20% with 2 threads).
template <int D>
constexpr int64_t particle_grain() {
  return 2048;
}

// Particles per piece of the backward's lane pass (step_cpu.cpp): half a
// grain, its per-particle work being about twice the forward's.
template <int D>
constexpr int64_t backward_lane_grain() {
  return particle_grain<D>() / 2;
}

// The smallest step (batch * particles) with a pass that splits over threads:
// a lane pass splits from two pieces (lane_batch.h), so the backward from two
// of its lane grains; every forward pass from two grains.
constexpr int64_t min_split_particles(bool backward) {
  return 2 * (backward ? backward_lane_grain<3>() : particle_grain<3>());
}

template <typename T>
T* workspace(WorkspaceSlot slot, size_t n) {
  struct Buffer {
    std::unique_ptr<char[]> data;
    size_t bytes = 0;
  };
  thread_local Buffer buffers[kNumSlots];
  Buffer& b = buffers[slot];
  const size_t need = n * sizeof(T) + 64;
  if (b.bytes < need) {
    b.data.reset(new char[need]);
    b.bytes = need;
  }
  // 64-byte alignment keeps records on cache-line boundaries.
  char* p = b.data.get();
  const size_t mis = reinterpret_cast<size_t>(p) % 64;
  return reinterpret_cast<T*>(p + (mis ? 64 - mis : 0));
}

}  // namespace cpu
}  // namespace torchmpm
