// CPU forward and backward of one MLS-MPM step: the ops (argument checks,
// outputs, dtype and dim dispatch) over the passes of step_passes.h; a step with
// a viscosity runs their viscous instantiation (step_cpu_viscous.cpp), one with
// impulses step_cpu_impulse.cpp's. The passes of a step with two fields or more
// (multi-field contact) run in step_cpu_fields.cpp: out of line, so that this
// unit's code, and the compiler's inlining in it, stay those of the step
// without fields (with FMA contraction the inlining decides the rounding).
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/empty_like.h>
#include <ATen/ops/zeros.h>
#include <torch/library.h>

#include "../step_host.h"
#include "adaptive_threads.h"
#include "field_step.h"
#include "impulse_step.h"
#include "step_passes.h"
#include "viscous_step.h"

namespace torchmpm {
namespace cpu {
namespace {

ForwardOutputs mpm_step_forward_cpu(const at::Tensor& x, const at::Tensor& v, const at::Tensor& C,
                                    const at::Tensor& F, const at::Tensor& mass, const at::Tensor& volume,
                                    const at::Tensor& mu, const at::Tensor& lam,
                                    const c10::optional<at::Tensor>& actuation, double dx, double dt,
                                    at::IntArrayRef grid_res, at::ArrayRef<double> gravity, int64_t bound,
                                    double friction, int64_t material,
                                    const c10::optional<at::Tensor>& collider_params,
                                    const c10::optional<at::Tensor>& collider_data,
                                    const c10::optional<at::Tensor>& material_id,
                                    const c10::optional<at::Tensor>& plastic, const c10::optional<at::Tensor>& Jp,
                                    const c10::optional<at::Tensor>& viscosity, bool collider_impulse,
                                    const c10::optional<at::Tensor>& field,
                                    const c10::optional<at::Tensor>& field_friction,
                                    c10::optional<double> field_contact_distance) {
  const bool fields = field_count(x, field, field_friction, field_contact_distance) > 1;
  const int D = check_step_inputs(x, v, C, F, mass, volume, mu, lam, actuation);
  check_colliders(collider_params, collider_data, x);
  check_material_inputs(x, material, material_id, plastic, Jp);
  check_viscosity(x, viscosity);
  const DenseParameters dense(mass, volume, mu, lam, material_id, plastic, Jp, viscosity);
  const StepArgs a = step_args(dx, dt, grid_res, gravity, bound, friction, material);
  const int64_t n_impulse = impulse_colliders(collider_impulse, collider_params);
  ForwardOutputs out =
      forward_outputs(x, v, C, F, dense.Jp, material_path(material), n_impulse, empty_output);
  if (x.size(1) == 0) return out;
  const bool has_act = actuation.has_value() && actuation->defined();
  StepThreading threading(step_kind(false, D, x.scalar_type() == at::kDouble), x.size(0), x.size(1),
                          scene_model(material, given(viscosity), fields));
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "mpm_step_forward_cpu", [&] {
    auto p = make_params<scalar_t>(a, D, x.size(0), x.size(1), has_act, given(viscosity));
    p.colliders = collider_set<scalar_t>(collider_params, collider_data);
    const auto in = step_inputs<scalar_t>(x, v, C, F, dense.mass, dense.volume, dense.mu, dense.lam, actuation,
                                          dense.material_id, dense.plastic, dense.Jp, dense.viscosity);
    auto ptr = [](at::Tensor& t) { return t.numel() ? t.data_ptr<scalar_t>() : nullptr; };
    if (fields) {
      fields_forward_batch<scalar_t>(D, p.has_viscosity, p, a, in, *field, *field_friction, field_contact_distance,
                                     ptr(std::get<0>(out)), ptr(std::get<1>(out)), ptr(std::get<2>(out)),
                                     ptr(std::get<3>(out)), ptr(std::get<5>(out)), ptr(std::get<4>(out)),
                                     n_impulse > 0 ? ptr(std::get<6>(out)) : nullptr, threading.by_element());
    } else if (n_impulse > 0) {
      impulse_forward_batch<scalar_t>(D, p.has_viscosity, p, a, in, ptr(std::get<0>(out)), ptr(std::get<1>(out)),
                                      ptr(std::get<2>(out)), ptr(std::get<3>(out)), ptr(std::get<5>(out)),
                                      ptr(std::get<4>(out)), ptr(std::get<6>(out)), threading.by_element());
    } else if (p.has_viscosity) {
      viscous_forward_batch<scalar_t>(D, p, a, in, ptr(std::get<0>(out)), ptr(std::get<1>(out)),
                                      ptr(std::get<2>(out)), ptr(std::get<3>(out)), ptr(std::get<5>(out)),
                                      ptr(std::get<4>(out)), threading.by_element());
    } else {
      auto run = D == 2 ? forward_batch<scalar_t, 2, false> : forward_batch<scalar_t, 3, false>;
      run(p, a, in, ptr(std::get<0>(out)), ptr(std::get<1>(out)), ptr(std::get<2>(out)), ptr(std::get<3>(out)),
          ptr(std::get<5>(out)), ptr(std::get<4>(out)), threading.by_element());
    }
  });
  threading.done();
  return out;
}

std::vector<at::Tensor> mpm_step_backward_cpu(
    const at::Tensor& grad_x, const at::Tensor& grad_v, const at::Tensor& grad_C, const at::Tensor& grad_F,
    const at::Tensor& x, const at::Tensor& v, const at::Tensor& C, const at::Tensor& F, const at::Tensor& mass,
    const at::Tensor& volume, const at::Tensor& mu, const at::Tensor& lam,
    const c10::optional<at::Tensor>& actuation, double dx, double dt, at::IntArrayRef grid_res,
    at::ArrayRef<double> gravity, int64_t bound, double friction, int64_t material,
    const c10::optional<at::Tensor>& collider_params, const c10::optional<at::Tensor>& collider_data,
    const c10::optional<at::Tensor>& material_id, const c10::optional<at::Tensor>& plastic,
    const c10::optional<at::Tensor>& Jp, const c10::optional<at::Tensor>& F_trial,
    const c10::optional<at::Tensor>& grad_Jp, const c10::List<bool>& needs_grad,
    const c10::optional<at::Tensor>& viscosity, const c10::optional<at::Tensor>& grad_impulse,
    const c10::optional<at::Tensor>& field, const c10::optional<at::Tensor>& field_friction,
    c10::optional<double> field_contact_distance) {
  const bool fields = field_count(x, field, field_friction, field_contact_distance) > 1;
  const int D = check_step_inputs(x, v, C, F, mass, volume, mu, lam, actuation);
  check_colliders(collider_params, collider_data, x);
  const bool with_grad_impulse = check_grad_impulse(grad_impulse, collider_params, x);
  const int64_t B = x.size(0), N = x.size(1);
  const bool has_act = actuation.has_value() && actuation->defined();
  const GradMask need = backward_mask(grad_x, grad_v, grad_C, grad_F, x, actuation, material, material_id, plastic,
                                      Jp, F_trial, grad_Jp, needs_grad, viscosity);
  const DenseParameters dense(mass, volume, mu, lam, material_id, plastic, Jp, viscosity);
  const bool need_colliders = collider_grad_needed(needs_grad, collider_params);
  const StepArgs a = step_args(dx, dt, grid_res, gravity, bound, friction, material);
  std::vector<at::Tensor> out =
      backward_outputs(need, x, v, C, F, dense.mass, dense.volume, dense.mu, dense.lam, actuation, collider_params,
                       need_colliders, dense.plastic, dense.Jp, dense.viscosity, empty_output);
  if (needs_grad.size() == 14) out.push_back(one_field_friction_grad(needs_grad, x, field_friction));
  at::Tensor &gx = out[0], &gv = out[1], &gC = out[2], &gF = out[3], &gm = out[4], &gV = out[5], &gmu = out[6],
             &glam = out[7], &gS = out[8], &gcol = out[9], &gq = out[10], &gJp = out[11], &geta = out[12];
  if (N == 0) return out;
  const bool with_grad_Jp = given(grad_Jp) && grad_Jp->numel() > 0;
  StepThreading threading(step_kind(true, D, x.scalar_type() == at::kDouble), B, N,
                          scene_model(material, given(viscosity), fields));
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "mpm_step_backward_cpu", [&] {
    auto p = make_params<scalar_t>(a, D, B, N, has_act, given(viscosity));
    p.colliders = collider_set<scalar_t>(collider_params, collider_data);
    const auto in = step_inputs<scalar_t>(x, v, C, F, dense.mass, dense.volume, dense.mu, dense.lam, actuation,
                                          dense.material_id, dense.plastic, dense.Jp, dense.viscosity);
    auto ptr = [](at::Tensor& t) { return t.numel() ? t.data_ptr<scalar_t>() : nullptr; };
    const scalar_t* gFo = grad_F.data_ptr<scalar_t>();
    const scalar_t* gimp = with_grad_impulse ? grad_impulse->data_ptr<scalar_t>() : nullptr;
    at::Tensor gF_star;
    if (uses_material_path(p)) {
      // dL/dF* through the return maps first: it is what flows into G2P.
      gF_star = at::empty_like(grad_F);
      auto run = D == 2 ? return_map_backward<scalar_t, 2> : return_map_backward<scalar_t, 3>;
      run(p, need, in, F_trial->data_ptr<scalar_t>(), gFo, with_grad_Jp ? grad_Jp->data_ptr<scalar_t>() : nullptr,
          gF_star.data_ptr<scalar_t>(), MaterialGradArrays<scalar_t>{ptr(gmu), ptr(glam), ptr(gq), ptr(gJp)});
      gFo = gF_star.data_ptr<scalar_t>();
    } else if (need.Jp && with_grad_Jp) {
      copy_on_calling_thread(gJp, *grad_Jp);  // Jp' = Jp
    }
    if (fields) {
      fields_backward_batch<scalar_t>(D, p.has_viscosity, p, a, need, in, *field, *field_friction,
                                      field_contact_distance, grad_x.data_ptr<scalar_t>(),
                                      grad_v.data_ptr<scalar_t>(), grad_C.data_ptr<scalar_t>(), gFo, ptr(gx), ptr(gv),
                                      ptr(gC), ptr(gF), ptr(gm), ptr(gV), ptr(gmu), ptr(glam), ptr(gS), ptr(gcol),
                                      ptr(gq), ptr(gJp), p.has_viscosity ? ptr(geta) : nullptr, gimp,
                                      out.size() == 14 ? ptr(out[13]) : nullptr, threading.by_element());
    } else if (gimp != nullptr) {
      impulse_backward_batch<scalar_t>(D, p.has_viscosity, p, a, need, in, grad_x.data_ptr<scalar_t>(),
                                       grad_v.data_ptr<scalar_t>(), grad_C.data_ptr<scalar_t>(), gFo, ptr(gx),
                                       ptr(gv), ptr(gC), ptr(gF), ptr(gm), ptr(gV), ptr(gmu), ptr(glam), ptr(gS),
                                       ptr(gcol), ptr(gq), ptr(gJp), p.has_viscosity ? ptr(geta) : nullptr, gimp,
                                       threading.by_element());
    } else if (p.has_viscosity) {
      viscous_backward_batch<scalar_t>(D, p, a, need, in, grad_x.data_ptr<scalar_t>(), grad_v.data_ptr<scalar_t>(),
                                       grad_C.data_ptr<scalar_t>(), gFo, ptr(gx), ptr(gv), ptr(gC), ptr(gF), ptr(gm),
                                       ptr(gV), ptr(gmu), ptr(glam), ptr(gS), ptr(gcol), ptr(gq), ptr(gJp),
                                       ptr(geta), threading.by_element());
    } else {
      auto run = D == 2 ? backward_batch<scalar_t, 2, false> : backward_batch<scalar_t, 3, false>;
      run(p, a, need, in, grad_x.data_ptr<scalar_t>(), grad_v.data_ptr<scalar_t>(), grad_C.data_ptr<scalar_t>(),
          gFo, ptr(gx), ptr(gv), ptr(gC), ptr(gF), ptr(gm), ptr(gV), ptr(gmu), ptr(glam), ptr(gS), ptr(gcol),
          ptr(gq), ptr(gJp), nullptr, threading.by_element(), nullptr);
    }
  });
  threading.done();
  return out;
}

}  // namespace

TORCH_LIBRARY_IMPL(torchmpm, CPU, m) {
  m.impl("mpm_step_forward", &mpm_step_forward_cpu);
  m.impl("mpm_step_backward", &mpm_step_backward_cpu);
}

// How CPU steps use threads (adaptive_threads.h); torchmpm/cpu_threads.py wraps them.
TORCH_LIBRARY_FRAGMENT(torchmpm, m) {
  m.def("set_cpu_thread_policy(str policy) -> ()", [](std::string policy) { set_thread_policy(policy); });
  m.def("cpu_thread_policy() -> str", []() { return thread_policy_name(); });
  m.def("cpu_thread_stats() -> float[]", []() { return thread_choice_stats(); });
  m.def("_cpu_thread_record_injected(int kind, int particles, int threads, float parallel_ns, float serial_ns) -> bool",
        &record_injected_step);
}

}  // namespace cpu
}  // namespace torchmpm
