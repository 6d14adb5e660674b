// A CPU step run element by element: each batch element's whole step (every
// pass, serially) is one task on one of torch's threads.
//
// Why: a batch of small scenes (the walker: 3,000 particles) split pass by pass
// forks and joins the thread team about ten times per step, each pass short;
// under load every join waits for a descheduled thread (adaptive_threads.h).
// One element per task needs one hand-out per step, keeps the element's grid
// in its thread's cache, and hands out elements dynamically to the calling
// thread and helpers that sleep between steps (helper_threads.h), so a thread
// that the system deschedules delays at most the element it holds.
//
// Bitwise the same as the whole-batch step: every pass already treats batch
// elements independently (binning's stable sort, plane chunks that never span
// elements, per-node and per-particle work), and the only sum over the batch,
// the gradient of colliders shared by all elements, keeps one partial per
// (element, node chunk) in the whole batch's chunk numbering, reduced after
// all elements in the same fixed order (collider_table.h).
#pragma once

#include <ATen/Parallel.h>

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <exception>
#include <vector>

#include "helper_threads.h"
#include "parallel.h"
#include "torchmpm/plasticity.h"
#include "torchmpm/step_params.h"

namespace torchmpm {
namespace cpu {

// p for batch element b alone: batch 1, its colliders (rows of b when each
// element has its own, else the shared ones).
template <typename T>
StepParams<T> element_params(const StepParams<T>& p, int64_t b) {
  StepParams<T> e = p;
  e.batch = 1;
  if (p.colliders.count > 0 && p.colliders.batch != 1) {
    e.colliders.params = p.colliders.row(b, 0);
    e.colliders.batch = 1;
  }
  return e;
}

// The rows of particle `first` on of a flat [B*N, width] array; null stays null.
template <typename P>
P* particle_rows(P* a, int64_t first, int64_t width) {
  return a == nullptr ? nullptr : a + first * width;
}

// Inputs of batch element b ([N] particles from b * N).
template <typename T, int D>
StepInputs<T> element_inputs(const StepInputs<T>& in, int64_t b, int64_t n_particles) {
  const int64_t o = b * n_particles;
  return StepInputs<T>{particle_rows(in.x, o, D),    particle_rows(in.v, o, D),      particle_rows(in.C, o, D * D),
                       particle_rows(in.F, o, D * D), particle_rows(in.mass, o, 1),  particle_rows(in.volume, o, 1),
                       particle_rows(in.mu, o, 1),    particle_rows(in.lam, o, 1),   particle_rows(in.S, o, D * D),
                       particle_rows(in.material_id, o, 1), particle_rows(in.plastic, o, PlasticParams<T>::kSize),
                       particle_rows(in.Jp, o, 1),          particle_rows(in.viscosity, o, 1)};
}

// Which threads take the elements besides the calling one.
// kHelpers: torchmpm's sleeping helpers (helper_threads.h), for a hand-out per
// step: one that the system deschedules never holds the step up.
// kTorchTeam: torch's own intra-op (OpenMP) team, for a hand-out per rollout
// (open_loop_cpu.cpp). Why: after any ATen operation that went parallel (the
// per-rollout exp and sqrt of the scene's [N] parameters, a controller, the
// loss) the team's idle threads spin for a while; helpers woken then share
// the cores with spinning threads (a B = 2 walker rollout with 2 threads took
// as long as with one), while the team's threads take
// the elements at once. The team's join waits for each of its threads, which
// costs at most one scheduling delay per rollout.
enum class ElementThreads { kHelpers, kTorchTeam };

// Runs run_element(b) for b in [0, batch), each on one thread (the calling
// one or one of `helpers` others, by default torch.get_num_threads() - 1)
// with its step's passes kept on that thread; elements go to whichever thread
// asks next. If any element throws, on_error() runs on the calling
// thread (it may throw the whole batch's error, e.g. binning's message with the
// batch-wide count), then a failing element's exception is rethrown (the
// lowest-numbered of those that ran: after the first failure no further
// element starts).
template <typename Run, typename OnError>
void for_each_batch_element(int64_t batch, const Run& run_element, const OnError& on_error, int helpers = -1,
                            ElementThreads threads = ElementThreads::kHelpers) {
  std::atomic<bool> failed{false};
  std::vector<std::exception_ptr> errors(static_cast<size_t>(batch));
  if (helpers < 0) helpers = static_cast<int>(std::min<int64_t>(batch, at::get_num_threads())) - 1;
  const auto one = [&](int64_t b) {
    if (failed) return;
    const bool saved = step_runs_serially();
    step_runs_serially() = true;
    try {
      run_element(b);
    } catch (...) {
      errors[b] = std::current_exception();
      failed = true;
    }
    step_runs_serially() = saved;
  };
  if (threads == ElementThreads::kTorchTeam && helpers > 0) {
    std::atomic<int64_t> next{0};
    // One range index per thread of the team; each claims elements until none is left.
    at::parallel_for(0, helpers + 1, 1, [&](int64_t, int64_t) {
      for (int64_t b = next++; b < batch; b = next++) one(b);
    });
  } else {
    HelperThreads::instance().run(batch, helpers, one);
  }
  if (!failed) return;
  on_error();
  for (const std::exception_ptr& e : errors)
    if (e) std::rethrow_exception(e);
}

}  // namespace cpu
}  // namespace torchmpm
