"""The free-body ops: the compiled kernels (``csrc/cpu/rigid_body_cpu.cpp`` over
``csrc/include/torchmpm/rigid_body.h``) with their autograd, and :func:`body_update`
(the velocities after the grid's impulse, the contact cull, the free pose) and :func:`body_pose_update`,
which take them where they apply and the reference (:mod:`torchmpm.reference.rigid_body`)
elsewhere.

A body's update is some fifty tensor operations on ``[B, nb, ...]`` tensors in PyTorch, whose
fixed cost per operation dominated a coupled step's body update (docs/benchmarks.md, "Free
rigid bodies"); here it is one call where no contact is near (``body_update`` also gives the
pose), two where the contact solve runs between. Their backwards are the hand-written
``body_update_backward`` and ``body_pose_update_backward``; with ``create_graph`` the
gradient is taken through the reference, so a double backward is right rather than zero.
"""
from __future__ import annotations

from typing import List, Optional, Tuple

import torch

from . import extension
from ..reference.rigid_body import body_pose_update as reference_body_pose_update
from ..reference.rigid_body import body_velocity_update as reference_body_velocity_update
from ..reference.rigid_body import contact_cull as reference_contact_cull


def _update_fake(t, Q, u, h, inv_inertia, dt):
    return [torch.empty_like(t), torch.empty_like(Q), torch.empty_like(h)]


def _backward_fake(grad_t, grad_Q, grad_w, Q, h, inv_inertia, dt, needs_grad):
    likes = (grad_t, Q, grad_t, h, inv_inertia)
    return [torch.empty_like(x) if want else x.new_empty((0,)) for x, want in zip(likes, needs_grad)]


def _setup_context(ctx, inputs, output) -> None:
    t, Q, u, h, inv_inertia, dt = inputs
    ctx.save_for_backward(t, Q, u, h, inv_inertia)
    ctx.dt = dt


def _backward(ctx, grad_t, grad_Q, grad_w):
    t, Q, u, h, inv_inertia = ctx.saved_tensors
    needs = [bool(n) for n in ctx.needs_input_grad[:5]]
    if not any(needs):
        return (None,) * 6
    if torch.is_grad_enabled():  # create_graph: differentiate the reference, which is differentiable again
        inputs = (t, Q, u, h, inv_inertia)
        with torch.enable_grad():
            out = reference_body_pose_update(*inputs, ctx.dt)
        wrt = [x for x, want in zip(inputs, needs) if want]
        grads = [g if g is not None else torch.zeros_like(o) for g, o in zip((grad_t, grad_Q, grad_w), out)]
        got = iter(torch.autograd.grad(out, wrt, grads, create_graph=True, allow_unused=True))
        return (*(next(got) if want else None for want in needs), None)
    grads = [torch.zeros_like(like) if g is None else g for g, like in zip((grad_t, grad_Q, grad_w), (t, Q, h))]
    with torch._C._AutoDispatchBelowAutograd():
        out = torch.ops.torchmpm.body_pose_update_backward(*grads, Q, h, inv_inertia, ctx.dt, needs)
    return (*(g if want else None for g, want in zip(out, needs)), None)


class _BodyPoseUpdate(torch.autograd.Function):
    """The op with its registered autograd, as a plain ``autograd.Function`` (cheaper per call)."""

    @staticmethod
    def forward(ctx, t, Q, u, h, inv_inertia, dt):
        with torch._C._AutoDispatchBelowAutograd():
            out = torch.ops.torchmpm.body_pose_update(t, Q, u, h, inv_inertia, dt)
        _setup_context(ctx, (t, Q, u, h, inv_inertia, dt), out)
        return tuple(out)

    backward = staticmethod(_backward)


_available: Optional[bool] = None


def available() -> bool:
    """Whether the compiled op is there (the extension loaded and is current)."""
    global _available
    if _available is None:
        _available = (extension.try_load() is None and hasattr(torch.ops.torchmpm, "body_pose_update")
                      and hasattr(torch.ops.torchmpm, "body_update"))
    return _available


def body_pose_update(t: torch.Tensor, Q: torch.Tensor, u: torch.Tensor, h: torch.Tensor,
                     inv_inertia: torch.Tensor, dt: float, *, native: bool = True
                     ) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(t', Q', w')`` of free bodies after a step (:func:`torchmpm.reference.rigid_body.body_pose_update`
    states the formula and the shapes).

    On the CPU (eager mode, extension built, ``native``) the compiled op computes it and its
    gradient; elsewhere the reference does.

    Args:
        t, u: ``[B, nb, dim]``; Q: ``[B, nb, dim, dim]``; h: ``[B, nb, 1 or 3]``.
        inv_inertia: ``[nb, 1]`` (2D, or 3D isotropic inertia) or ``[nb, 3, 3]``.
        dt: the time step.
        native: False: the reference even where the op could run.
    Returns:
        ``t'``, ``Q'``, ``w'``, differentiable in all five tensors.
    """
    if (native and t.device.type == "cpu" and not torch.compiler.is_compiling()
            and not torch._C._are_functorch_transforms_active() and available()):
        return compiled_body_pose_update(t, Q, u, h, inv_inertia, dt)
    return reference_body_pose_update(t, Q, u, h, inv_inertia, dt)


def compiled_body_pose_update(t: torch.Tensor, Q: torch.Tensor, u: torch.Tensor, h: torch.Tensor,
                              inv_inertia: torch.Tensor, dt: float
                              ) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The compiled op (CPU, float32/64), differentiable in its five tensors; shapes as
    :func:`body_pose_update`."""
    args = (t, Q, u, h, inv_inertia)
    if torch.is_grad_enabled() and any(x.requires_grad for x in args):
        return _BodyPoseUpdate.apply(*args, float(dt))
    with torch._C._AutoDispatchBelowAutograd():
        return tuple(torch.ops.torchmpm.body_pose_update(*args, float(dt)))


