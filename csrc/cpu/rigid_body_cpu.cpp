// CPU kernels of a free body's update (include/torchmpm/rigid_body.h): the
// velocities with the contact cull, the pose, and their backwards. A body's
// update is some fifty tensor operations on [B, nb, ...] tensors in PyTorch,
// each costing more in dispatch than in arithmetic (and twice as much right
// after a step's passes have cooled the caches); here it is two loops over the
// bodies. Serial and in a fixed order: the mass and inertia cotangents are
// summed over the batch in order.
#include <ATen/Dispatch.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/zeros.h>
#include <torch/library.h>

#include <cmath>
#include <tuple>
#include <vector>

#include "torchmpm/rigid_body.h"

namespace torchmpm {
namespace cpu {
namespace {

// Dense copies (no copy when already dense): the Python side passes views (an expanded initial state, the
// bodies' columns of the step's impulse rows) without a call per tensor.
at::Tensor dense(const at::Tensor& x) { return x.contiguous(); }

// A backward's output: zeros shaped like `like` to add into when wanted, else an empty tensor.
at::Tensor zeros_or_empty(bool want, const at::Tensor& like) {
  return want ? at::zeros(like.sizes(), like.options()) : like.new_empty({0});
}

struct BodyShape {
  int64_t B, nb;
  int dim;
  bool scalar_inertia;
};

// Checks (t [B, nb, dim], Q [B, nb, dim, dim], h [B, nb, 1 or 3], inv_inertia [nb, 1] or, 3D, [nb, 3, 3]) and,
// when given, u [B, nb, dim].
BodyShape check_body_inputs(const char* op, const at::Tensor& t, const at::Tensor& Q, const at::Tensor* u,
                            const at::Tensor& h, const at::Tensor& inv_inertia, const char* h_name = "h") {
  TORCH_CHECK_VALUE(t.dim() == 3 && (t.size(2) == 2 || t.size(2) == 3), "torchmpm.", op,
                    ": t must have shape [B, nb, dim] with dim 2 or 3, got ", t.sizes());
  const int64_t B = t.size(0), nb = t.size(1), dim = t.size(2), W = dim == 2 ? 1 : 3;
  TORCH_CHECK_TYPE(t.scalar_type() == at::kFloat || t.scalar_type() == at::kDouble, "torchmpm.", op,
                   ": t must be float32 or float64, got ", t.scalar_type());
  TORCH_CHECK_VALUE(Q.sizes() == at::IntArrayRef({B, nb, dim, dim}), "torchmpm.", op, ": Q must have shape [", B, ", ",
                    nb, ", ", dim, ", ", dim, "], got ", Q.sizes());
  if (u) {
    TORCH_CHECK_VALUE(u->sizes() == t.sizes(), "torchmpm.", op, ": u must have shape [", B, ", ", nb, ", ", dim,
                      "], got ", u->sizes());
  }
  TORCH_CHECK_VALUE(h.sizes() == at::IntArrayRef({B, nb, W}), "torchmpm.", op, ": ", h_name, " must have shape [", B,
                    ", ", nb, ", ", W, "], got ", h.sizes());
  const bool scalar = inv_inertia.dim() == 2 && inv_inertia.size(0) == nb && inv_inertia.size(1) == 1;
  const bool matrix = dim == 3 && inv_inertia.sizes() == at::IntArrayRef({nb, 3, 3});
  TORCH_CHECK_VALUE(scalar || matrix, "torchmpm.", op, ": inv_inertia must have shape [", nb, ", 1]",
                    dim == 3 ? " or [nb, 3, 3]" : "", " (nb = ", nb, "), got ", inv_inertia.sizes());
  for (const at::Tensor* x : {&t, &Q, u, &h, &inv_inertia}) {
    if (!x) continue;
    TORCH_CHECK_TYPE(x->scalar_type() == t.scalar_type(), "torchmpm.", op, ": every input must have t's dtype ",
                     t.scalar_type(), ", got ", x->scalar_type());
    TORCH_CHECK(x->device().is_cpu(), "torchmpm.", op, " (CPU kernel): every input must be on the CPU, got ",
                x->device());
  }
  return {B, nb, static_cast<int>(dim), scalar};
}

// fn(std::integral_constant<int, D>, std::bool_constant<scalar>) for the body kind (2D is always scalar).
template <typename Fn>
void with_body_kind(const BodyShape& s, const Fn& fn) {
  if (s.dim == 2) {
    fn(std::integral_constant<int, 2>(), std::true_type());
  } else if (s.scalar_inertia) {
    fn(std::integral_constant<int, 3>(), std::true_type());
  } else {
    fn(std::integral_constant<int, 3>(), std::false_type());
  }
}

// Returns (t', Q', w').
std::tuple<at::Tensor, at::Tensor, at::Tensor> body_pose_update_cpu(const at::Tensor& t_in, const at::Tensor& Q_in,
                                                                    const at::Tensor& u_in, const at::Tensor& h_in,
                                                                    const at::Tensor& inv_inertia_in, double dt) {
  const at::Tensor t = dense(t_in), Q = dense(Q_in), u = dense(u_in), h = dense(h_in),
                   inv_inertia = dense(inv_inertia_in);
  const BodyShape s = check_body_inputs("body_pose_update", t, Q, &u, h, inv_inertia);
  at::Tensor t_out = at::empty(t.sizes(), t.options()), Q_out = at::empty(Q.sizes(), Q.options()),
             w_out = at::empty(h.sizes(), h.options());
  AT_DISPATCH_FLOATING_TYPES(t.scalar_type(), "body_pose_update_cpu", [&] {
    with_body_kind(s, [&](auto d_c, auto scalar_c) {
      constexpr int D = decltype(d_c)::value, W = D == 2 ? 1 : 3;
      constexpr bool S = decltype(scalar_c)::value;
      constexpr int NA = S ? 1 : 9;
      const scalar_t *tp = t.data_ptr<scalar_t>(), *Qp = Q.data_ptr<scalar_t>(), *up = u.data_ptr<scalar_t>(),
                     *hp = h.data_ptr<scalar_t>(), *Ap = inv_inertia.data_ptr<scalar_t>();
      scalar_t *to = t_out.data_ptr<scalar_t>(), *Qo = Q_out.data_ptr<scalar_t>(), *wo = w_out.data_ptr<scalar_t>();
      for (int64_t b = 0; b < s.B; ++b) {
        for (int64_t k = 0; k < s.nb; ++k) {
          const int64_t i = b * s.nb + k;
          body_pose_update<scalar_t, D, S>(tp + i * D, Qp + i * D * D, up + i * D, hp + i * W, Ap + k * NA,
                                           static_cast<scalar_t>(dt), to + i * D, Qo + i * D * D, wo + i * W);
        }
      }
    });
  });
  return {t_out, Q_out, w_out};
}

// Returns the cotangents of (t, Q, u, h, inv_inertia); an entry whose needs_grad is false is an empty tensor.
std::vector<at::Tensor> body_pose_update_backward_cpu(const at::Tensor& grad_t_in, const at::Tensor& grad_Q_in,
                                                      const at::Tensor& grad_w_in, const at::Tensor& Q_in,
                                                      const at::Tensor& h_in, const at::Tensor& inv_inertia_in,
                                                      double dt, c10::List<bool> needs_grad) {
  const at::Tensor grad_t = dense(grad_t_in), grad_Q = dense(grad_Q_in), grad_w = dense(grad_w_in), Q = dense(Q_in),
                   h = dense(h_in), inv_inertia = dense(inv_inertia_in);
  const BodyShape s = check_body_inputs("body_pose_update_backward", grad_t, Q, nullptr, h, inv_inertia);
  TORCH_CHECK_VALUE(needs_grad.size() == 5, "torchmpm.body_pose_update_backward: needs_grad must have 5 entries, got ",
                    needs_grad.size());
  TORCH_CHECK_VALUE(grad_Q.sizes() == Q.sizes() && grad_w.sizes() == h.sizes(),
                    "torchmpm.body_pose_update_backward: grad_Q and grad_w must have Q's and h's shapes ", Q.sizes(),
                    " and ", h.sizes(), ", got ", grad_Q.sizes(), " and ", grad_w.sizes());
  for (const at::Tensor* x : {&grad_Q, &grad_w}) {
    TORCH_CHECK_TYPE(x->scalar_type() == Q.scalar_type(), "torchmpm.body_pose_update_backward: grad_Q and grad_w "
                     "must have Q's dtype ", Q.scalar_type(), ", got ", x->scalar_type());
    TORCH_CHECK(x->device().is_cpu(), "torchmpm.body_pose_update_backward: grad_Q and grad_w must be CPU tensors");
  }
  at::Tensor gt = zeros_or_empty(needs_grad[0], grad_t), gQ = zeros_or_empty(needs_grad[1], Q),
             gu = zeros_or_empty(needs_grad[2], grad_t), gh = zeros_or_empty(needs_grad[3], h),
             gA = zeros_or_empty(needs_grad[4], inv_inertia);
  AT_DISPATCH_FLOATING_TYPES(Q.scalar_type(), "body_pose_update_backward_cpu", [&] {
    with_body_kind(s, [&](auto d_c, auto scalar_c) {
      constexpr int D = decltype(d_c)::value, W = D == 2 ? 1 : 3;
      constexpr bool S = decltype(scalar_c)::value;
      constexpr int NA = S ? 1 : 9;
      auto out = [](at::Tensor& g, bool want) { return want ? g.data_ptr<scalar_t>() : nullptr; };
      scalar_t *gtp = out(gt, needs_grad[0]), *gQp = out(gQ, needs_grad[1]), *gup = out(gu, needs_grad[2]),
               *ghp = out(gh, needs_grad[3]), *gAp = out(gA, needs_grad[4]);
      const scalar_t *g_t = grad_t.data_ptr<scalar_t>(), *g_Q = grad_Q.data_ptr<scalar_t>(),
                     *g_w = grad_w.data_ptr<scalar_t>(), *Qp = Q.data_ptr<scalar_t>(), *hp = h.data_ptr<scalar_t>(),
                     *Ap = inv_inertia.data_ptr<scalar_t>();
      for (int64_t b = 0; b < s.B; ++b) {  // the batch in order: gA's sum
        for (int64_t k = 0; k < s.nb; ++k) {
          const int64_t i = b * s.nb + k;
          body_pose_update_vjp<scalar_t, D, S>(
              Qp + i * D * D, hp + i * W, Ap + k * NA, static_cast<scalar_t>(dt), g_t + i * D, g_Q + i * D * D,
              g_w + i * W, gtp ? gtp + i * D : nullptr, gQp ? gQp + i * D * D : nullptr, gup ? gup + i * D : nullptr,
              ghp ? ghp + i * W : nullptr, gAp ? gAp + k * NA : nullptr);
        }
      }
    });
  });
  return {gt, gQ, gu, gh, gA};
}

// (u*, h*, w*, keep, t', Q', w'): the velocities after the grid's impulse (J at impulse[..., 0:dim], L at 3
// (2D) or [3, 6)) and gravity; keep [nb, P (+ nb when nb > 1)], whether each body may touch each plane (then
// each body) within the step somewhere in the batch; and the pose and angular velocity that (u*, h*) give,
// the step's result where no contact is kept.
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> body_update_cpu(
    const at::Tensor& t_in, const at::Tensor& Q_in, const at::Tensor& u_in, const at::Tensor& w_in,
    const at::Tensor& impulse_in, const at::Tensor& mass_in, const at::Tensor& inertia_in,
    const at::Tensor& inv_inertia_in, const at::Tensor& dt_gravity_in, const at::Tensor& radius_in,
    const at::Tensor& normals_in, const at::Tensor& offsets_in, const c10::optional<at::Tensor>& plane_speed_in,
    double slop, double dt) {
  const char* op = "body_update";
  const at::Tensor t = dense(t_in), Q = dense(Q_in), u = dense(u_in), w = dense(w_in), impulse = dense(impulse_in),
                   mass = dense(mass_in), inertia = dense(inertia_in), inv_inertia = dense(inv_inertia_in),
                   dt_gravity = dense(dt_gravity_in), radius = dense(radius_in), normals = dense(normals_in),
                   offsets = dense(offsets_in);
  const bool moving = plane_speed_in.has_value() && plane_speed_in->defined();
  const at::Tensor plane_speed = moving ? dense(*plane_speed_in) : at::Tensor();
  const BodyShape s = check_body_inputs(op, t, Q, &u, w, inv_inertia, "w");
  const int64_t B = s.B, nb = s.nb, dim = s.dim;
  TORCH_CHECK_VALUE(inertia.sizes() == inv_inertia.sizes(), "torchmpm.", op, ": inertia must have inv_inertia's shape ",
                    inv_inertia.sizes(), ", got ", inertia.sizes());
  TORCH_CHECK_VALUE(impulse.dim() == 3 && impulse.size(0) == B && impulse.size(1) == nb && impulse.size(2) >= 6,
                    "torchmpm.", op, ": impulse must have shape [", B, ", ", nb, ", 8], got ", impulse.sizes());
  TORCH_CHECK_VALUE(mass.sizes() == at::IntArrayRef({nb}) && radius.sizes() == at::IntArrayRef({nb}), "torchmpm.", op,
                    ": mass and radius must have shape [", nb, "], got ", mass.sizes(), " and ", radius.sizes());
  TORCH_CHECK_VALUE(dt_gravity.sizes() == at::IntArrayRef({dim}), "torchmpm.", op, ": dt_gravity must have shape [",
                    dim, "], got ", dt_gravity.sizes());
  const int64_t P = normals.numel() ? normals.size(0) : 0;
  TORCH_CHECK_VALUE(normals.numel() == 0 || (normals.dim() == 2 && normals.size(1) == dim), "torchmpm.", op,
                    ": normals must have shape [P, ", dim, "], got ", normals.sizes());
  TORCH_CHECK_VALUE(P == 0 || (offsets.dim() == 2 && offsets.size(1) == P && (offsets.size(0) == 1 ||
                                                                            offsets.size(0) == B)),
                    "torchmpm.", op, ": offsets must have shape [1 or ", B, ", ", P, "], got ", offsets.sizes());
  if (moving) {
    TORCH_CHECK_VALUE(plane_speed.sizes() == at::IntArrayRef({B, nb, P}), "torchmpm.", op,
                      ": plane_speed must have shape [", B, ", ", nb, ", ", P, "], got ", plane_speed.sizes());
  }
  for (const at::Tensor* x : {&impulse, &mass, &inertia, &dt_gravity, &radius, &normals, &offsets,
                              moving ? &plane_speed : &mass}) {
    TORCH_CHECK_TYPE(x->scalar_type() == t.scalar_type(), "torchmpm.", op, ": every input must have t's dtype ",
                     t.scalar_type(), ", got ", x->scalar_type());
    TORCH_CHECK(x->device().is_cpu(), "torchmpm.", op, " (CPU kernel): every input must be on the CPU, got ",
                x->device());
  }
  const int64_t G = P + (nb > 1 ? nb : 0);
  at::Tensor u_out = at::empty(u.sizes(), u.options()), h_out = at::empty(w.sizes(), w.options()),
             w_out = at::empty(w.sizes(), w.options()), keep = at::zeros({nb, G}, t.options().dtype(at::kBool)),
             t_free = at::empty(t.sizes(), t.options()), Q_free = at::empty(Q.sizes(), Q.options()),
             w_free = at::empty(w.sizes(), w.options());
  AT_DISPATCH_FLOATING_TYPES(t.scalar_type(), "body_update_cpu", [&] {
    with_body_kind(s, [&](auto d_c, auto scalar_c) {
      constexpr int D = decltype(d_c)::value, Wc = D == 2 ? 1 : 3;
      constexpr bool S = decltype(scalar_c)::value;
      constexpr int NA = S ? 1 : 9;
      const scalar_t *tp = t.data_ptr<scalar_t>(), *Qp = Q.data_ptr<scalar_t>(), *up = u.data_ptr<scalar_t>(),
                     *wp = w.data_ptr<scalar_t>(), *ip = impulse.data_ptr<scalar_t>(), *Mp = mass.data_ptr<scalar_t>(),
                     *Ip = inertia.data_ptr<scalar_t>(), *Ap = inv_inertia.data_ptr<scalar_t>(),
                     *gp = dt_gravity.data_ptr<scalar_t>(), *rp = radius.data_ptr<scalar_t>();
      scalar_t *uo = u_out.data_ptr<scalar_t>(), *ho = h_out.data_ptr<scalar_t>(), *wo = w_out.data_ptr<scalar_t>(),
               *tf = t_free.data_ptr<scalar_t>(), *Qf = Q_free.data_ptr<scalar_t>(), *wf = w_free.data_ptr<scalar_t>();
      const int64_t stride = impulse.size(2);
      const scalar_t dt_t = static_cast<scalar_t>(dt);
      for (int64_t b = 0; b < B; ++b) {
        for (int64_t k = 0; k < nb; ++k) {
          const int64_t i = b * nb + k;
          const scalar_t* imp = ip + i * stride;
          body_velocity_update<scalar_t, D, S>(Qp + i * D * D, up + i * D, wp + i * Wc, imp, imp + 3, Mp[k],
                                               Ip + k * NA, Ap + k * NA, gp, uo + i * D, ho + i * Wc, wo + i * Wc);
          body_pose_update<scalar_t, D, S>(tp + i * D, Qp + i * D * D, uo + i * D, ho + i * Wc, Ap + k * NA, dt_t,
                                           tf + i * D, Qf + i * D * D, wf + i * Wc);
        }
      }
      // The cull, in double: [B, nb] reaches, then the groups.
      std::vector<double> reach(static_cast<size_t>(B * nb));
      for (int64_t i = 0; i < B * nb; ++i) {
        double uu[3], ww[3];
        for (int j = 0; j < D; ++j) uu[j] = uo[i * D + j];
        for (int j = 0; j < Wc; ++j) ww[j] = wo[i * Wc + j];
        reach[i] = body_reach<double, D>(uu, ww, static_cast<double>(rp[i % nb]), slop, dt);
      }
      bool* kp = keep.data_ptr<bool>();
      const scalar_t* np_ = P ? normals.data_ptr<scalar_t>() : nullptr;
      const scalar_t* op_ = P ? offsets.data_ptr<scalar_t>() : nullptr;
      const scalar_t* sp = moving ? plane_speed.data_ptr<scalar_t>() : nullptr;
      const int64_t Bc = P ? offsets.size(0) : 1;
      for (int64_t b = 0; b < B; ++b) {
        for (int64_t k = 0; k < nb; ++k) {
          const int64_t i = b * nb + k;
          for (int64_t j = 0; j < P; ++j) {
            double d = 0;
            for (int c = 0; c < D; ++c) d += static_cast<double>(tp[i * D + c]) * static_cast<double>(np_[j * D + c]);
            d -= static_cast<double>(op_[(Bc == 1 ? 0 : b) * P + j]) + reach[i];
            if (sp) d -= dt * static_cast<double>(sp[i * P + j]);
            if (d <= 0) kp[k * G + j] = true;
          }
          if (nb > 1) {
            for (int64_t l = 0; l < nb; ++l) {
              double dd = 0;
              for (int c = 0; c < D; ++c) {
                const double e = static_cast<double>(tp[i * D + c]) - static_cast<double>(tp[(b * nb + l) * D + c]);
                dd += e * e;
              }
              if (std::sqrt(dd) - reach[i] - reach[b * nb + l] <= 0) kp[k * G + P + l] = true;
            }
          }
        }
      }
    });
  });
  return {u_out, h_out, w_out, keep, t_free, Q_free, w_free};
}

// The cotangents of (t, Q, u, w, impulse, mass, inertia, inv_inertia) of (u*, h*, w*, t', Q', w'); an entry
// whose needs_grad is false is an empty tensor. The free pose's cotangents pass through its VJP into those of
// (t, Q, u*, h*, inv_inertia), then the velocities' VJP.
std::vector<at::Tensor> body_update_backward_cpu(
    const at::Tensor& grad_u_in, const at::Tensor& grad_h_in, const at::Tensor& grad_w_in,
    const at::Tensor& grad_t_free_in, const at::Tensor& grad_Q_free_in, const at::Tensor& grad_w_free_in,
    const at::Tensor& t_in, const at::Tensor& Q_in, const at::Tensor& u_in, const at::Tensor& w_in,
    const at::Tensor& impulse_in, const at::Tensor& mass_in, const at::Tensor& inertia_in,
    const at::Tensor& inv_inertia_in, const at::Tensor& dt_gravity_in, double dt, c10::List<bool> needs_grad) {
  const char* op = "body_update_backward";
  const at::Tensor g_u = dense(grad_u_in), g_h = dense(grad_h_in), g_w = dense(grad_w_in),
                   g_tf = dense(grad_t_free_in), g_Qf = dense(grad_Q_free_in), g_wf = dense(grad_w_free_in),
                   t = dense(t_in), Q = dense(Q_in), u = dense(u_in), w = dense(w_in), impulse = dense(impulse_in),
                   mass = dense(mass_in), inertia = dense(inertia_in), inv_inertia = dense(inv_inertia_in),
                   dt_gravity = dense(dt_gravity_in);
  const BodyShape s = check_body_inputs(op, t, Q, &u, w, inv_inertia, "w");
  TORCH_CHECK_VALUE(needs_grad.size() == 8, "torchmpm.", op, ": needs_grad must have 8 entries, got ",
                    needs_grad.size());
  TORCH_CHECK_VALUE(g_u.sizes() == u.sizes() && g_h.sizes() == w.sizes() && g_w.sizes() == w.sizes() &&
                        g_tf.sizes() == t.sizes() && g_Qf.sizes() == Q.sizes() && g_wf.sizes() == w.sizes() &&
                        inertia.sizes() == inv_inertia.sizes() && mass.sizes() == at::IntArrayRef({s.nb}) &&
                        dt_gravity.sizes() == at::IntArrayRef({s.dim}) && impulse.dim() == 3 &&
                        impulse.size(0) == s.B && impulse.size(1) == s.nb && impulse.size(2) >= 6,
                    "torchmpm.", op, ": the cotangents and inputs must have the forward's shapes");
  for (const at::Tensor* x : {&g_u, &g_h, &g_w, &g_tf, &g_Qf, &g_wf, &impulse, &mass, &inertia, &dt_gravity}) {
    TORCH_CHECK_TYPE(x->scalar_type() == Q.scalar_type(), "torchmpm.", op, ": every input must have Q's dtype ",
                     Q.scalar_type(), ", got ", x->scalar_type());
    TORCH_CHECK(x->device().is_cpu(), "torchmpm.", op, ": every input must be on the CPU");
  }
  at::Tensor gt = zeros_or_empty(needs_grad[0], t), gQ = zeros_or_empty(needs_grad[1], Q),
             gu = zeros_or_empty(needs_grad[2], u), gw = zeros_or_empty(needs_grad[3], w),
             gimp = zeros_or_empty(needs_grad[4], impulse), gM = zeros_or_empty(needs_grad[5], mass),
             gI = zeros_or_empty(needs_grad[6], inertia), gA = zeros_or_empty(needs_grad[7], inv_inertia);
  AT_DISPATCH_FLOATING_TYPES(Q.scalar_type(), "body_update_backward_cpu", [&] {
    with_body_kind(s, [&](auto d_c, auto scalar_c) {
      constexpr int D = decltype(d_c)::value, Wc = D == 2 ? 1 : 3;
      constexpr bool S = decltype(scalar_c)::value;
      constexpr int NA = S ? 1 : 9;
      auto out = [](at::Tensor& g, bool want) { return want ? g.data_ptr<scalar_t>() : nullptr; };
      scalar_t *gtp = out(gt, needs_grad[0]), *gQp = out(gQ, needs_grad[1]), *gup = out(gu, needs_grad[2]),
               *gwp = out(gw, needs_grad[3]), *gip = out(gimp, needs_grad[4]), *gMp = out(gM, needs_grad[5]),
               *gIp = out(gI, needs_grad[6]), *gAp = out(gA, needs_grad[7]);
      const scalar_t *gup_in = g_u.data_ptr<scalar_t>(), *ghp_in = g_h.data_ptr<scalar_t>(),
                     *gwp_in = g_w.data_ptr<scalar_t>(), *gtf = g_tf.data_ptr<scalar_t>(),
                     *gQf = g_Qf.data_ptr<scalar_t>(), *gwf = g_wf.data_ptr<scalar_t>(), *Qp = Q.data_ptr<scalar_t>(),
                     *up = u.data_ptr<scalar_t>(), *wp = w.data_ptr<scalar_t>(), *ip = impulse.data_ptr<scalar_t>(),
                     *Mp = mass.data_ptr<scalar_t>(), *Ip = inertia.data_ptr<scalar_t>(),
                     *Ap = inv_inertia.data_ptr<scalar_t>(), *gp = dt_gravity.data_ptr<scalar_t>();
      const int64_t stride = impulse.size(2);
      const scalar_t dt_t = static_cast<scalar_t>(dt);
      for (int64_t b = 0; b < s.B; ++b) {  // the batch in order: the mass and inertia sums
        for (int64_t k = 0; k < s.nb; ++k) {
          const int64_t i = b * s.nb + k;
          const scalar_t* imp = ip + i * stride;
          // u*, h* (w* unused) recomputed, then the free pose's VJP into (t, Q, u*, h*, A).
          scalar_t us[D], hs[Wc], ws[Wc], g_us[D], g_hs[Wc];
          body_velocity_update<scalar_t, D, S>(Qp + i * D * D, up + i * D, wp + i * Wc, imp, imp + 3, Mp[k],
                                               Ip + k * NA, Ap + k * NA, gp, us, hs, ws);
          for (int c = 0; c < D; ++c) g_us[c] = gup_in[i * D + c];
          for (int c = 0; c < Wc; ++c) g_hs[c] = ghp_in[i * Wc + c];
          body_pose_update_vjp<scalar_t, D, S>(Qp + i * D * D, hs, Ap + k * NA, dt_t, gtf + i * D, gQf + i * D * D,
                                               gwf + i * Wc, gtp ? gtp + i * D : nullptr,
                                               gQp ? gQp + i * D * D : nullptr, g_us, g_hs,
                                               gAp ? gAp + k * NA : nullptr);
          scalar_t* gimp_i = gip ? gip + i * stride : nullptr;
          body_velocity_update_vjp<scalar_t, D, S>(
              Qp + i * D * D, wp + i * Wc, imp, imp + 3, Mp[k], Ip + k * NA, Ap + k * NA, g_us, g_hs, gwp_in + i * Wc,
              gQp ? gQp + i * D * D : nullptr, gup ? gup + i * D : nullptr, gwp ? gwp + i * Wc : nullptr, gimp_i,
              gimp_i ? gimp_i + 3 : nullptr, gMp ? gMp + k : nullptr, gIp ? gIp + k * NA : nullptr,
              gAp ? gAp + k * NA : nullptr);
        }
      }
    });
  });
  return {gt, gQ, gu, gw, gimp, gM, gI, gA};
}

}  // namespace

TORCH_LIBRARY_IMPL(torchmpm, CPU, m) {
  m.impl("body_pose_update", &body_pose_update_cpu);
  m.impl("body_pose_update_backward", &body_pose_update_backward_cpu);
  m.impl("body_update", &body_update_cpu);
  m.impl("body_update_backward", &body_update_backward_cpu);
}

}  // namespace cpu
}  // namespace torchmpm
