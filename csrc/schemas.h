// The operator schemas of torchmpm, defined once: csrc/ops.cpp registers them
// under torchmpm::, the CUDA emulation (.ci/cuda_emu/emu_ops.cpp) under
// torchmpm_emu::. Fake kernels and autograd: torchmpm/ops/step_op.py.
#pragma once

namespace torchmpm {
namespace schema {

// One step n -> n+1 (docs/physics.md). Per-particle parameters are [B, N];
// material: an id of torchmpm/materials.py; friction inf = sticky walls.
// collider_params: [1 or B, K, 32] packed colliders (torchmpm/colliders/packing.py;
// layout: ColliderLayout in include/torchmpm/colliders.h), collider_data: the
// samples of the sampled ones; both None without colliders. material -1: one
// per particle, material_id [B, N] int32; plastic: [B, N, 5] (yield stress,
// friction angle in degrees, theta_c, theta_s, xi; PlasticParams in
// include/torchmpm/plasticity.h), needed for snow, sand, von Mises and -1; Jp:
// snow's [B, N] plastic volume ratio (docs/physics.md); viscosity: the
// [B, N] Kelvin-Voigt viscosity eta_p >= 0 (docs/physics.md; None: none,
// today's step bitwise). collider_impulse: also return the impulse each collider
// receives from the grid [B, K, 8] (free bodies). field: [B, N] int32 field
// index per particle, field_friction: [K, K] pair coefficients (inf: sticky),
// field_contact_distance: the gap criterion's h (None: none), all three for
// multi-field contact (docs/physics.md; field None: one grid, bitwise the step
// without; K = 1 the same). Returns (x, v, C, F, Jp, F_trial, impulse): the new
// Jp (empty without Jp), G2P's F* before the return map (empty for the elastic
// models), which the backward takes back, and the impulses (empty without).
inline constexpr const char* kStepForward =
    "mpm_step_forward(Tensor x, Tensor v, Tensor C, Tensor F, Tensor mass, Tensor volume, Tensor mu, "
    "Tensor lam, Tensor? actuation, float dx, float dt, int[] grid_res, float[] gravity, int bound, "
    "float friction, int material, Tensor? collider_params=None, Tensor? collider_data=None, "
    "Tensor? material_id=None, Tensor? plastic=None, Tensor? Jp=None, Tensor? viscosity=None, "
    "bool collider_impulse=False, Tensor? field=None, Tensor? field_friction=None, "
    "float? field_contact_distance=None) -> (Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor)";

// Hand-derived backward. Returns the cotangents of (x, v, C, F, mass, volume,
// mu, lam, actuation, collider_params, plastic, Jp, viscosity) and, with a
// 14th flag, of field_friction; an entry whose needs_grad (13 or 14 flags) is
// false is an empty tensor. F_trial: the forward's sixth output; grad_Jp: the
// cotangent of its fifth (or None); grad_impulse: of its seventh (or None);
// viscosity and the fields: the forward's.
inline constexpr const char* kStepBackward =
    "mpm_step_backward(Tensor grad_x, Tensor grad_v, Tensor grad_C, Tensor grad_F, Tensor x, Tensor v, "
    "Tensor C, Tensor F, Tensor mass, Tensor volume, Tensor mu, Tensor lam, Tensor? actuation, float dx, "
    "float dt, int[] grid_res, float[] gravity, int bound, float friction, int material, "
    "Tensor? collider_params, Tensor? collider_data, Tensor? material_id, Tensor? plastic, Tensor? Jp, "
    "Tensor? F_trial, Tensor? grad_Jp, bool[] needs_grad, Tensor? viscosity=None, Tensor? grad_impulse=None, "
    "Tensor? field=None, Tensor? field_friction=None, float? field_contact_distance=None) -> Tensor[]";

// The actuation stress the step takes: S [B, N, dim, dim] from activation
// [B, n_actuators], channel [N, m] int64 (slot k of particle p drives
// basis[p, k]; n_actuators marks an unused slot) and basis [N, m, dim, dim]
// (include/torchmpm/actuation.h). The backward returns the cotangents of
// (activation, basis); an entry whose needs_grad is false is an empty tensor.
inline constexpr const char* kActuationStress =
    "actuation_stress(Tensor activation, Tensor channel, Tensor basis, float strength) -> Tensor";
inline constexpr const char* kActuationStressBackward =
    "actuation_stress_backward(Tensor grad_stress, Tensor activation, Tensor channel, Tensor basis, "
    "float strength, bool[] needs_grad) -> Tensor[]";

// A free body's pose update (include/torchmpm/rigid_body.h): (t', Q', w') from
// the pose (t [B, nb, dim], Q [B, nb, dim, dim]), the new velocity u and world
// angular momentum h ([B, nb, 1 or 3]) and the body-frame inverse inertia
// ([nb, 1]: 2D or isotropic; [nb, 3, 3]). The backward returns the cotangents
// of (t, Q, u, h, inv_inertia); an entry whose needs_grad is false is empty.
inline constexpr const char* kBodyPoseUpdate =
    "body_pose_update(Tensor t, Tensor Q, Tensor u, Tensor h, Tensor inv_inertia, float dt) -> (Tensor, Tensor, Tensor)";
inline constexpr const char* kBodyPoseUpdateBackward =
    "body_pose_update_backward(Tensor grad_t, Tensor grad_Q, Tensor grad_w, Tensor Q, Tensor h, "
    "Tensor inv_inertia, float dt, bool[] needs_grad) -> Tensor[]";

// A free body's velocities after the grid's impulse and gravity, the contact
// cull, and the pose those velocities give (include/torchmpm/rigid_body.h):
// (u*, h*, w*, keep, t', Q', w') from the pose, the velocities (u, w), impulse
// [B, nb, 8] (J, L), mass [nb], inertia and inv_inertia ([nb, 1] or
// [nb, 3, 3]), dt_gravity [dim], and for the cull radius [nb], the planes'
// normals [P, dim] and offsets [1 or B, P], and plane_speed [B, nb, P] (None:
// every plane at rest). keep [nb, P (+ nb)] is bool. The backward returns the
// cotangents of (t, Q, u, w, impulse, mass, inertia, inv_inertia).
inline constexpr const char* kBodyUpdate =
    "body_update(Tensor t, Tensor Q, Tensor u, Tensor w, Tensor impulse, Tensor mass, Tensor inertia, "
    "Tensor inv_inertia, Tensor dt_gravity, Tensor radius, Tensor normals, Tensor offsets, Tensor? plane_speed, "
    "float slop, float dt) -> (Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor)";
inline constexpr const char* kBodyUpdateBackward =
    "body_update_backward(Tensor grad_u, Tensor grad_h, Tensor grad_w, Tensor grad_t_free, Tensor grad_Q_free, "
    "Tensor grad_w_free, Tensor t, Tensor Q, Tensor u, Tensor w, Tensor impulse, Tensor mass, Tensor inertia, "
    "Tensor inv_inertia, Tensor dt_gravity, float dt, bool[] needs_grad) -> Tensor[]";

// An open-loop rollout of T steps as one call (torchmpm/simulator/open_loop.py):
// step t takes the actuation stress of table[t] ([T, B, n_actuators]) and the
// elastic step of one material, no colliders. Returns the final (x, v, C, F),
// then with keep the inputs of steps 1 .. T-1, four tensors each. first_step:
// the rollout's index of step 0, which a step's error message names.
inline constexpr const char* kOpenLoopRollout =
    "open_loop_rollout(Tensor table, Tensor channel, Tensor basis, float strength, Tensor x, Tensor v, "
    "Tensor C, Tensor F, Tensor mass, Tensor volume, Tensor mu, Tensor lam, float dx, float dt, "
    "int[] grid_res, float[] gravity, int bound, float friction, int material, bool keep, "
    "int first_step=0) -> Tensor[]";

// Its backward: states are the inputs of steps 0 .. T-1, four tensors each;
// needs_grad and the result follow (table, x, v, C, F, mass, volume, mu, lam),
// an entry not needed being an empty tensor. Every gradient is summed as
// autograd sums it over the same steps taken one node at a time.
inline constexpr const char* kOpenLoopRolloutBackward =
    "open_loop_rollout_backward(Tensor grad_x, Tensor grad_v, Tensor grad_C, Tensor grad_F, Tensor table, "
    "Tensor channel, Tensor basis, float strength, Tensor[] states, Tensor mass, Tensor volume, Tensor mu, "
    "Tensor lam, float dx, float dt, int[] grid_res, float[] gravity, int bound, float friction, "
    "int material, bool[] needs_grad) -> Tensor[]";

}  // namespace schema
}  // namespace torchmpm
