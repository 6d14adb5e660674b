// Host-side glue shared by the CPU and CUDA drivers: argument checks on the op
// inputs and the StepParams they describe. Only ATen headers, so nvcc compiles
// it quickly.
#pragma once

#include <ATen/core/Tensor.h>
#include <ATen/core/List.h>
#include <ATen/ops/aminmax.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/empty_like.h>
#include <c10/util/Exception.h>

#include <cmath>
#include <cstring>
#include <string>
#include <tuple>
#include <vector>

#include "colliders_host.h"
#include "torchmpm/multi_field.h"
#include "torchmpm/particle_material.h"
#include "torchmpm/step_math.h"
#include "torchmpm/step_params.h"

namespace torchmpm {

// What the forward and backward ops get besides tensors.
struct StepArgs {
  double dx, dt;
  std::vector<int64_t> grid_res;
  std::vector<double> gravity;
  int64_t bound;
  double friction;
  int64_t material;
};

inline StepArgs step_args(double dx, double dt, at::IntArrayRef grid_res, at::ArrayRef<double> gravity,
                          int64_t bound, double friction, int64_t material) {
  return StepArgs{dx, dt, grid_res.vec(), gravity.vec(), bound, friction, material};
}

inline bool given(const c10::optional<at::Tensor>& t) { return t.has_value() && t->defined(); }

template <typename T>
StepInputs<T> step_inputs(const at::Tensor& x, const at::Tensor& v, const at::Tensor& C, const at::Tensor& F,
                          const at::Tensor& mass, const at::Tensor& volume, const at::Tensor& mu,
                          const at::Tensor& lam, const c10::optional<at::Tensor>& act,
                          const c10::optional<at::Tensor>& material_id, const c10::optional<at::Tensor>& plastic,
                          const c10::optional<at::Tensor>& Jp, const c10::optional<at::Tensor>& viscosity) {
  StepInputs<T> in{};
  in.viscosity = given(viscosity) ? viscosity->data_ptr<T>() : nullptr;
  in.material_id = given(material_id) ? material_id->data_ptr<int32_t>() : nullptr;
  in.plastic = given(plastic) ? plastic->data_ptr<T>() : nullptr;
  in.Jp = given(Jp) ? Jp->data_ptr<T>() : nullptr;
  in.x = x.data_ptr<T>();
  in.v = v.data_ptr<T>();
  in.C = C.data_ptr<T>();
  in.F = F.data_ptr<T>();
  in.mass = mass.data_ptr<T>();
  in.volume = volume.data_ptr<T>();
  in.mu = mu.data_ptr<T>();
  in.lam = lam.data_ptr<T>();
  in.S = (act.has_value() && act->defined()) ? act->data_ptr<T>() : nullptr;
  return in;
}

inline void check_tensor(const at::Tensor& t, const char* name, const at::Tensor& ref,
                         std::vector<int64_t> shape, bool contiguous = true) {
  TORCH_CHECK(t.defined(), "torchmpm: ", name, " is undefined");
  TORCH_CHECK(t.sizes() == at::IntArrayRef(shape), "torchmpm: ", name, " must have shape ",
              at::IntArrayRef(shape), ", got ", t.sizes());
  TORCH_CHECK(t.scalar_type() == ref.scalar_type(), "torchmpm: ", name, " has dtype ", t.scalar_type(),
              " but x has ", ref.scalar_type());
  TORCH_CHECK(t.device() == ref.device(), "torchmpm: ", name, " is on ", t.device(), " but x is on ",
              ref.device());
  TORCH_CHECK(!contiguous || t.is_contiguous(), "torchmpm: ", name, " must be contiguous");
}

// A per-particle tensor [B, N] or [B, N, K] of any strides (typically an [N]
// parameter expanded over the batch: stride 0) as the kernels read it, dense
// and row-major. On the CPU the copy runs here, on the calling thread: ATen's
// copy of more than 32,768 elements runs on its OpenMP team, whose idle
// threads then spin for milliseconds beside the step's own threads (a batch
// of 8 cube3d-8k scenes: two threads no faster than one quiet, 1.4x slower
// beside two trainers; docs/benchmarks.md, "Threads under load"; before and after:
// git show 4eb5757:benchmarks/RESULTS.md, "Per-particle parameters without PyTorch's copy").
inline at::Tensor dense_per_particle(const at::Tensor& t) {
  if (t.is_contiguous()) return t;
  if (!t.device().is_cpu()) return t.contiguous();
  TORCH_CHECK(t.dim() == 2 || t.dim() == 3, "torchmpm: a per-particle tensor must be [B, N] or [B, N, K], got ",
              t.sizes());
  at::Tensor out = at::empty(t.sizes(), t.options());
  const int64_t B = t.size(0), N = t.size(1), K = t.dim() == 3 ? t.size(2) : 1;
  const int64_t s0 = t.stride(0), s1 = t.stride(1), s2 = t.dim() == 3 ? t.stride(2) : 1;
  const bool rows_dense = s2 == 1 && (s1 == K || N == 1);
  const size_t item = t.element_size();
  const char* src = static_cast<const char*>(t.const_data_ptr());
  char* dst = static_cast<char*>(out.data_ptr());
  for (int64_t b = 0; b < B; ++b) {
    if (rows_dense) {
      std::memcpy(dst + b * N * K * item, src + b * s0 * item, N * K * item);
      continue;
    }
    for (int64_t p = 0; p < N; ++p)
      for (int64_t k = 0; k < K; ++k)
        std::memcpy(dst + ((b * N + p) * K + k) * item, src + (b * s0 + p * s1 + k * s2) * item, item);
  }
  return out;
}

// dst = src, both of the same sizes and dtype; on the CPU, where both are
// dense, a memcpy on the calling thread (dense_per_particle says why).
inline void copy_on_calling_thread(at::Tensor& dst, const at::Tensor& src) {
  if (dst.device().is_cpu() && src.device().is_cpu() && dst.is_contiguous() && src.is_contiguous() &&
      dst.sizes() == src.sizes() && dst.scalar_type() == src.scalar_type()) {
    std::memcpy(dst.data_ptr(), src.const_data_ptr(), src.nbytes());
  } else {
    dst.copy_(src);
  }
}

// A tensor made by empty(like), zero; on the CPU the fill is a memset on the
// calling thread (dense_per_particle says why).
inline at::Tensor zeros_on_calling_thread(const at::Tensor& like, at::Tensor (*empty)(const at::Tensor&)) {
  at::Tensor z = empty(like);
  if (z.device().is_cpu() && z.is_contiguous()) {
    std::memset(z.data_ptr(), 0, z.nbytes());
  } else {
    z.zero_();
  }
  return z;
}

// The step's per-particle inputs (mass, volume, mu, lam, and material_id,
// plastic, Jp and viscosity where given), each dense (dense_per_particle); what
// the drivers hand the kernels.
struct DenseParameters {
  at::Tensor mass, volume, mu, lam;
  c10::optional<at::Tensor> material_id, plastic, Jp, viscosity;
  DenseParameters(const at::Tensor& m, const at::Tensor& V, const at::Tensor& u, const at::Tensor& l,
                  const c10::optional<at::Tensor>& ids, const c10::optional<at::Tensor>& q,
                  const c10::optional<at::Tensor>& J, const c10::optional<at::Tensor>& eta)
      : mass(dense_per_particle(m)), volume(dense_per_particle(V)), mu(dense_per_particle(u)),
        lam(dense_per_particle(l)) {
    if (ids.has_value() && ids->defined()) material_id = dense_per_particle(*ids);
    if (q.has_value() && q->defined()) plastic = dense_per_particle(*q);
    if (J.has_value() && J->defined()) Jp = dense_per_particle(*J);
    if (eta.has_value() && eta->defined()) viscosity = dense_per_particle(*eta);
  }
};

// Checks the step's optional viscosity (schemas.h): [B, N] of x's dtype and
// device, any strides. Its values (finite, >= 0) are the Python API's to check.
inline void check_viscosity(const at::Tensor& x, const c10::optional<at::Tensor>& viscosity) {
  if (given(viscosity)) check_tensor(*viscosity, "viscosity", x, {x.size(0), x.size(1)}, false);
}

// Checks the step's tensors; returns dim.
inline int check_step_inputs(const at::Tensor& x, const at::Tensor& v, const at::Tensor& C,
                             const at::Tensor& F, const at::Tensor& mass, const at::Tensor& volume,
                             const at::Tensor& mu, const at::Tensor& lam,
                             const c10::optional<at::Tensor>& actuation) {
  TORCH_CHECK(x.dim() == 3 && (x.size(2) == 2 || x.size(2) == 3),
              "torchmpm: x must have shape [B, N, dim] with dim 2 or 3, got ", x.sizes());
  TORCH_CHECK(x.scalar_type() == at::kFloat || x.scalar_type() == at::kDouble,
              "torchmpm: x must be float32 or float64, got ", x.scalar_type());
  const int64_t B = x.size(0), N = x.size(1), D = x.size(2);
  check_tensor(x, "x", x, {B, N, D});
  check_tensor(v, "v", x, {B, N, D});
  check_tensor(C, "C", x, {B, N, D, D});
  check_tensor(F, "F", x, {B, N, D, D});
  // Any strides: the drivers make them dense (DenseParameters).
  check_tensor(mass, "mass", x, {B, N}, false);
  check_tensor(volume, "volume", x, {B, N}, false);
  check_tensor(mu, "mu", x, {B, N}, false);
  check_tensor(lam, "lam", x, {B, N}, false);
  if (actuation.has_value() && actuation->defined()) check_tensor(*actuation, "actuation", x, {B, N, D, D});
  return static_cast<int>(D);
}

// Whether the step runs the material path (particle_material.h): a material per
// particle, or one model with a return map; then the forward returns F_trial.
inline bool material_path(int64_t material) { return material_path_of(static_cast<int>(material)); }

// Checks the material inputs of a step (schemas.h: material, material_id, plastic, Jp).
inline void check_material_inputs(const at::Tensor& x, int64_t material, const c10::optional<at::Tensor>& material_id,
                                  const c10::optional<at::Tensor>& plastic, const c10::optional<at::Tensor>& Jp) {
  const int64_t B = x.size(0), N = x.size(1);
  TORCH_CHECK(material >= -1 && material < kNumMaterials, "torchmpm: unknown material id ", material, " (0..",
              kNumMaterials - 1, ", see torchmpm/materials/table.py, or -1 for a material per particle)");
  if (material < 0) {
    TORCH_CHECK(given(material_id), "torchmpm: material -1 (one per particle) needs material_id");
    const at::Tensor& m = *material_id;
    TORCH_CHECK(m.scalar_type() == at::kInt && m.sizes() == at::IntArrayRef({B, N}) && m.device() == x.device(),
                "torchmpm: material_id must be an int32 tensor [", B, ", ", N, "] on ", x.device(),
                ", got ", m.scalar_type(), " ", m.sizes(), " on ", m.device());
  }
  if (given(plastic)) check_tensor(*plastic, "plastic", x, {B, N, PlasticParams<double>::kSize}, false);
  TORCH_CHECK(given(plastic) || !(material < 0 || material_param_count(static_cast<int>(material)) > 0),
              "torchmpm: material ", material, " needs the plastic parameters [B, N, ", PlasticParams<double>::kSize,
              "]");
  if (given(Jp)) check_tensor(*Jp, "Jp", x, {B, N}, false);
  TORCH_CHECK(given(Jp) || material != kSnow, "torchmpm: snow (material ", int(kSnow), ") needs Jp [B, N]");
}

inline at::Tensor plain_empty_like(const at::Tensor& t) { return at::empty_like(t); }

// The forward's outputs (x, v, C, F, Jp, F_trial, impulse), each made by
// empty(like). Jp: a copy of the input that the kernels update for snow, empty
// without one; F_trial: G2P's F* before the return map (the backward's input),
// empty off the material path; impulse: with collider_impulse, the impulse each
// collider receives [B, K, ImpulseLayout::kStride] (zeros; the kernels add),
// else empty.
using ForwardOutputs =
    std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>;

inline ForwardOutputs forward_outputs(const at::Tensor& x, const at::Tensor& v, const at::Tensor& C,
                                      const at::Tensor& F, const c10::optional<at::Tensor>& Jp, bool with_trial,
                                      int64_t impulse_colliders,
                                      at::Tensor (*empty)(const at::Tensor&) = plain_empty_like) {
  at::Tensor Jp_out = at::empty({0}, x.options());
  if (given(Jp)) {
    Jp_out = empty(*Jp);
    copy_on_calling_thread(Jp_out, *Jp);
  }
  at::Tensor impulse = at::empty({0}, x.options());
  if (impulse_colliders > 0)
    impulse = zeros_on_calling_thread(at::empty({x.size(0), impulse_colliders, ImpulseLayout::kStride}, x.options()),
                                      empty);
  return {empty(x),  empty(v), empty(C), empty(F), Jp_out, with_trial ? empty(F) : at::empty({0}, x.options()),
          impulse};
}

// The colliders whose impulses the forward sums (collider_impulse): all of
// them, or none.
inline int64_t impulse_colliders(bool collider_impulse, const c10::optional<at::Tensor>& params) {
  return collider_impulse && has_colliders(params) ? params->size(1) : 0;
}

// grad_impulse, the cotangent of the forward's impulse output: [B, K,
// ImpulseLayout::kStride] like x, or undefined / empty (no impulse cotangent).
inline bool check_grad_impulse(const c10::optional<at::Tensor>& grad_impulse,
                               const c10::optional<at::Tensor>& params, const at::Tensor& x) {
  if (!(grad_impulse.has_value() && grad_impulse->defined() && grad_impulse->numel() > 0)) return false;
  TORCH_CHECK(has_colliders(params), "torchmpm: grad_impulse given without colliders");
  check_tensor(*grad_impulse, "grad_impulse", x, {x.size(0), params->size(1), ImpulseLayout::kStride});
  return true;
}

// The backward's common preamble: checks the cotangents of (x, v, C, F) and turns
// needs_grad (13 flags: x, v, C, F, mass, volume, mu, lam, actuation,
// collider_params, plastic, Jp, viscosity) into a mask; flag 9 is
// collider_grad_needed's. Also checks the material inputs, viscosity, F_trial
// and grad_Jp.
inline GradMask backward_mask(const at::Tensor& grad_x, const at::Tensor& grad_v, const at::Tensor& grad_C,
                              const at::Tensor& grad_F, const at::Tensor& x,
                              const c10::optional<at::Tensor>& actuation, int64_t material,
                              const c10::optional<at::Tensor>& material_id, const c10::optional<at::Tensor>& plastic,
                              const c10::optional<at::Tensor>& Jp, const c10::optional<at::Tensor>& F_trial,
                              const c10::optional<at::Tensor>& grad_Jp, const c10::List<bool>& needs_grad,
                              const c10::optional<at::Tensor>& viscosity) {
  const int64_t B = x.size(0), N = x.size(1), D = x.size(2);
  check_tensor(grad_x, "grad_x", x, {B, N, D});
  check_tensor(grad_v, "grad_v", x, {B, N, D});
  check_tensor(grad_C, "grad_C", x, {B, N, D, D});
  check_tensor(grad_F, "grad_F", x, {B, N, D, D});
  check_material_inputs(x, material, material_id, plastic, Jp);
  check_viscosity(x, viscosity);
  if (material_path(material)) {
    TORCH_CHECK(given(F_trial), "torchmpm: the backward of material ", material,
                " needs F_trial (the forward's sixth output)");
    check_tensor(*F_trial, "F_trial", x, {B, N, D, D});
  }
  if (given(grad_Jp) && grad_Jp->numel() > 0) {
    TORCH_CHECK(given(Jp), "torchmpm: grad_Jp given without Jp");
    check_tensor(*grad_Jp, "grad_Jp", x, {B, N});
  }
  TORCH_CHECK(needs_grad.size() == 13 || needs_grad.size() == 14,
              "torchmpm: needs_grad must have 13 entries (14 with field_friction), got ", needs_grad.size());
  return GradMask{needs_grad[0],
                  needs_grad[1],
                  needs_grad[2],
                  needs_grad[3],
                  needs_grad[4],
                  needs_grad[5],
                  needs_grad[6],
                  needs_grad[7],
                  needs_grad[8] && given(actuation),
                  needs_grad[10] && given(plastic),
                  needs_grad[11] && given(Jp),
                  needs_grad[12] && given(viscosity)};
}

inline bool collider_grad_needed(const c10::List<bool>& needs_grad, const c10::optional<at::Tensor>& params) {
  return needs_grad.size() >= 13 && needs_grad[9] && has_colliders(params);
}

// The fields of a step (schemas.h): field [B, N] int32 with indices in [0, K),
// field_friction [K, K] of x's dtype and device (entries >= 0, inf: sticky; the
// entries k < l are read), field_contact_distance None (no gap criterion) or
// >= 0. Returns K, 1 without fields: one field is the step without them, and
// runs its passes (bitwise the same).
inline int check_fields(const at::Tensor& x, const c10::optional<at::Tensor>& field,
                        const c10::optional<at::Tensor>& field_friction, c10::optional<double> distance) {
  if (!given(field)) {
    TORCH_CHECK_VALUE(!given(field_friction) && !distance.has_value(),
                      "torchmpm: field_friction and field_contact_distance need field (a field index per particle)");
    return 1;
  }
  const int64_t B = x.size(0), N = x.size(1);
  const at::Tensor& f = *field;
  TORCH_CHECK_VALUE(f.scalar_type() == at::kInt && f.sizes() == at::IntArrayRef({B, N}) && f.device() == x.device() &&
                        f.is_contiguous(),
                    "torchmpm: field must be a contiguous int32 tensor [", B, ", ", N, "] on ", x.device(), ", got ",
                    f.scalar_type(), " ", f.sizes(), " on ", f.device());
  TORCH_CHECK_VALUE(given(field_friction), "torchmpm: field needs field_friction, the [K, K] pair coefficients");
  const at::Tensor& c = *field_friction;
  TORCH_CHECK_VALUE(c.dim() == 2 && c.size(0) == c.size(1) && c.size(0) >= 1,
                    "torchmpm: field_friction must be a [K, K] tensor of pair coefficients, got ", c.sizes());
  check_tensor(c, "field_friction", x, {c.size(0), c.size(0)});
  const int64_t K = c.size(0);
  TORCH_CHECK_VALUE(K <= kMaxFields, "torchmpm: field_friction is [", K, ", ", K, "]: the kernels take at most ",
                    kMaxFields, " fields (torchmpm.reference.mpm_step takes any number)");
  TORCH_CHECK_VALUE(!distance.has_value() || *distance >= 0,
                    "torchmpm: field_contact_distance must be a length >= 0 (None: no gap criterion), got ",
                    distance.value_or(0.0));
  const at::Tensor host = c.to(at::kCPU, at::kDouble).contiguous();
  const double* cv = host.data_ptr<double>();
  for (int64_t k = 0; k < K; ++k)
    for (int64_t l = k + 1; l < K; ++l)
      TORCH_CHECK_VALUE(cv[k * K + l] >= 0, "torchmpm: field_friction[", k, ", ", l,
                        "] must be a coefficient >= 0 (inf: sticky), got ", cv[k * K + l]);
  if (f.numel() > 0) {
    const auto range = at::aminmax(f);
    const int lo = std::get<0>(range).item<int>(), hi = std::get<1>(range).item<int>();
    TORCH_CHECK_VALUE(lo >= 0 && hi < K, "torchmpm: field holds indices in [", lo, ", ", hi,
                      "], but field_friction is [", K, ", ", K, "]: indices must be in [0, ", K, ")");
  }
  return static_cast<int>(K);
}

template <typename T>
FieldContact<T> field_contact(const at::Tensor& field_friction, c10::optional<double> distance) {
  return FieldContact<T>{static_cast<int>(field_friction.size(0)), field_friction.data_ptr<T>(),
                         T(distance.value_or(0.0)), distance.has_value()};
}

// The backward's cotangent of field_friction (its 14th output, when needs_grad has
// 14 flags): zeros to add to where it is wanted and there is a field_friction,
// else empty.
inline at::Tensor field_friction_grad_output(const c10::List<bool>& needs_grad, const at::Tensor& x,
                                             const c10::optional<at::Tensor>& field_friction,
                                             at::Tensor (*empty)(const at::Tensor&)) {
  if (needs_grad.size() == 14 && needs_grad[13] && given(field_friction))
    return zeros_on_calling_thread(*field_friction, empty);
  return at::empty({0}, x.options());
}

// The backward's outputs in schema order, each made by empty(like); an unneeded
// gradient is an empty tensor. The collider gradient starts at zero (the
// kernels add to it).
inline std::vector<at::Tensor> backward_outputs(const GradMask& need, const at::Tensor& x, const at::Tensor& v,
                                                const at::Tensor& C, const at::Tensor& F, const at::Tensor& mass,
                                                const at::Tensor& volume, const at::Tensor& mu,
                                                const at::Tensor& lam, const c10::optional<at::Tensor>& actuation,
                                                const c10::optional<at::Tensor>& collider_params,
                                                bool need_colliders, const c10::optional<at::Tensor>& plastic,
                                                const c10::optional<at::Tensor>& Jp,
                                                const c10::optional<at::Tensor>& viscosity,
                                                at::Tensor (*empty)(const at::Tensor&) = plain_empty_like) {
  auto make = [&](bool want, const at::Tensor& like) { return want ? empty(like) : at::empty({0}, x.options()); };
  // The plastic and Jp gradients start at zero too (the material path adds to them).
  return {make(need.x, x),         make(need.v, v),           make(need.C, C),
          make(need.F, F),         make(need.mass, mass),     make(need.volume, volume),
          make(need.mu, mu),       make(need.lam, lam),
          need.actuation ? empty(*actuation) : at::empty({0}, x.options()),
          need_colliders ? zeros_on_calling_thread(*collider_params, empty) : at::empty({0}, x.options()),
          need.plastic ? zeros_on_calling_thread(*plastic, empty) : at::empty({0}, x.options()),
          need.Jp ? zeros_on_calling_thread(*Jp, empty) : at::empty({0}, x.options()),
          need.viscosity ? empty(*viscosity) : at::empty({0}, x.options())};
}

template <typename T>
StepParams<T> make_params(const StepArgs& a, int dim, int64_t B, int64_t N, bool has_actuation,
                          bool has_viscosity) {
  TORCH_CHECK(a.dx > 0 && std::isfinite(a.dx), "torchmpm: dx must be finite and > 0, got ", a.dx);
  TORCH_CHECK(a.dt > 0 && std::isfinite(a.dt), "torchmpm: dt must be finite and > 0, got ", a.dt);
  TORCH_CHECK(static_cast<int>(a.grid_res.size()) == dim, "torchmpm: grid_res must have ", dim,
              " entries, got ", a.grid_res.size());
  TORCH_CHECK(static_cast<int>(a.gravity.size()) == dim, "torchmpm: gravity must have ", dim,
              " entries, got ", a.gravity.size());
  TORCH_CHECK(a.bound >= 0, "torchmpm: bound must be >= 0, got ", a.bound);
  TORCH_CHECK(a.friction >= 0, "torchmpm: friction must be >= 0, got ", a.friction);
  TORCH_CHECK(a.material >= -1 && a.material < kNumMaterials, "torchmpm: unknown material id ", a.material,
              " (valid ids: 0..", kNumMaterials - 1, ", see torchmpm/materials/table.py, or -1 for one per particle)");
  StepParams<T> p{};
  p.dx = T(a.dx);
  p.inv_dx = T(1.0 / a.dx);
  p.dt = T(a.dt);
  p.n_nodes = 1;
  for (int d = 0; d < 3; ++d) {
    p.gravity[d] = d < dim ? T(a.gravity[d]) : T(0);
    p.res[d] = d < dim ? static_cast<int>(a.grid_res[d]) : 1;
    if (d < dim) {
      TORCH_CHECK(a.grid_res[d] >= 3 && a.grid_res[d] < (1 << 20), "torchmpm: grid_res must be in [3, 2^20), got ",
                  a.grid_res[d]);
      p.n_nodes *= a.grid_res[d];
    }
    p.boundary.res[d] = p.res[d];
  }
  p.boundary.bound = static_cast<int>(a.bound);
  p.boundary.friction = std::isinf(a.friction) ? 0.0 : a.friction;
  p.boundary.sticky = std::isinf(a.friction);
  p.material = static_cast<int>(a.material);
  p.batch = B;
  p.n_particles = N;
  p.has_actuation = has_actuation;
  p.has_viscosity = has_viscosity;
  return p;
}

inline std::string out_of_grid_message(int64_t count, int64_t first_flat, int64_t N,
                                       const std::vector<int64_t>& res) {
  std::string r = "(";
  for (size_t i = 0; i < res.size(); ++i) r += (i ? ", " : "") + std::to_string(res[i]);
  r += res.size() == 1 ? ",)" : ")";
  return std::to_string(count) + " particle(s) have a stencil outside the grid of " + r +
         " nodes (first: particle " + std::to_string(first_flat % N) + " of batch " +
         std::to_string(first_flat / N) +
         "); every particle needs 0 <= floor(x/dx - 0.5) and floor(x/dx - 0.5) + 2 <= R - 1 on each axis, "
         "and a finite position";
}

}  // namespace torchmpm
