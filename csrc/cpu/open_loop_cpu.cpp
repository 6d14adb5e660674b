// The open-loop rollout (schemas.h: open_loop_rollout and its backward) on the
// CPU: the loop of torchmpm/simulator/open_loop.py in C++, over the same
// registered ops (actuation_stress, mpm_step_forward / _backward,
// actuation_stress_backward) called through the dispatcher below the autograd
// key. Why: from Python each of the five op calls of a step pair costs tens of
// microseconds of argument boxing (a 21- or 28-argument schema), 15-20% of the
// walker's training iteration; here a call costs about a microsecond. Same
// kernels on the same inputs, and the parameters' gradients summed in the same
// order, so every output is bitwise the step-by-step loop's
// (tests/test_open_loop.py).
//
// A batch of B >= 2 (at least one element per thread) runs element by element:
// each element's whole rollout, every step on one thread, with its state
// resident in that thread's cache from step to step, where the batch's state
// passes through the cache once per step (B = 16 walkers: 2.3 MB of state per
// step against 512 KB of L2), and no hand-out of work per step. Every element's
// result is bitwise the batch step's (the steps are batch-invariant).
#include <ATen/core/LegacyTypeDispatch.h>
#include <ATen/core/dispatch/Dispatcher.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/stack.h>
#include <torch/library.h>

#include <array>
#include <exception>
#include <optional>
#include <tuple>
#include <vector>

#include "adaptive_threads.h"
#include "batch_parallel.h"
#include "output_pool.h"
#include "parallel.h"