# --- the velocities, the cull and the free pose ----------------------------------------------------------------

#: The update op's differentiable inputs, by position: t, Q, u, w, impulse, mass, inertia, inv_inertia. The others
#: (the planes, radius, plane_speed) only decide the cull, whose result is piecewise constant; dt_gravity (8) is a
#: constant of the scene (a gradient in it takes the reference).
_UPDATE_GRAD_INPUTS = (0, 1, 2, 3, 4, 5, 6, 7)
_UPDATE_INPUTS = 15


def _update_op_fake(t, Q, u, w, impulse, mass, inertia, inv_inertia, dt_gravity, radius, normals, offsets,
                    plane_speed, slop, dt):
    nb = t.shape[1]
    groups = normals.shape[0] + (nb if nb > 1 else 0)
    return (torch.empty_like(u), torch.empty_like(w), torch.empty_like(w), t.new_empty((nb, groups), dtype=torch.bool),
            torch.empty_like(t), torch.empty_like(Q), torch.empty_like(w))


def _update_backward_fake(grad_u, grad_h, grad_w, grad_t_free, grad_Q_free, grad_w_free, t, Q, u, w, impulse, mass,
                          inertia, inv_inertia, dt_gravity, dt, needs_grad):
    likes = (t, Q, u, w, impulse, mass, inertia, inv_inertia)
    return [torch.empty_like(x) if want else x.new_empty((0,)) for x, want in zip(likes, needs_grad)]


def _update_setup_context(ctx, inputs, output) -> None:
    ctx.save_for_backward(*inputs[:9])  # t, Q, u, w, impulse, mass, inertia, inv_inertia, dt_gravity
    ctx.dt = inputs[14]
    ctx.mark_non_differentiable(output[3])


def _update_reference(t, Q, u, w, impulse, mass, inertia, inv_inertia, dt_gravity, dt):
    d = u.shape[-1]
    L = impulse[..., 3:4] if d == 2 else impulse[..., 3:6]
    u_new, h, w_new = reference_body_velocity_update(Q, u, w, impulse[..., :d], L, mass, inertia, inv_inertia,
                                                     dt_gravity)
    return (u_new, h, w_new) + tuple(reference_body_pose_update(t, Q, u_new, h, inv_inertia, dt))


def _update_backward(ctx, grad_u, grad_h, grad_w, grad_keep, grad_t, grad_Q, grad_wf):
    t, Q, u, w, impulse, mass, inertia, inv_inertia, dt_gravity = ctx.saved_tensors
    if ctx.needs_input_grad[8]:
        raise RuntimeError("torchmpm.body_update: dt_gravity needs a gradient, which the op does not give; call "
                           "torchmpm.ops.body_op.body_update, which takes the reference then")
    needs = [bool(ctx.needs_input_grad[i]) for i in _UPDATE_GRAD_INPUTS]
    if not any(needs):
        return (None,) * _UPDATE_INPUTS
    inputs = (t, Q, u, w, impulse, mass, inertia, inv_inertia)
    cot = (grad_u, grad_h, grad_w, grad_t, grad_Q, grad_wf)
    if torch.is_grad_enabled():  # create_graph: differentiate the reference, which is differentiable again
        with torch.enable_grad():
            out = _update_reference(*inputs, dt_gravity, ctx.dt)
        wrt = [x for x, want in zip(inputs, needs) if want]
        grads = [g if g is not None else torch.zeros_like(o) for g, o in zip(cot, out)]
        got = iter(torch.autograd.grad(out, wrt, grads, create_graph=True, allow_unused=True))
        found = [next(got) if want else None for want in needs]
    else:
        likes = (u, w, w, t, Q, w)
        grads = [torch.zeros_like(like) if g is None else g for g, like in zip(cot, likes)]
        with torch._C._AutoDispatchBelowAutograd():
            out = torch.ops.torchmpm.body_update_backward(*grads, *inputs, dt_gravity, ctx.dt, needs)
        found = [g if want else None for g, want in zip(out, needs)]
    result: List[Optional[torch.Tensor]] = [None] * _UPDATE_INPUTS
    for i, g in zip(_UPDATE_GRAD_INPUTS, found):
        result[i] = g
    return tuple(result)


