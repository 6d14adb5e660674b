// A CPU emulation of the little of CUDA that csrc/cuda/kernels.cuh uses, so
// that the CUDA pipeline (csrc/cuda/pipeline.cuh + kernels.cuh, unchanged) can
// run and be checked against the CPU backend on a machine without a GPU.
//
// A launch runs blockDim real std::threads; each runs its thread of every block
// in turn, blocks one after another, __syncthreads is a std::barrier, atomics
// are std::atomic_ref. Real threads, so a missing __syncthreads or a race shows
// up as wrong or varying results; shared memory is filled with 0xFF (NaN) before
// every block, so reading it uninitialised shows up as NaN. Warp intrinsics are
// not emulated: kernels.cuh uses them only under __CUDA_ARCH__.
//
// Pre-included (-include emu.h) with -DTORCHMPM_CUDA_EMULATION; see
// .ci/cuda_emu/check_emu.py.
#pragma once
#define TORCHMPM_CUDA_EMU_H

#include <atomic>
#include <barrier>
#include <cstddef>
#include <cstring>
#include <thread>
#include <vector>

#define __global__
#define __device__
#define __host__
#define __forceinline__ inline
#define __launch_bounds__(...)
#define __align__(n) alignas(n)

struct uint3 {
  unsigned x = 0, y = 0, z = 0;
};
struct dim3 {
  unsigned x = 1, y = 1, z = 1;
};

inline thread_local uint3 threadIdx, blockIdx;
inline thread_local dim3 blockDim, gridDim;

namespace tmpm_emu {
inline thread_local unsigned char* tl_shared = nullptr;
inline thread_local std::barrier<>* tl_barrier = nullptr;
inline unsigned char* shared_bytes() { return tl_shared; }
inline std::atomic<long> n_launches{0};

template <typename... KArgs, typename... Args>
void run(void (*kernel)(KArgs...), unsigned grid, unsigned block, size_t smem, Args... args) {
  n_launches.fetch_add(1);
  std::vector<unsigned char> shared(smem);  // exact: ASan builds catch overruns
  std::barrier<> bar(static_cast<std::ptrdiff_t>(block));
  std::vector<std::thread> threads;
  threads.reserve(block);
  for (unsigned t = 0; t < block; ++t)
    threads.emplace_back([&, t] {
      threadIdx = uint3{t, 0, 0};
      blockDim = dim3{block, 1, 1};
      gridDim = dim3{grid, 1, 1};
      tl_shared = shared.data();
      tl_barrier = &bar;
      for (unsigned b = 0; b < grid; ++b) {
        bar.arrive_and_wait();  // every thread is done with the previous block
        if (t == 0 && !shared.empty()) std::memset(shared.data(), 0xFF, shared.size());
        bar.arrive_and_wait();
        blockIdx = uint3{b, 0, 0};
        kernel(args...);
      }
    });
  for (auto& th : threads) th.join();
}
}  // namespace tmpm_emu

inline void __syncthreads() { tmpm_emu::tl_barrier->arrive_and_wait(); }

template <typename T>
inline T atomicAdd(T* p, T v) {
  return std::atomic_ref<T>(*p).fetch_add(v);
}

inline unsigned long long atomicMin(unsigned long long* p, unsigned long long v) {
  std::atomic_ref<unsigned long long> r(*p);
  unsigned long long old = r.load();
  while (v < old && !r.compare_exchange_weak(old, v)) {
  }
  return old;
}
