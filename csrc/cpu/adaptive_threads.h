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
// step measures itself: per scene class (step kind, size, thread count) it
// times both modes over its first few steps, keeps the one (parallel or
// serial) that is faster per particle, and rarely re-measures the other
// (ModeChoice). Results are the same bits in either mode (parallel.h), so the choice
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
#include <map>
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

// The size class of a step of `particles` (batch * particles per element):
// floor(log2), so that scenes of 1,000 and 64,000 particles (classes 9 and 15)
// keep separate choices, while one that grows by a few particles keeps its own.
inline int size_class(int64_t particles) {
  int c = 0;
  while (particles > 1) particles >>= 1, ++c;
  return c;
}

// What one choice is kept for: the step kind, the size class,
// torch.get_num_threads() (a new thread count decides afresh) and the step's
// model (scene_model: a sand step costs 2-3 times a neo-Hookean one, so steps
// of both in turn must not pool their times: the serial times of one were
// compared with the parallel times of the other).
struct SceneClass {
  int kind, size, threads, model;
  bool operator<(const SceneClass& o) const {
    if (kind != o.kind) return kind < o.kind;
    if (size != o.size) return size < o.size;
    return threads != o.threads ? threads < o.threads : model < o.model;
  }
};

// The model part of a SceneClass: the step's material (an id, or the code of
// per-particle models), and whether it has a viscosity or fields.
inline int scene_model(int64_t material, bool viscous, bool fields) {
  return static_cast<int>(material) * 4 + (viscous ? 2 : 0) + (fields ? 1 : 0);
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
  // The fastest of the latest: a step slowed by a preemption says nothing of its mode.
  double min() const { return n == 0 ? NAN : *std::min_element(t, t + n); }
  double max() const { return n == 0 ? NAN : *std::max_element(t, t + n); }
};

// The choice for one scene class.
//
// Deciding: the class's first step is a warm-up (it grows the workspace and
// first-touches its pages) and is not counted; then the modes alternate,
// parallel, serial, parallel, serial, and the faster (by each mode's fastest
// step) is chosen: a decision after kDecideSteps = 5 steps.
//
// Keeping it: the other mode is re-measured (a probe of kProbeSteps steps, or
// one when that step is already kRecheck times slower than the current mode)
// after kFirstGap steps, the gap doubling while the current mode stays the
// faster one, up to kMaxGap; a probe whose every step is at least 10% faster
// than the current mode's recent median switches.
// A current mode that becomes kRecheck times slower than the other mode was
// (other processes on the cores) is re-measured at once.
struct ModeChoice {
  static constexpr int kTimedPerMode = 2;
  static constexpr int64_t kDecideSteps = 1 + 2 * kTimedPerMode;
  static constexpr int64_t kFirstGap = 16, kMaxGap = 512;
  static constexpr int kProbeSteps = 2;
  static constexpr double kSwitch = 0.9, kRecheck = 1.5;

  bool serial = false;         // the mode outside probes
  int64_t decided_after = -1;  // steps (warm-up included) until the first decision; -1 while deciding
  int probe_left = 0;          // steps of the running probe (in the other mode) still to run
  int64_t since_probe = 0, gap = kFirstGap;
  RecentTimes recent[2];  // [parallel, serial]
  int64_t calls = 0, steps[2] = {0, 0}, probes = 0, switches = 0;
  int64_t by_element = 0;  // steps run element by element (timed or not)

  bool deciding() const { return decided_after < 0; }

  bool next_is_serial() const {
    // Warm-up and the odd steps in parallel, the even ones serial.
    if (deciding()) return calls >= 2 && calls % 2 == 0;
    return probe_left > 0 ? !serial : serial;
  }