class _BodyUpdate(torch.autograd.Function):
    """The update op with its registered autograd, as a plain ``autograd.Function``."""

    @staticmethod
    def forward(ctx, *inputs):
        with torch._C._AutoDispatchBelowAutograd():
            out = torch.ops.torchmpm.body_update(*inputs)
        _update_setup_context(ctx, inputs, out)
        return tuple(out)

    backward = staticmethod(_update_backward)


def body_update(t: torch.Tensor, Q: torch.Tensor, u: torch.Tensor, w: torch.Tensor, impulse: torch.Tensor,
                mass: torch.Tensor, inertia: torch.Tensor, inv_inertia: torch.Tensor, dt_gravity: torch.Tensor,
                radius: torch.Tensor, normals: torch.Tensor, offsets: torch.Tensor,
                plane_speed: Optional[torch.Tensor], slop: float, dt: float, *, native: bool = True
                ) -> Tuple[torch.Tensor, ...]:
    """``(u*, h*, w*, keep, t', Q', w')``: the bodies' velocities after the grid's impulse and gravity
    (:func:`torchmpm.reference.rigid_body.body_velocity_update`), the contact cull
    (:func:`torchmpm.reference.rigid_body.contact_cull`), and the pose those velocities give
    (:func:`torchmpm.reference.rigid_body.body_pose_update` of ``u*``, ``h*``: the step's result
    where no contact is kept).

    On the CPU (eager mode, extension built, ``native``, ``dt_gravity`` a constant) the compiled op
    computes them, and the gradients of every result but ``keep``; elsewhere the reference does.

    Args:
        t, u: ``[B, nb, dim]``; Q: ``[B, nb, dim, dim]``; w: ``[B, nb, 1 or 3]``: the state at the
            step's start.
        impulse: ``[B, nb, 8]`` the bodies' impulse rows of the step (J at ``[0, dim)``, L at 3 (2D)
            or ``[3, 6)``).
        mass: ``[nb]``; inertia, inv_inertia: ``[nb, 1]`` (2D, or 3D isotropic) or ``[nb, 3, 3]``.
        dt_gravity: ``[dim]``; radius: ``[nb]``; normals: ``[P, dim]``; offsets: ``[1 or B, P]``;
        plane_speed: ``[B, nb, P]`` or None; slop, dt: numbers.
    Returns:
        ``u*`` ``[B, nb, dim]``, ``h*`` and ``w*`` ``[B, nb, 1 or 3]``, ``keep`` ``[nb, P (+ nb when
        nb > 1)]`` bool, ``t'``, ``Q'``, ``w'``; differentiable in ``t``, ``Q``, ``u``, ``w``,
        ``impulse``, ``mass``, ``inertia``, ``inv_inertia`` and ``dt_gravity``.
    """
    if (native and t.device.type == "cpu" and not dt_gravity.requires_grad and not torch.compiler.is_compiling()
            and not torch._C._are_functorch_transforms_active() and available()):
        args = (t, Q, u, w, impulse, mass, inertia, inv_inertia, dt_gravity, radius, normals, offsets, plane_speed,
                float(slop), float(dt))
        if torch.is_grad_enabled() and any(x.requires_grad for x in args[:8]):
            return _BodyUpdate.apply(*args)
        with torch._C._AutoDispatchBelowAutograd():
            return tuple(torch.ops.torchmpm.body_update(*args))
    out = _update_reference(t, Q, u, w, impulse, mass, inertia, inv_inertia, dt_gravity, dt)
    keep = reference_contact_cull(t, out[0], out[2], radius, normals, offsets, plane_speed, slop, dt)
    return out[:3] + (keep,) + out[3:]


def register() -> None:
    """Fake kernels and autograd for the body ops (once the extension has loaded them)."""
    torch.library.register_fake("torchmpm::body_pose_update")(_update_fake)
    torch.library.register_fake("torchmpm::body_pose_update_backward")(_backward_fake)
    torch.library.register_autograd("torchmpm::body_pose_update", _backward, setup_context=_setup_context)
    torch.library.register_fake("torchmpm::body_update")(_update_op_fake)
    torch.library.register_fake("torchmpm::body_update_backward")(_update_backward_fake)
    torch.library.register_autograd("torchmpm::body_update", _update_backward, setup_context=_update_setup_context)
    for name in ("body_pose_update_backward", "body_update_backward"):
        torch.library.register_autograd(f"torchmpm::{name}", _no_double_backward,
                                        setup_context=lambda ctx, inputs, output: None)


def _no_double_backward(ctx, *grads) -> List[None]:
    raise RuntimeError("torchmpm: the body ops' backwards have no derivative of their own; differentiate "
                       "torchmpm.ops.body_op.body_update / body_pose_update with create_graph=True instead "
                       "(their gradient is then taken through the twice-differentiable reference)")


if available():
    register()
