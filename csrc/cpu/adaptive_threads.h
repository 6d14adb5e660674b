// Whether a CPU step runs its passes on several threads or on the calling
// thread, chosen by measuring both.
//
// Why: a step is about ten short parallel passes. When the cores are
// oversubscribed (several training processes side by side) the threads of a
// pass may not run when it needs them. The passes used to be OpenMP
// fork/joins, where every thread of the team took one fixed share and all
// waited (spinning) for the last: on 2 cores beside two other training
// processes a 2-thread step was 4-5x slower than a 1-thread one and burnt 3.5x
// the CPU time. Now the pieces of a pass go to whichever thread asks next
// (parallel.h, helper_threads.h), so a descheduled thread holds up only the
// piece it took; still, extra threads need not help on busy cores, so the
// step measures itself: it keeps the mode (parallel or serial) that is faster
// per particle, and every so often re-measures the other mode for a few
// steps. Results are the same bits in either mode (parallel.h), so the choice
// only changes the speed.
//
// A batch of at least as many elements as threads runs its parallel mode
// element by element (batch_parallel.h: one hand-out per step instead of one
// per pass); its times count as the parallel mode's.
#pragma once

#include <ATen/Parallel.h>
#include <c10/util/Exception.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <mutex>
#include <string>
#include <vector>

#include "parallel.h"
#include "workspace.h"

namespace torchmpm {
namespace cpu {

// kAdaptive: measure and pick (the default). kParallel: always torch's
// threads. kSerial: always the calling thread.
enum class ThreadPolicy : int { kAdaptive = 0, kParallel = 1, kSerial = 2 };

// The step kinds timed separately: (forward | backward) x (2D | 3D) x (float | double).
constexpr int kStepKinds = 8;
inline int step_kind(bool backward, int dim, bool is_double) {
  return (backward ? 4 : 0) + (dim == 3 ? 2 : 0) + (is_double ? 1 : 0);
}

// The latest few step times of one mode, ns per particle.
struct RecentTimes {
  static constexpr int kSize = 5;
  double t[kSize];
  int n = 0, next = 0;
  void push(double x) {
    t[next] = x;
    next = (next + 1) % kSize;
    n = std::min(n + 1, kSize);
  }
  double median() const {
    if (n == 0) return NAN;
    double s[kSize];
    std::copy(t, t + n, s);
    std::nth_element(s, s + n / 2, s + n);
    return s[n / 2];
  }
};

// The choice for one step kind.
struct ModeChoice {
  // First re-measurement after this many steps; the gap doubles while the
  // current mode stays the faster one, up to kMaxGap. A probe runs
  // kProbeSteps steps in the other mode, or one when that step is already
  // kRecheck times slower than the current mode: under load a parallel step
  // is ~5x a serial one, so probing costs ~4 / 256 of the time.
  static constexpr int64_t kFirstGap = 4, kMaxGap = 256;
  static constexpr int kProbeSteps = 3;
  // Switch when the other mode is at least 10% faster; re-measure at once when
  // the current mode becomes 1.5x slower than the other was.
  static constexpr double kSwitch = 0.9, kRecheck = 1.5;

  bool serial = false;  // the mode outside probes
  int probe_left = 0;   // steps of the running probe (in the other mode) still to run
  int64_t since_probe = 0, gap = kFirstGap;
  RecentTimes recent[2];  // [parallel, serial]
  int64_t calls = 0, steps[2] = {0, 0}, probes = 0, switches = 0;
  int64_t by_element = 0;  // steps run element by element (timed or not)

  bool next_is_serial() const { return probe_left > 0 ? !serial : serial; }