namespace torchmpm {
namespace cpu {
namespace {

using OptTensor = std::optional<at::Tensor>;

using StressSig = at::Tensor(const at::Tensor&, const at::Tensor&, const at::Tensor&, double);
using StressBackwardSig = std::vector<at::Tensor>(const at::Tensor&, const at::Tensor&, const at::Tensor&,
                                                  const at::Tensor&, double, c10::List<bool>);
using StepForwardSig =
    std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>(
        const at::Tensor&, const at::Tensor&, const at::Tensor&, const at::Tensor&, const at::Tensor&,
        const at::Tensor&, const at::Tensor&, const at::Tensor&, const OptTensor&, double, double, at::IntArrayRef,
        at::ArrayRef<double>, int64_t, double, int64_t, const OptTensor&, const OptTensor&, const OptTensor&,
        const OptTensor&, const OptTensor&, const OptTensor&, bool, const OptTensor&, const OptTensor&,
        std::optional<double>);
using StepBackwardSig = std::vector<at::Tensor>(
    const at::Tensor&, const at::Tensor&, const at::Tensor&, const at::Tensor&, const at::Tensor&, const at::Tensor&,
    const at::Tensor&, const at::Tensor&, const at::Tensor&, const at::Tensor&, const at::Tensor&, const at::Tensor&,
    const OptTensor&, double, double, at::IntArrayRef, at::ArrayRef<double>, int64_t, double, int64_t,
    const OptTensor&, const OptTensor&, const OptTensor&, const OptTensor&, const OptTensor&, const OptTensor&,
    const OptTensor&, const c10::List<bool>&, const OptTensor&, const OptTensor&, const OptTensor&, const OptTensor&,
    std::optional<double>);

template <typename Sig>
c10::TypedOperatorHandle<Sig> op(const char* name) {
  return c10::Dispatcher::singleton().findSchemaOrThrow(name, "").typed<Sig>();
}

// table [T, B, n_actuators]: T >= 1 steps of the state's batch and dtype.
int64_t check_table(const at::Tensor& table, const at::Tensor& x, const char* fn) {
  TORCH_CHECK_VALUE(table.dim() == 3 && table.size(0) >= 1 && x.dim() == 3 && table.size(1) == x.size(0),
                    "torchmpm.", fn, ": table must have shape [T, B, n_actuators] with T >= 1 and B = ",
                    x.dim() == 3 ? x.size(0) : -1, " (x is ", x.sizes(), "), got ", table.sizes());
  TORCH_CHECK_TYPE(table.scalar_type() == x.scalar_type(), "torchmpm.", fn, ": table has dtype ",
                   table.scalar_type(), " but x has ", x.scalar_type());
  TORCH_CHECK_VALUE(table.is_contiguous(), "torchmpm.", fn, ": table must be contiguous");
  return table.size(0);
}

// Element by element where every thread gets an element (as the step's own
// by-element mode, batch_parallel.h); the helpers' count, or -1 for the batch's
// steps. The serial thread policy keeps the elements on the calling thread.
int element_helpers(int64_t batch) {
  const int64_t threads = at::get_num_threads();
  if (batch < 2 || batch < threads || at::in_parallel_region() || step_runs_serially()) return -1;
  ThreadPolicy policy;
  {
    AdaptiveThreads& a = adaptive_threads();
    std::lock_guard<std::mutex> lock(a.mu);
    policy = a.policy;
  }
  return policy == ThreadPolicy::kSerial ? 0 : static_cast<int>(std::min(batch, threads)) - 1;
}

// run(b) for every element, on the calling thread and `helpers` threads of
// torch's team (one hand-out per rollout: batch_parallel.h, ElementThreads),
// each element's steps serial; rethrows the lowest failing element's exception.
template <typename Run>
void each_element(int64_t batch, int helpers, const Run& run) {
  for_each_batch_element(
      batch,
      [&](int64_t b) {
        const at::AutoDispatchBelowAutograd below_autograd;  // thread-local: set on every thread
        run(b);
      },
      [] {}, helpers, ElementThreads::kTorchTeam);
}

at::Tensor element(const at::Tensor& t, int64_t b) { return t.narrow(0, b, 1); }

// The step backward's needs_grad at step t. A state after step 0 depends on
// everything that needs a gradient, so it needs its own whenever anything does;
// step 0's are the rollout's inputs.
c10::List<bool> step_needs_at(int64_t t, const std::array<bool, 4>& want_state, const std::array<bool, 4>& want_params,
                              bool want_table) {
  c10::List<bool> needs;
  needs.reserve(13);
  for (int k = 0; k < 4; ++k) needs.push_back(t == 0 ? want_state[k] : true);
  for (int k = 0; k < 4; ++k) needs.push_back(want_params[k]);
  for (bool b : {want_table, false, false, false, false}) needs.push_back(b);
  return needs;
}

// Adds a step's parameter gradients (out[4 .. 8)) into the sums in autograd's
// order: the last step's gradient first, each earlier one added to the sum (in
// place: the sum is the loop's own tensor, a fresh output of the last step's
// backward).
void add_param_grads(const std::array<bool, 4>& want_params, const std::vector<at::Tensor>& out,
                     std::array<at::Tensor, 4>& sums) {
  for (int k = 0; k < 4; ++k) {
    if (!want_params[k]) continue;
    if (sums[k].defined()) {
      sums[k].add_(out[4 + k]);
    } else {
      sums[k] = out[4 + k];
    }
  }
}

// What every step of a rollout shares: the table, the actuation and the step's
// per-particle parameters and scalars (the ops' arguments, batch-sized).
struct RolloutArgs {
  const at::Tensor& table;    // [T, B, n_actuators]
  const at::Tensor& channel;  // [N, m]
  const at::Tensor& basis;    // [N, m, dim, dim]
  double strength;
  const at::Tensor &mass, &volume, &mu, &lam;  // [B, N]
  double dx, dt;
  at::IntArrayRef grid_res;
  at::ArrayRef<double> gravity;
  int64_t bound;
  double friction;
  int64_t material;
};

// T steps from s, on part(t) of every batch-sized tensor t (the whole batch, or
// one element's rows); keep_state(t, s) sees the input of each step t >= 1.
// Returns the final state.
template <typename Part, typename Keep>
std::array<at::Tensor, 4> forward_steps(const RolloutArgs& a, std::array<at::Tensor, 4> s, int64_t first_step,
                                        const Part& part, const Keep& keep_state) {
  static const auto stress = op<StressSig>("torchmpm::actuation_stress");
  static const auto step = op<StepForwardSig>("torchmpm::mpm_step_forward");
  const at::Tensor mass = part(a.mass), volume = part(a.volume), mu = part(a.mu), lam = part(a.lam);
  for (int64_t t = 0; t < a.table.size(0); ++t) {
    const at::Tensor S = stress.call(part(a.table.select(0, t)), a.channel, a.basis, a.strength);
    if (t > 0) keep_state(t, s);
    try {
      auto out = step.call(s[0], s[1], s[2], s[3], mass, volume, mu, lam, S, a.dx, a.dt, a.grid_res, a.gravity,
                           a.bound, a.friction, a.material, std::nullopt, std::nullopt, std::nullopt, std::nullopt,
                           std::nullopt, std::nullopt, false, std::nullopt, std::nullopt, std::nullopt);
      s = {std::get<0>(out), std::get<1>(out), std::get<2>(out), std::get<3>(out)};
    } catch (const c10::ValueError& e) {  // as Simulator.rollout's loop names the step
      TORCH_CHECK_VALUE(false, "step ", first_step + t, ": ", e.what_without_backtrace());
    }
  }
  return s;
}

struct Wants {
  bool table;
  std::array<bool, 4> state, params;
};

// The steps in reverse from the cotangents `cot` of the final state, on part(t)
// of every batch-sized tensor (states: the inputs of steps 0 .. T-1, four
// each). Leaves the initial state's cotangents in cot, the parameters' summed
// gradients in param_grads, and hands each step's activation gradient to
// on_row(t, grad [B or 1, n_actuators]).
template <typename Part, typename Row>
void backward_steps(const RolloutArgs& a, at::TensorList states, const Wants& w, std::array<at::Tensor, 4>& cot,
                    std::array<at::Tensor, 4>& param_grads, const Part& part, const Row& on_row) {
  static const auto stress = op<StressSig>("torchmpm::actuation_stress");
  static const auto stress_vjp = op<StressBackwardSig>("torchmpm::actuation_stress_backward");
  static const auto step_vjp = op<StepBackwardSig>("torchmpm::mpm_step_backward");
  const at::Tensor mass = part(a.mass), volume = part(a.volume), mu = part(a.mu), lam = part(a.lam);
  for (int64_t t = a.table.size(0) - 1; t >= 0; --t) {
    const at::Tensor row = part(a.table.select(0, t));
    const at::Tensor S = stress.call(row, a.channel, a.basis, a.strength);
    const at::Tensor* st = states.data() + 4 * t;
    std::vector<at::Tensor> out = step_vjp.call(
        cot[0], cot[1], cot[2], cot[3], part(st[0]), part(st[1]), part(st[2]), part(st[3]), mass, volume, mu, lam,
        S, a.dx, a.dt, a.grid_res, a.gravity, a.bound, a.friction, a.material, std::nullopt, std::nullopt,
        std::nullopt, std::nullopt, std::nullopt, std::nullopt, std::nullopt,
        step_needs_at(t, w.state, w.params, w.table), std::nullopt, std::nullopt, std::nullopt, std::nullopt,
        std::nullopt);
    for (int k = 0; k < 4; ++k) cot[k] = out[k];
    add_param_grads(w.params, out, param_grads);
    if (w.table)
      on_row(t, stress_vjp.call(out[8], row, a.channel, a.basis, a.strength, c10::List<bool>({true, false}))[0]);
  }
}

std::vector<at::Tensor> open_loop_rollout_cpu(const at::Tensor& table, const at::Tensor& channel,
                                              const at::Tensor& basis, double strength, const at::Tensor& x,
                                              const at::Tensor& v, const at::Tensor& C, const at::Tensor& F,
                                              const at::Tensor& mass, const at::Tensor& volume, const at::Tensor& mu,
                                              const at::Tensor& lam, double dx, double dt, at::IntArrayRef grid_res,
                                              at::ArrayRef<double> gravity, int64_t bound, double friction,
                                              int64_t material, bool keep, int64_t first_step) {
  const int64_t T = check_table(table, x, "open_loop_rollout");
  const RolloutArgs a{table, channel, basis, strength, mass, volume, mu, lam, dx, dt, grid_res, gravity, bound,
                      friction, material};
  const at::AutoDispatchBelowAutograd below_autograd;  // the kernels alone: no node per step
  const int helpers = element_helpers(x.size(0));
  if (helpers >= 0) {
    // Outputs and kept states as the batch's tensors; each element fills its rows.
    const std::array<const at::Tensor*, 4> in{&x, &v, &C, &F};
    std::vector<at::Tensor> result;
    for (int64_t t = 0; t < (keep ? T : 1); ++t)
      for (int k = 0; k < 4; ++k) result.push_back(empty_output(in[k]->sizes(), in[k]->scalar_type()));
    try {
      each_element(x.size(0), helpers, [&](int64_t b) {
        auto part = [b](const at::Tensor& t) { return element(t, b); };
        const std::array<at::Tensor, 4> s = forward_steps(
            a, {part(x), part(v), part(C), part(F)}, first_step, part,
            [&](int64_t t, const std::array<at::Tensor, 4>& st) {
              if (keep)
                for (int k = 0; k < 4; ++k) part(result[4 * t + k]).copy_(st[k]);
            });
        for (int k = 0; k < 4; ++k) part(result[k]).copy_(s[k]);
      });
      return result;
    } catch (const std::exception&) {
      // The batch's steps below raise the same condition with the batch's own
      // message (e.g. the particles leaving the grid counted over the batch).
    }
  }
  std::vector<at::Tensor> kept;
  if (keep) kept.reserve(static_cast<size_t>(4 * (T - 1)));
  const std::array<at::Tensor, 4> s = forward_steps(
      a, {x, v, C, F}, first_step, [](const at::Tensor& t) { return t; },
      [&](int64_t, const std::array<at::Tensor, 4>& st) {
        if (keep) kept.insert(kept.end(), st.begin(), st.end());
      });
  std::vector<at::Tensor> result(s.begin(), s.end());
  result.insert(result.end(), kept.begin(), kept.end());
  return result;
}

std::vector<at::Tensor> open_loop_rollout_backward_cpu(
    const at::Tensor& grad_x, const at::Tensor& grad_v, const at::Tensor& grad_C, const at::Tensor& grad_F,
    const at::Tensor& table, const at::Tensor& channel, const at::Tensor& basis, double strength,
    at::TensorList states, const at::Tensor& mass, const at::Tensor& volume, const at::Tensor& mu,
    const at::Tensor& lam, double dx, double dt, at::IntArrayRef grid_res, at::ArrayRef<double> gravity,
    int64_t bound, double friction, int64_t material, const c10::List<bool>& needs_grad) {
  TORCH_CHECK_VALUE(!states.empty(), "torchmpm.open_loop_rollout_backward: states must hold 4 tensors per step, got none");
  const int64_t T = check_table(table, states[0], "open_loop_rollout_backward");
  TORCH_CHECK_VALUE(static_cast<int64_t>(states.size()) == 4 * T, "torchmpm.open_loop_rollout_backward: states must hold ",
                    "4 tensors (x, v, C, F) for each of the table's ", T, " steps, got ", states.size());
  TORCH_CHECK_VALUE(needs_grad.size() == 9, "torchmpm.open_loop_rollout_backward: needs_grad must have 9 entries ",
                    "(table, x, v, C, F, mass, volume, mu, lam), got ", needs_grad.size());
  const Wants w{needs_grad[0],
                {needs_grad[1], needs_grad[2], needs_grad[3], needs_grad[4]},
                {needs_grad[5], needs_grad[6], needs_grad[7], needs_grad[8]}};
  const RolloutArgs a{table, channel, basis, strength, mass, volume, mu, lam, dx, dt, grid_res, gravity, bound,
                      friction, material};
  const at::AutoDispatchBelowAutograd below_autograd;
  const at::Tensor none = at::empty({0}, states[0].options());
  const int helpers = element_helpers(states[0].size(0));
  if (helpers >= 0) {
    auto like = [](const at::Tensor& t) { return empty_output(t.sizes(), t.scalar_type()); };
    std::vector<at::Tensor> result{w.table ? like(table) : none};
    for (int k = 0; k < 4; ++k) result.push_back(w.state[k] ? like(states[k]) : none);
    const std::array<const at::Tensor*, 4> all_params{&mass, &volume, &mu, &lam};
    for (int k = 0; k < 4; ++k) result.push_back(w.params[k] ? like(*all_params[k]) : none);
    try {
      each_element(states[0].size(0), helpers, [&](int64_t b) {
        auto part = [b](const at::Tensor& t) { return element(t, b); };
        std::array<at::Tensor, 4> cot{part(grad_x), part(grad_v), part(grad_C), part(grad_F)};
        std::array<at::Tensor, 4> param_grads;
        backward_steps(a, states, w, cot, param_grads, part,
                       [&](int64_t t, const at::Tensor& g) { part(result[0].select(0, t)).copy_(g); });
        for (int k = 0; k < 4; ++k) {
          if (w.state[k]) part(result[1 + k]).copy_(cot[k]);
          if (w.params[k]) part(result[5 + k]).copy_(param_grads[k]);
        }
      });
      return result;
    } catch (const std::exception&) {
      // As in the forward: the batch's steps below raise it with the batch's message.
    }
  }
  std::array<at::Tensor, 4> cot{grad_x, grad_v, grad_C, grad_F};
  std::array<at::Tensor, 4> param_grads;
  std::vector<at::Tensor> rows(static_cast<size_t>(w.table ? T : 0));
  backward_steps(a, states, w, cot, param_grads, [](const at::Tensor& t) { return t; },
                 [&](int64_t t, const at::Tensor& g) { rows[t] = g; });
  std::vector<at::Tensor> result{w.table ? at::stack(rows) : none};
  for (int k = 0; k < 4; ++k) result.push_back(w.state[k] ? cot[k] : none);
  for (int k = 0; k < 4; ++k) result.push_back(w.params[k] ? param_grads[k] : none);
  return result;
}

}  // namespace

TORCH_LIBRARY_IMPL(torchmpm, CPU, m) {
  m.impl("open_loop_rollout", &open_loop_rollout_cpu);
  m.impl("open_loop_rollout_backward", &open_loop_rollout_backward_cpu);
}

}  // namespace cpu
}  // namespace torchmpm
