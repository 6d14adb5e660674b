// Helper threads that sleep (not spin) between jobs, for work the calling
// thread hands out item by item: the caller runs items too, and returns when
// every item has run, without waiting for a helper that never woke up.
//
// Why not at::parallel_for: an OpenMP team joins at a barrier every thread
// must reach, and GNU OpenMP's idle threads spin before they sleep. On 2 cores
// beside other training processes both cost a multi-threaded step far more
// than it gains (docs/benchmarks.md, "Threads under load"; the measurement before
// and after: git show 4eb5757:benchmarks/RESULTS.md, "Oversubscription"). Here a helper
// the system has descheduled simply takes no item, and an idle helper takes
// no CPU.
#pragma once

#include <pthread.h>

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <exception>
#include <functional>
#include <memory>
#include <mutex>
#include <new>
#include <thread>

namespace torchmpm {
namespace cpu {

class HelperThreads {
 public:
  // Runs item(i) for i in [0, n), on the calling thread and on up to
  // `helpers` helper threads; each item once. If items throw, every item
  // still runs and the first exception caught is rethrown here.
  void run(int64_t n, int helpers, const std::function<void(int64_t)>& item) {
    auto job = std::make_shared<Job>();
    job->n = n;
    job->item = &item;
    if (helpers <= 0) {
      job->work();
      if (job->error) std::rethrow_exception(job->error);
      return;
    }
    {
      std::lock_guard<std::mutex> lock(mu_);
      while (started_ < helpers) {
        std::thread(&HelperThreads::helper_loop, this, started_++).detach();
      }
      job_ = job;
      job_helpers_ = helpers;
      ++generation_;
    }
    wake_.notify_all();
    job->work();
    std::unique_lock<std::mutex> lock(job->mu);
    job->all_done.wait(lock, [&] { return job->done.load() == job->n; });
    if (job->error) std::rethrow_exception(job->error);
  }

  // One per process, never destroyed (helpers may still sleep at exit); a
  // forked child starts with no helpers.
  static HelperThreads& instance() {
    static HelperThreads* pool = [] {
      pthread_atfork(nullptr, nullptr, [] { new (&instance()) HelperThreads(); });
      return new HelperThreads();
    }();
    return *pool;
  }

 private:
  struct Job {
    int64_t n = 0;
    const std::function<void(int64_t)>* item = nullptr;
    std::atomic<int64_t> next{0}, done{0};
    std::mutex mu;
    std::condition_variable all_done;
    std::exception_ptr error;  // under mu
    // Claims and runs items until none is left. `item` is only touched for a
    // claimed item, i.e. while run() still waits.
    void work() {
      for (int64_t i = next++; i < n; i = next++) {
        try {
          (*item)(i);
        } catch (...) {
          std::lock_guard<std::mutex> lock(mu);
          if (!error) error = std::current_exception();
        }
        if (++done == n) {
          std::lock_guard<std::mutex> lock(mu);  // run() is either before its check or waiting
          all_done.notify_one();
        }
      }
    }
  };

  void helper_loop(int index) {
    uint64_t seen = 0;
    for (;;) {
      std::shared_ptr<Job> job;
      {
        std::unique_lock<std::mutex> lock(mu_);
        wake_.wait(lock, [&] { return generation_ != seen; });
        seen = generation_;
        if (index < job_helpers_) job = job_;
      }
      if (job) job->work();
    }
  }

  std::mutex mu_;
  std::condition_variable wake_;
  std::shared_ptr<Job> job_;  // the latest job (kept alive by whoever still holds it)
  int job_helpers_ = 0;
  uint64_t generation_ = 0;
  int started_ = 0;
};

}  // namespace cpu
}  // namespace torchmpm
