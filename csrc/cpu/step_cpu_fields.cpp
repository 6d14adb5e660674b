// The CPU ops for a step with multi-field contact (field_step.h): argument
// checks, outputs and dispatch as mpm_step_forward_cpu / mpm_step_backward_cpu
// (step_cpu.cpp), over the passes of field_passes.h.
#include <ATen/Dispatch.h>
#include <ATen/ops/empty_like.h>

#include "field_step.h"

#include "field_passes.h"

namespace torchmpm {
namespace cpu {

int field_count(const at::Tensor& x, const c10::optional<at::Tensor>& field,
                const c10::optional<at::Tensor>& field_friction, c10::optional<double> field_contact_distance) {
  return check_fields(x, field, field_friction, field_contact_distance);
}

at::Tensor one_field_friction_grad(const c10::List<bool>& needs_grad, const at::Tensor& x,
                                   const c10::optional<at::Tensor>& field_friction) {
  return field_friction_grad_output(needs_grad, x, field_friction, empty_output);
}

namespace {

template <typename T>
FieldInputs<T> field_inputs(const at::Tensor& field, const at::Tensor& field_friction,
                            c10::optional<double> distance) {
  return FieldInputs<T>{field.data_ptr<int32_t>(), field_contact<T>(field_friction, distance)};
}

}  // namespace

ForwardOutputs fields_forward_cpu(const at::Tensor& x, const at::Tensor& v, const at::Tensor& C, const at::Tensor& F,
                                  const at::Tensor& mass, const at::Tensor& volume, const at::Tensor& mu,
                                  const at::Tensor& lam, const c10::optional<at::Tensor>& actuation, double dx,
                                  double dt, at::IntArrayRef grid_res, at::ArrayRef<double> gravity, int64_t bound,
                                  double friction, int64_t material, const c10::optional<at::Tensor>& collider_params,
                                  const c10::optional<at::Tensor>& collider_data,
                                  const c10::optional<at::Tensor>& material_id,
                                  const c10::optional<at::Tensor>& plastic, const c10::optional<at::Tensor>& Jp,
                                  const c10::optional<at::Tensor>& viscosity, bool collider_impulse,
                                  const at::Tensor& field, const at::Tensor& field_friction,
                                  c10::optional<double> field_contact_distance) {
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
                          scene_model(material, given(viscosity), true));
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "mpm_step_forward_cpu (fields)", [&] {
    auto p = make_params<scalar_t>(a, D, x.size(0), x.size(1), has_act, given(viscosity));
    p.colliders = collider_set<scalar_t>(collider_params, collider_data);
    const auto in = step_inputs<scalar_t>(x, v, C, F, dense.mass, dense.volume, dense.mu, dense.lam, actuation,
                                          dense.material_id, dense.plastic, dense.Jp, dense.viscosity);
    const FieldInputs<scalar_t> fi = field_inputs<scalar_t>(field, field_friction, field_contact_distance);
    auto ptr = [](at::Tensor& t) { return t.numel() ? t.data_ptr<scalar_t>() : nullptr; };
    auto run = p.has_viscosity ? (D == 2 ? fields_forward_all<scalar_t, 2, true> : fields_forward_all<scalar_t, 3, true>)
                               : (D == 2 ? fields_forward_all<scalar_t, 2, false>
                                         : fields_forward_all<scalar_t, 3, false>);
    run(p, a, in, fi, ptr(std::get<0>(out)), ptr(std::get<1>(out)), ptr(std::get<2>(out)), ptr(std::get<3>(out)),
        ptr(std::get<5>(out)), ptr(std::get<4>(out)), n_impulse > 0 ? ptr(std::get<6>(out)) : nullptr,
        threading.by_element());
  });
  threading.done();
  return out;
}

std::vector<at::Tensor> fields_backward_cpu(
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
    const at::Tensor& field, const at::Tensor& field_friction, c10::optional<double> field_contact_distance) {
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
  if (needs_grad.size() == 14) out.push_back(field_friction_grad_output(needs_grad, x, field_friction, empty_output));
  at::Tensor &gx = out[0], &gv = out[1], &gC = out[2], &gF = out[3], &gm = out[4], &gV = out[5], &gmu = out[6],
             &glam = out[7], &gS = out[8], &gcol = out[9], &gq = out[10], &gJp = out[11], &geta = out[12];
  if (N == 0) return out;
  const bool with_grad_Jp = given(grad_Jp) && grad_Jp->numel() > 0;
  StepThreading threading(step_kind(true, D, x.scalar_type() == at::kDouble), B, N,
                          scene_model(material, given(viscosity), true));
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "mpm_step_backward_cpu (fields)", [&] {
    auto p = make_params<scalar_t>(a, D, B, N, has_act, given(viscosity));
    p.colliders = collider_set<scalar_t>(collider_params, collider_data);
    const auto in = step_inputs<scalar_t>(x, v, C, F, dense.mass, dense.volume, dense.mu, dense.lam, actuation,
                                          dense.material_id, dense.plastic, dense.Jp, dense.viscosity);
    const FieldInputs<scalar_t> fi = field_inputs<scalar_t>(field, field_friction, field_contact_distance);
    auto ptr = [](at::Tensor& t) { return t.numel() ? t.data_ptr<scalar_t>() : nullptr; };
    const scalar_t* gFo = grad_F.data_ptr<scalar_t>();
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
    auto run = p.has_viscosity
                   ? (D == 2 ? fields_backward_all<scalar_t, 2, true> : fields_backward_all<scalar_t, 3, true>)
                   : (D == 2 ? fields_backward_all<scalar_t, 2, false> : fields_backward_all<scalar_t, 3, false>);
    run(p, a, need, in, fi, grad_x.data_ptr<scalar_t>(), grad_v.data_ptr<scalar_t>(), grad_C.data_ptr<scalar_t>(),
        gFo, ptr(gx), ptr(gv), ptr(gC), ptr(gF), ptr(gm), ptr(gV), ptr(gmu), ptr(glam), ptr(gS), ptr(gcol), ptr(gq),
        ptr(gJp), p.has_viscosity ? ptr(geta) : nullptr,
        with_grad_impulse ? grad_impulse->data_ptr<scalar_t>() : nullptr,
        out.size() == 14 ? ptr(out[13]) : nullptr, threading.by_element());
  });
  threading.done();
  return out;
}

}  // namespace cpu
}  // namespace torchmpm