  void record(bool ran_serial, double ns_per_particle) {
    if (calls++ == 0) return;  // the warm-up
    const int m = ran_serial ? 1 : 0;
    ++steps[m];
    if (deciding()) {
      recent[m].push(ns_per_particle);
      if (recent[0].n >= kTimedPerMode && recent[1].n >= kTimedPerMode) {
        serial = recent[1].min() < recent[0].min();
        decided_after = calls;
      }
      return;
    }
    if (probe_left > 0 && ran_serial != serial) {
      const double current = recent[1 - m].median();
      if (probe_left == kProbeSteps) {
        recent[m] = RecentTimes{};
        if (ns_per_particle > kRecheck * current) probe_left = 1;
      }
      recent[m].push(ns_per_particle);
      if (--probe_left == 0) {
        // Every probe step faster: one lucky step of a noisy mode does not switch.
        if (recent[m].max() < kSwitch * current) {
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
  std::map<SceneClass, ModeChoice> choices;  // the classes that ran, a few dozen at most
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
  StepThreading(int kind, int64_t batch, int64_t n_particles, int model)
      : particles_(batch * n_particles),
        key_{kind, size_class(batch * n_particles), static_cast<int>(at::get_num_threads()), model} {
    const int64_t particles = particles_;
    // A caller that already keeps its steps on this thread (an element of a
    // batch run element by element, csrc/cpu/open_loop_cpu.cpp) keeps this one there.
    const bool kept_serial = step_runs_serially();
    const bool in_parallel = at::in_parallel_region();
    // Steps too small for any parallel pass, one thread, or a caller already
    // inside a parallel region: nothing to choose. (The walker's backward, 2,976
    // particles, has one: it must be timed, or it runs in parallel even where
    // busy cores make that slower.)
    const bool choosable = particles >= min_split_particles(kind >= 4) && key_.threads > 1 && !in_parallel;
    AdaptiveThreads& a = adaptive_threads();
    ThreadPolicy policy;
    {
      std::lock_guard<std::mutex> lock(a.mu);
      policy = a.policy;
      timed_ = policy == ThreadPolicy::kAdaptive && choosable && !kept_serial;
      if (timed_) serial_ = a.choices[key_].next_is_serial();
    }
    if (policy == ThreadPolicy::kSerial || kept_serial) serial_ = true;
    // Element by element only where the passes would be parallel and every
    // thread gets an element; the same size floor as timing, so that the
    // adaptive choice can always fall back to the calling thread.
    by_element_ = !serial_ && batch >= 2 && batch >= key_.threads && key_.threads > 1 && !in_parallel &&
                  particles >= 2 * particle_grain<3>();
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
    ModeChoice& c = a.choices[key_];
    c.by_element += by_element_ ? 1 : 0;
    if (timed_) c.record(serial_, ns / double(particles_));
  }

 private:
  int64_t particles_;
  SceneClass key_;
  bool serial_ = false, timed_ = false, saved_ = false, by_element_ = false;
  std::chrono::steady_clock::time_point t0_;
};

// A test hook: one adaptive step of the class (kind, particles, threads) that
// took `parallel_ns` or `serial_ns` per particle, whichever mode the choice
// picks, without running anything. Returns whether it ran serially. It drives
// the same table as real steps (tests/test_cpu_threads.py).
inline bool record_injected_step(int64_t kind, int64_t particles, int64_t threads, double parallel_ns,
                                 double serial_ns) {
  TORCH_CHECK_VALUE(kind >= 0 && kind < kStepKinds, "torchmpm: step kind must be in [0, ", kStepKinds, "), got ",
                    kind);
  TORCH_CHECK_VALUE(particles >= 1 && threads >= 1, "torchmpm: particles and threads must be >= 1, got ",
                    particles, " and ", threads);
  AdaptiveThreads& a = adaptive_threads();
  std::lock_guard<std::mutex> lock(a.mu);
  ModeChoice& c = a.choices[SceneClass{int(kind), size_class(particles), int(threads), 0}];
  const bool serial = c.next_is_serial();
  c.record(serial, serial ? serial_ns : parallel_ns);
  return serial;
}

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
  a.choices.clear();
}

inline std::string thread_policy_name() {
  AdaptiveThreads& a = adaptive_threads();
  std::lock_guard<std::mutex> lock(a.mu);
  return a.policy == ThreadPolicy::kAdaptive ? "adaptive" : a.policy == ThreadPolicy::kParallel ? "parallel" : "serial";
}

// Per scene class that ran, kThreadStatFields numbers: step kind
// (step_kind order), size class, threads, serial now (0/1), steps until the
// decision (-1 while deciding), steps timed in parallel and in serial mode,
// probes, switches, the recent median ns per particle of the parallel and the
// serial mode (NaN if none), the steps run element by element, and the class's
// scene_model.
constexpr int kThreadStatFields = 13;
inline std::vector<double> thread_choice_stats() {
  AdaptiveThreads& a = adaptive_threads();
  std::lock_guard<std::mutex> lock(a.mu);
  std::vector<double> out;
  for (const auto& [key, k] : a.choices) {
    out.insert(out.end(), {double(key.kind), double(key.size), double(key.threads), double(k.serial),
                           double(k.decided_after), double(k.steps[0]), double(k.steps[1]), double(k.probes),
                           double(k.switches), k.recent[0].median(), k.recent[1].median(), double(k.by_element),
                           double(key.model)});
  }
  return out;
}

}  // namespace cpu
}  // namespace torchmpm
