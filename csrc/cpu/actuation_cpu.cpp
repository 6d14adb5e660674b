// CPU kernels of the actuation stress (include/torchmpm/actuation.h) and its
// backward. They replace five ATen operations per step whose [B, N, dim, dim]
// tensors pass ATen's parallel grain from B = 4 on the walker: ATen then wakes
// its OpenMP team, whose idle threads spin after the operation and take the
// cores from the step's helper threads (docs/benchmarks.md, "Batched rollouts";
// the measurement before and after: git show 4eb5757:benchmarks/RESULTS.md, "The actuation stress as an op").
// Here the work goes to those same helpers (parallel.h).
//
// Deterministic and batch-invariant: every output entry is a sum in a fixed
// order (slots in order; particles in order within fixed 4,096-particle chunks,
// the chunks in order), whatever the thread count and batch size.
#include <ATen/Dispatch.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/zeros.h>
#include <torch/library.h>

#include <algorithm>
#include <type_traits>
#include <vector>

#include "output_pool.h"
#include "parallel.h"
#include "torchmpm/actuation.h"

namespace torchmpm {
namespace cpu {
namespace {

constexpr int64_t kChunk = 4096;  // particles per partial sum of an activation's gradient

// fn(std::integral_constant<int, DD>) for DD = dim * dim (4 or 9; checked), so the row loops unroll.
template <typename Fn>
void with_dd(int dd, const Fn& fn) {
  if (dd == 4) {
    fn(std::integral_constant<int, 4>());
  } else {
    fn(std::integral_constant<int, 9>());
  }
}

struct ActuationShape {
  int64_t B, n_act, N, m;
  int dd;
};

// Checks (activation [B, n_act], channel [N, m] int64 in [0, n_act], basis [N, m, dim, dim]).
ActuationShape check_actuation_inputs(const at::Tensor& activation, const at::Tensor& channel,
                                      const at::Tensor& basis) {
  TORCH_CHECK_VALUE(activation.dim() == 2, "torchmpm.actuation_stress: activation must have shape [B, n_actuators], got ",
                    activation.sizes());
  TORCH_CHECK_TYPE(activation.scalar_type() == at::kFloat || activation.scalar_type() == at::kDouble,
                   "torchmpm.actuation_stress: activation must be float32 or float64, got ", activation.scalar_type());
  TORCH_CHECK_VALUE(channel.dim() == 2, "torchmpm.actuation_stress: channel must have shape [N, m], got ",
                    channel.sizes());
  TORCH_CHECK_TYPE(channel.scalar_type() == at::kLong, "torchmpm.actuation_stress: channel must be int64, got ",
                   channel.scalar_type());
  const int64_t N = channel.size(0), m = channel.size(1);
  TORCH_CHECK_VALUE(m >= 1, "torchmpm.actuation_stress: channel must have at least one slot per particle, got shape ",
                    channel.sizes());
  TORCH_CHECK_VALUE(basis.dim() == 4 && basis.size(0) == N && basis.size(1) == m && basis.size(2) == basis.size(3) &&
                        (basis.size(2) == 2 || basis.size(2) == 3),
                    "torchmpm.actuation_stress: basis must have shape [N, m, dim, dim] = [", N, ", ", m,
                    ", dim, dim] with dim 2 or 3 (channel is ", channel.sizes(), "), got ", basis.sizes());
  TORCH_CHECK_TYPE(basis.scalar_type() == activation.scalar_type(), "torchmpm.actuation_stress: basis has dtype ",
                   basis.scalar_type(), " but activation has ", activation.scalar_type());
  for (const at::Tensor* t : {&activation, &channel, &basis}) {
    TORCH_CHECK(t->device().is_cpu(), "torchmpm.actuation_stress (CPU kernel): every input must be on the CPU, got ",
                t->device());
    TORCH_CHECK(t->is_contiguous(), "torchmpm.actuation_stress: inputs must be contiguous");
  }
  const int64_t n_act = activation.size(1);
  const int64_t* ch = channel.data_ptr<int64_t>();
  const auto bad = std::find_if(ch, ch + N * m, [&](int64_t c) { return c < 0 || c > n_act; });
  // The message is only formed when the check fails, i.e. when `bad` points at an entry.
  TORCH_CHECK_VALUE(bad == ch + N * m, "torchmpm.actuation_stress: channel[", (bad - ch) / m, ", ", (bad - ch) % m,
                    "] = ", *bad, " is outside [0, n_actuators] = [0, ", n_act,
                    "] (n_actuators marks an unused slot)");
  return {activation.size(0), n_act, N, m, static_cast<int>(basis.size(2) * basis.size(3))};
}

at::Tensor actuation_stress_cpu(const at::Tensor& activation, const at::Tensor& channel, const at::Tensor& basis,
                                double strength) {
  const ActuationShape s = check_actuation_inputs(activation, channel, basis);
  const int64_t dim = basis.size(2);
  // From the step's output pool: a fresh [B, N, dim, dim] block every step would otherwise be
  // mapped and page-faulted in anew (output_pool.h).
  at::Tensor S = empty_output({s.B, s.N, dim, dim}, activation.scalar_type());
  AT_DISPATCH_FLOATING_TYPES(activation.scalar_type(), "actuation_stress_cpu", [&] {
    const scalar_t* a = activation.data_ptr<scalar_t>();
    const int64_t* ch = channel.data_ptr<int64_t>();
    const scalar_t* bs = basis.data_ptr<scalar_t>();
    scalar_t* out = S.data_ptr<scalar_t>();
    const scalar_t st = static_cast<scalar_t>(strength);
    with_dd(s.dd, [&](auto dd_c) {
      constexpr int DD = decltype(dd_c)::value;
      step_parallel_for(0, s.B * s.N, 4096, [&](int64_t lo, int64_t hi) {
        int64_t b = lo / s.N, p = lo % s.N;
        for (int64_t r = lo; r < hi; ++r) {
          actuation_stress_row<DD>(a + b * s.n_act, ch + p * s.m, bs + p * s.m * DD, s.m, s.n_act, st, out + r * DD);
          if (++p == s.N) p = 0, ++b;
        }
      });
    });
  });
  return S;
}

// Returns (grad_activation [B, n_act], grad_basis [N, m, dim, dim]); an entry
// whose needs_grad is false is an empty tensor.
std::vector<at::Tensor> actuation_stress_backward_cpu(const at::Tensor& grad_stress, const at::Tensor& activation,
                                                      const at::Tensor& channel, const at::Tensor& basis,
                                                      double strength, c10::List<bool> needs_grad) {
  const ActuationShape s = check_actuation_inputs(activation, channel, basis);
  TORCH_CHECK_VALUE(needs_grad.size() == 2, "torchmpm.actuation_stress_backward: needs_grad must have 2 entries, got ",
                    needs_grad.size());
  const int64_t dim = basis.size(2);
  TORCH_CHECK_VALUE(grad_stress.sizes() == at::IntArrayRef({s.B, s.N, dim, dim}),
                    "torchmpm.actuation_stress_backward: grad_stress must have shape [", s.B, ", ", s.N, ", ", dim,
                    ", ", dim, "], got ", grad_stress.sizes());
  TORCH_CHECK_TYPE(grad_stress.scalar_type() == activation.scalar_type(),
                   "torchmpm.actuation_stress_backward: grad_stress has dtype ", grad_stress.scalar_type(),
                   " but activation has ", activation.scalar_type());
  TORCH_CHECK(grad_stress.device().is_cpu() && grad_stress.is_contiguous(),
              "torchmpm.actuation_stress_backward: grad_stress must be a contiguous CPU tensor");
  const bool want_a = needs_grad[0], want_basis = needs_grad[1];
  at::Tensor grad_a = want_a ? at::zeros({s.B, s.n_act}, activation.options()) : activation.new_empty({0});
  at::Tensor grad_basis = want_basis ? at::zeros(basis.sizes(), basis.options()) : basis.new_empty({0});
  AT_DISPATCH_FLOATING_TYPES(activation.scalar_type(), "actuation_stress_backward_cpu", [&] {
    const scalar_t* a = activation.data_ptr<scalar_t>();
    const int64_t* ch = channel.data_ptr<int64_t>();
    const scalar_t* bs = basis.data_ptr<scalar_t>();
    const scalar_t* gS = grad_stress.data_ptr<scalar_t>();
    const scalar_t st = static_cast<scalar_t>(strength);
    if (want_a) {
      // Partial sums per (element, chunk of particles), then the chunks in order.
      const int64_t chunks = (s.N + kChunk - 1) / kChunk;
      std::vector<scalar_t> partial(static_cast<size_t>(s.B * chunks * s.n_act), scalar_t(0));
      step_parallel_for(0, s.B * chunks, 1, [&](int64_t lo, int64_t hi) {
        for (int64_t j = lo; j < hi; ++j) {
          const int64_t b = j / chunks, p0 = (j % chunks) * kChunk, p1 = std::min(s.N, p0 + kChunk);
          scalar_t* acc = partial.data() + j * s.n_act;
          with_dd(s.dd, [&](auto dd_c) {
            constexpr int DD = decltype(dd_c)::value;
            for (int64_t p = p0; p < p1; ++p) {
              actuation_activation_vjp_row<DD>(ch + p * s.m, bs + p * s.m * DD, gS + (b * s.N + p) * DD, s.m,
                                               s.n_act, st, acc);
            }
          });
        }
      });
      scalar_t* ga = grad_a.data_ptr<scalar_t>();
      for (int64_t b = 0; b < s.B; ++b) {
        for (int64_t c = 0; c < chunks; ++c) {
          const scalar_t* acc = partial.data() + (b * chunks + c) * s.n_act;
          for (int64_t i = 0; i < s.n_act; ++i) ga[b * s.n_act + i] += acc[i];
        }
      }
    }
    if (want_basis) {
      scalar_t* gb = grad_basis.data_ptr<scalar_t>();
      step_parallel_for(0, s.N, 1024, [&](int64_t lo, int64_t hi) {
        with_dd(s.dd, [&](auto dd_c) {
          constexpr int DD = decltype(dd_c)::value;
          for (int64_t p = lo; p < hi; ++p) {
            for (int64_t b = 0; b < s.B; ++b) {  // the batch in order
              actuation_basis_vjp_row<DD>(a + b * s.n_act, ch + p * s.m, gS + (b * s.N + p) * DD, s.m, s.n_act, st,
                                          gb + p * s.m * DD);
            }
          }
        });
      });
    }
  });
  return {grad_a, grad_basis};
}

}  // namespace

TORCH_LIBRARY_IMPL(torchmpm, CPU, m) {
  m.impl("actuation_stress", &actuation_stress_cpu);
  m.impl("actuation_stress_backward", &actuation_stress_backward_cpu);
}

}  // namespace cpu
}  // namespace torchmpm