  void record(bool ran_serial, double ns_per_particle) {
    if (calls++ == 0) return;  // the first step grows the workspace: not representative
    const int m = ran_serial ? 1 : 0;
    ++steps[m];
    if (probe_left > 0 && ran_serial != serial) {
      const double current = recent[1 - m].median();
      if (probe_left == kProbeSteps) {
        recent[m] = RecentTimes{};
        if (ns_per_particle > kRecheck * current) probe_left = 1;
      }
      recent[m].push(ns_per_particle);
      if (--probe_left == 0) {
        if (recent[m].median() < kSwitch * current) {
          serial = ran_serial;
          gap = kFirstGap;
          ++switches;
        } else {
          gap = std::min(2 * gap, kMaxGap);
        }
        since_probe = 0;
      }
      return;
    }
    recent[m].push(ns_per_particle);
    const double other = recent[1 - m].median();
    const bool worse = recent[m].n >= 3 && std::isfinite(other) && recent[m].median() > kRecheck * other;
    if ((++since_probe >= gap || worse) && probe_left == 0) {
      probe_left = kProbeSteps;
      ++probes;
    }
  }
};

struct AdaptiveThreads {
  std::mutex mu;
  ThreadPolicy policy = ThreadPolicy::kAdaptive;
  ModeChoice kinds[kStepKinds];
};

inline AdaptiveThreads& adaptive_threads() {
  static AdaptiveThreads a;
  return a;
}

// Scope of one step of `batch` elements of `n_particles` each: decides its
// mode, runs the passes in it, and (done()) records the step's time for the
// adaptive choice.
class StepThreading {
 public:
  StepThreading(int kind, int64_t batch, int64_t n_particles) : kind_(kind), particles_(batch * n_particles) {
    const int64_t particles = particles_;
    // A caller that already keeps its steps on this thread (an element of a
    // batch run element by element, csrc/cpu/open_loop_cpu.cpp) keeps this one there.
    const bool kept_serial = step_runs_serially();
    AdaptiveThreads& a = adaptive_threads();
    ThreadPolicy policy;
    {
      std::lock_guard<std::mutex> lock(a.mu);
      policy = a.policy;
      serial_ = a.kinds[kind].next_is_serial();
    }
    // Steps too small for any parallel pass, one thread, or a caller already
    // inside a parallel region: nothing to choose. (The walker's backward, 2,976
    // particles, has one: it must be timed, or it runs in parallel even where
    // busy cores make that slower.)
    timed_ = policy == ThreadPolicy::kAdaptive && particles >= min_split_particles(kind >= 4) &&
             at::get_num_threads() > 1 && !at::in_parallel_region();
    if (policy == ThreadPolicy::kSerial) serial_ = true;
    if (policy == ThreadPolicy::kParallel || (policy == ThreadPolicy::kAdaptive && !timed_)) serial_ = false;
    if (kept_serial) serial_ = true, timed_ = false;
    // Element by element only where the passes would be parallel and every
    // thread gets an element; the same size floor as timing, so that the
    // adaptive choice can always fall back to the calling thread.
    by_element_ = !serial_ && batch >= 2 && batch >= at::get_num_threads() && at::get_num_threads() > 1 &&
                  !at::in_parallel_region() && particles >= 2 * particle_grain<3>();
    saved_ = step_runs_serially();
    step_runs_serially() = serial_;
    t0_ = std::chrono::steady_clock::now();
  }
  StepThreading(const StepThreading&) = delete;
  StepThreading& operator=(const StepThreading&) = delete;
  ~StepThreading() { step_runs_serially() = saved_; }

  // Whether the step runs element by element (batch_parallel.h).
  bool by_element() const { return by_element_; }

  // The step succeeded: count its time.
  void done() {
    if (!timed_ && !by_element_) return;
    const double ns = std::chrono::duration<double, std::nano>(std::chrono::steady_clock::now() - t0_).count();
    AdaptiveThreads& a = adaptive_threads();
    std::lock_guard<std::mutex> lock(a.mu);
    a.kinds[kind_].by_element += by_element_ ? 1 : 0;
    if (timed_) a.kinds[kind_].record(serial_, ns / double(particles_));
  }

 private:
  int kind_;
  int64_t particles_;
  bool serial_ = false, timed_ = false, saved_ = false, by_element_ = false;
  std::chrono::steady_clock::time_point t0_;
};

inline ThreadPolicy parse_thread_policy(const std::string& s) {
  if (s == "adaptive") return ThreadPolicy::kAdaptive;
  if (s == "parallel") return ThreadPolicy::kParallel;
  if (s == "serial") return ThreadPolicy::kSerial;
  TORCH_CHECK_VALUE(false, "torchmpm: CPU thread policy must be 'adaptive', 'parallel' or 'serial', got '", s,
                    "'");
}

// Sets the policy and forgets what was measured.
inline void set_thread_policy(const std::string& s) {
  const ThreadPolicy p = parse_thread_policy(s);
  AdaptiveThreads& a = adaptive_threads();
  std::lock_guard<std::mutex> lock(a.mu);
  a.policy = p;
  for (ModeChoice& k : a.kinds) k = ModeChoice{};
}

inline std::string thread_policy_name() {
  AdaptiveThreads& a = adaptive_threads();
  std::lock_guard<std::mutex> lock(a.mu);
  return a.policy == ThreadPolicy::kAdaptive ? "adaptive" : a.policy == ThreadPolicy::kParallel ? "parallel" : "serial";
}

// Per step kind (step_kind order) 8 numbers: serial now (0/1), steps timed in
// parallel and in serial mode, probes, switches, the recent median ns per
// particle of the parallel and the serial mode (NaN if none), and the steps
// run element by element.
inline std::vector<double> thread_choice_stats() {
  AdaptiveThreads& a = adaptive_threads();
  std::lock_guard<std::mutex> lock(a.mu);
  std::vector<double> out;
  for (const ModeChoice& k : a.kinds) {
    out.insert(out.end(), {double(k.serial), double(k.steps[0]), double(k.steps[1]), double(k.probes),
                           double(k.switches), k.recent[0].median(), k.recent[1].median(),
                           double(k.by_element)});
  }
  return out;
}

}  // namespace cpu
}  // namespace torchmpm
