// Memory for the CPU step's output tensors: whole pages mapped for each block,
// and freed blocks kept (up to a bound) for the next request of the same size.
//
// Why: a rollout frees each step's outputs as the next step's are made, while
// small objects that live much longer (the autograd graph, kept checkpoints)
// are allocated between them. glibc serves 100 KB .. 32 MB blocks from its heap
// once its dynamic mmap threshold has risen, and the holes those objects leave
// do not fit the next step's outputs, so the heap keeps growing: a 3,000-step
// cube3d-8k rollout with checkpoint_every=50 reached 1.0-1.7 GB of resident
// memory with 140-180 MB in use (docs/benchmarks.md, "Checkpointed rollout memory";
// the measurement before: git show 4eb5757:benchmarks/RESULTS.md, "Simulator").
// Blocks of their own cannot fragment the heap, and reusing a freed block keeps
// its pages resident, so steady-state steps take no page faults either.
#pragma once

#include <ATen/EmptyTensor.h>
#include <ATen/core/Tensor.h>
#include <c10/core/Allocator.h>
#include <c10/core/CPUAllocator.h>
#include <c10/util/Exception.h>

#include <pthread.h>
#include <sys/mman.h>
#include <unistd.h>

#include <cstddef>
#include <mutex>
#include <new>
#include <unordered_map>
#include <vector>

namespace torchmpm {
namespace cpu {

class OutputPool final : public c10::Allocator {
 public:
  // Smaller requests go to torch's CPU allocator (glibc serves them by size
  // class, where they do not fragment). Freed blocks are kept while the cache
  // holds at most kCacheBytes; beyond it a freed block is unmapped.
  static constexpr size_t kMinBytes = size_t(64) << 10;
  static constexpr size_t kCacheBytes = size_t(64) << 20;

  c10::DataPtr allocate(size_t n) override {
    if (n < kMinBytes) return c10::GetCPUAllocator()->allocate(n);
    const size_t page = static_cast<size_t>(sysconf(_SC_PAGESIZE));
    const size_t bytes = (n + page - 1) / page * page;
    Block* b = nullptr;
    {
      std::lock_guard<std::mutex> lock(mu_);
      auto it = free_.find(bytes);
      if (it != free_.end() && !it->second.empty()) {
        b = it->second.back();
        it->second.pop_back();
        cached_ -= bytes;
      }
    }
    if (b == nullptr) {
      void* p = mmap(nullptr, bytes, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
      if (p == MAP_FAILED) throw std::bad_alloc();
      b = new Block{p, bytes};
    }
    return {b->data, b, &OutputPool::release, c10::Device(c10::DeviceType::CPU)};
  }

  c10::DeleterFnPtr raw_deleter() const override { return nullptr; }

  void copy_data(void* dest, const void* src, std::size_t count) const override {
    default_copy_data(dest, src, count);
  }

  static OutputPool& instance() {
    static OutputPool* pool = [] {
      // fork() waits until no thread is inside the pool, and both sides go on
      // with it consistent and unlocked.
      pthread_atfork([] { instance().mu_.lock(); }, [] { instance().mu_.unlock(); },
                     [] { instance().mu_.unlock(); });
      return new OutputPool();  // never destroyed: tensors may outlive static teardown
    }();
    return *pool;
  }

 private:
  struct Block {
    void* data;
    size_t bytes;
  };

  static void release(void* ctx) {
    Block* b = static_cast<Block*>(ctx);
    OutputPool& pool = instance();
    {
      std::lock_guard<std::mutex> lock(pool.mu_);
      if (pool.cached_ + b->bytes <= kCacheBytes) {
        pool.free_[b->bytes].push_back(b);
        pool.cached_ += b->bytes;
        return;
      }
    }
    munmap(b->data, b->bytes);
    delete b;
  }

  std::mutex mu_;
  std::unordered_map<size_t, std::vector<Block*>> free_;  // page-rounded size -> freed blocks
  size_t cached_ = 0;
};

// An uninitialised contiguous CPU tensor of `sizes` and `dtype`, from the pool.
inline at::Tensor empty_output(at::IntArrayRef sizes, at::ScalarType dtype) {
  return at::Tensor(at::detail::empty_generic(sizes, &OutputPool::instance(),
                                              c10::DispatchKeySet(c10::DispatchKey::CPU), dtype,
                                              c10::MemoryFormat::Contiguous));
}

// An uninitialised contiguous CPU tensor shaped like `like`, from the pool.
inline at::Tensor empty_output(const at::Tensor& like) { return empty_output(like.sizes(), like.scalar_type()); }

}  // namespace cpu
}  // namespace torchmpm
