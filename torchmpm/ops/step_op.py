"""The autograd wiring of the step op, registered on the op itself.

``torch.ops.torchmpm.mpm_step_forward`` differentiates through the hand-derived
``mpm_step_backward`` (``torch.library.register_autograd``), so every way of
calling the step -- :func:`torchmpm.mpm_step`, the raw op, ``torch.compile`` --
gets the same gradients. A double backward (differentiating the backward op,
e.g. ``create_graph=True`` and then a gradient of a gradient) raises instead of
returning zeros. Fake kernels check shapes with ``torch._check`` for tracing.

:func:`step_forward` is how the library calls the op: in eager mode it runs the
same backward through a plain ``autograd.Function`` (:class:`_StepFunction`),
which skips ``torch.library``'s per-call argument processing (tens of
microseconds a step); under ``torch.compile`` or functorch it calls the
registered op.
"""
from __future__ import annotations

from typing import List, Optional, Sequence

import torch

from . import extension
from ..materials import MATERIALS
from ..materials.table import MATERIAL_PATH

#: The op's differentiable inputs, in schema order (what mpm_step_backward returns).
GRAD_INPUTS = ("x", "v", "C", "F", "mass", "volume", "mu", "lam", "actuation")
#: Its non-tensor inputs, in schema order.
SCALAR_INPUTS = ("dx", "dt", "grid_res", "gravity", "bound", "friction", "material")
#: The packed colliders (torchmpm/colliders.py), after the scalars; the backward returns the
#: gradient of collider_params after those of GRAD_INPUTS.
COLLIDER_INPUTS = ("collider_params", "collider_data")
#: The material inputs (torchmpm/materials/step_args.py), after the colliders': ``material_id`` ``[B, N]``
#: int32 (with ``material = -1``), ``plastic`` ``[B, N, 5]``, ``Jp`` ``[B, N]``. The backward returns
#: the gradients of plastic and Jp after collider_params'.
MATERIAL_INPUTS = ("material_id", "plastic", "Jp")
#: Last, the Kelvin-Voigt viscosity ``[B, N]`` (docs/physics.md; None: none); the backward takes it
#: after needs_grad and returns its gradient last.
VISCOSITY_INPUTS = ("viscosity",)
#: Last of all, whether the forward sums the impulse each collider receives from the grid (its seventh
#: output, ``[B, K, IMPULSE_STRIDE]``: J, L and the touched nodes' mass, csrc/include/torchmpm/colliders.h
#: ``ImpulseLayout``); the backward takes its cotangent as ``grad_impulse``, after viscosity.
IMPULSE_INPUTS = ("collider_impulse",)
#: After those, multi-field contact (docs/physics.md): ``field`` ``[B, N]`` int32, ``field_friction``
#: ``[K, K]`` (differentiable), ``field_contact_distance`` (None: no gap criterion); the backward takes
#: them after grad_impulse and, given a 14th needs_grad flag, returns dL/d field_friction last.
FIELD_INPUTS = ("field", "field_friction", "field_contact_distance")
#: The impulse row: J at ``[IMPULSE_J, IMPULSE_J + dim)``, L at ``IMPULSE_L`` (2D: one entry; 3D: three),
#: the touched nodes' mass at ``IMPULSE_MASS`` (``ImpulseLayout`` in csrc/include/torchmpm/colliders.h).
IMPULSE_J, IMPULSE_L, IMPULSE_MASS, IMPULSE_STRIDE = 0, 3, 6, 8
#: The backward's outputs, in order (what its needs_grad flags).
GRAD_OUTPUTS = GRAD_INPUTS + ("collider_params", "plastic", "Jp", "viscosity", "field_friction")


def has_trial(material: int) -> bool:
    """Whether the forward returns G2P's F* (before the return map) for the backward: -1 or a model of the
    kernels' material path (:data:`torchmpm.materials.MATERIAL_PATH`)."""
    return material < 0 or MATERIALS[material] in MATERIAL_PATH


def _check_step_shapes(x: torch.Tensor, v: torch.Tensor, C: torch.Tensor, F: torch.Tensor,
                       per_particle: Sequence[torch.Tensor], actuation: Optional[torch.Tensor],
                       grid_res: Sequence[int], gravity: Sequence[float],
                       viscosity: Optional[torch.Tensor] = None) -> None:
    # The kernels check the same (csrc/step_host.h); tracing only sees these.
    torch._check(x.dim() == 3, lambda: f"torchmpm: x must have shape [B, N, dim], got {list(x.shape)}")
    B, N, D = x.shape
    torch._check(D == 2 or D == 3, lambda: f"torchmpm: x must have dim 2 or 3, got {list(x.shape)}")
    torch._check(x.dtype in (torch.float32, torch.float64), lambda: f"torchmpm: x must be float32/64, got {x.dtype}")
    named = [("v", v, (B, N, D)), ("C", C, (B, N, D, D)), ("F", F, (B, N, D, D))]
    named += [(n, t, (B, N)) for n, t in zip(("mass", "volume", "mu", "lam"), per_particle)]
    if actuation is not None:
        named.append(("actuation", actuation, (B, N, D, D)))
    if viscosity is not None:
        named.append(("viscosity", viscosity, (B, N)))
    for name, t, shape in named:
        torch._check(tuple(t.shape) == shape, lambda: f"torchmpm: {name} must have shape {list(shape)}, "
                                                      f"got {list(t.shape)}")
        torch._check(t.dtype == x.dtype, lambda: f"torchmpm: {name} has dtype {t.dtype} but x has {x.dtype}")
    torch._check(len(grid_res) == D, lambda: f"torchmpm: grid_res must have {D} entries, got {list(grid_res)}")
    torch._check(len(gravity) == D, lambda: f"torchmpm: gravity must have {D} entries, got {list(gravity)}")


def _forward_fake(x, v, C, F, mass, volume, mu, lam, actuation, dx, dt, grid_res, gravity, bound, friction,
                  material, collider_params=None, collider_data=None, material_id=None, plastic=None, Jp=None,
                  viscosity=None, collider_impulse=False, field=None, field_friction=None,
                  field_contact_distance=None):
    _check_step_shapes(x, v, C, F, (mass, volume, mu, lam), actuation, grid_res, gravity, viscosity)
    n_impulse = collider_params.shape[1] if collider_impulse and collider_params is not None else 0
    return (torch.empty_like(x), torch.empty_like(v), torch.empty_like(C), torch.empty_like(F),
            x.new_empty((0,)) if Jp is None else torch.empty_like(Jp),
            torch.empty_like(F) if has_trial(material) else x.new_empty((0,)),
            x.new_empty((x.shape[0], n_impulse, IMPULSE_STRIDE)) if n_impulse else x.new_empty((0,)))


def _backward_fake(grad_x, grad_v, grad_C, grad_F, x, v, C, F, mass, volume, mu, lam, actuation, dx, dt, grid_res,
                   gravity, bound, friction, material, collider_params, collider_data, material_id, plastic, Jp,
                   F_trial, grad_Jp, needs_grad, viscosity=None, grad_impulse=None, field=None,
                   field_friction=None, field_contact_distance=None):
    _check_step_shapes(x, v, C, F, (mass, volume, mu, lam), actuation, grid_res, gravity, viscosity)
    for name, g, like in (("grad_x", grad_x, x), ("grad_v", grad_v, v), ("grad_C", grad_C, C),
                          ("grad_F", grad_F, F)):
        torch._check(g.shape == like.shape, lambda: f"torchmpm: {name} must have shape {list(like.shape)}, "
                                                   f"got {list(g.shape)}")
    torch._check(len(needs_grad) in (len(GRAD_OUTPUTS) - 1, len(GRAD_OUTPUTS)),
                 lambda: f"torchmpm: needs_grad must have {len(GRAD_OUTPUTS) - 1} entries ({len(GRAD_OUTPUTS)} "
                         f"with field_friction), got {len(needs_grad)}")
    likes = (x, v, C, F, mass, volume, mu, lam, actuation, collider_params, plastic, Jp, viscosity, field_friction)
    return [torch.empty_like(like) if want and like is not None else x.new_empty((0,))
            for want, like in zip(needs_grad, likes)]


#: The forward's inputs in schema order, as this module passes and saves them; :func:`check_schema`
#: compares them with the registered schema's argument names when the extension loads, and every
#: index below is a position in this tuple (found by name, never by arithmetic).
FORWARD_INPUTS = (GRAD_INPUTS + SCALAR_INPUTS + COLLIDER_INPUTS + MATERIAL_INPUTS + VISCOSITY_INPUTS + IMPULSE_INPUTS
                  + FIELD_INPUTS)

_N_GRAD, _N_SCALAR = len(GRAD_INPUTS), len(SCALAR_INPUTS)
_COLLIDER_AT = FORWARD_INPUTS.index("collider_params")  # the first of the trailing, defaulted inputs
_PLASTIC_AT = FORWARD_INPUTS.index("plastic")
_JP_AT = FORWARD_INPUTS.index("Jp")
_VISCOSITY_AT = FORWARD_INPUTS.index("viscosity")
_IMPULSE_AT = FORWARD_INPUTS.index("collider_impulse")
_FIELD_AT = FORWARD_INPUTS.index("field")
_FRICTION_AT = FORWARD_INPUTS.index("field_friction")
_DISTANCE_AT = FORWARD_INPUTS.index("field_contact_distance")
_N_OPTIONAL = _IMPULSE_AT - _COLLIDER_AT  # the forward's trailing tensor arguments, default None


def check_schema() -> None:
    """The registered ``mpm_step_forward`` / ``mpm_step_backward`` schemas against this module's layout.

    Raises:
        torchmpm.ExtensionError: naming both argument lists where they differ.
    """
    forward = tuple(a.name for a in torch.ops.torchmpm.mpm_step_forward.default._schema.arguments)
    if forward != FORWARD_INPUTS:
        raise extension.ExtensionError(f"torchmpm._C's mpm_step_forward takes {forward}, but "
                                       f"torchmpm/ops/step_op.py passes {FORWARD_INPUTS}; rebuild the extension "
                                       f"({extension.BUILD_HINT})")
    backward = tuple(a.name for a in torch.ops.torchmpm.mpm_step_backward.default._schema.arguments)
    want = (tuple(f"grad_{k}" for k in GRAD_INPUTS[:4]) + FORWARD_INPUTS[:_VISCOSITY_AT]
            + ("F_trial", "grad_Jp", "needs_grad") + VISCOSITY_INPUTS + ("grad_impulse",) + FIELD_INPUTS)
    if backward != want:
        raise extension.ExtensionError(f"torchmpm._C's mpm_step_backward takes {backward}, but "
                                       f"torchmpm/ops/step_op.py passes {want}; rebuild the extension "
                                       f"({extension.BUILD_HINT})")


def _input(inputs, at: int):
    # Forward input `at`, or its default (None) where the call left it out.
    return inputs[at] if at < len(inputs) else None


def _setup_context(ctx, inputs, output) -> None:
    # The step's inputs are saved, and G2P's F* (output 5, empty for the elastic models); the
    # backward recomputes the grid from them.
    optional = tuple(inputs[_COLLIDER_AT:_IMPULSE_AT])
    optional += (None,) * (_N_OPTIONAL - len(optional))
    ctx.save_for_backward(*inputs[:_N_GRAD], *optional, output[5], _input(inputs, _FIELD_AT),
                          _input(inputs, _FRICTION_AT))
    ctx.scalars = inputs[_N_GRAD:_COLLIDER_AT]
    ctx.field_contact_distance = _input(inputs, _DISTANCE_AT)
    ctx.impulse = output[6].numel() > 0
    ctx.mark_non_differentiable(output[5])  # F_trial: the backward's input, not a result
    if optional[_JP_AT - _COLLIDER_AT] is None:
        ctx.mark_non_differentiable(output[4])  # no Jp: an empty output
    if not ctx.impulse:
        ctx.mark_non_differentiable(output[6])  # no impulses asked for: an empty output


def _wants(ctx, at: int, t) -> bool:
    # Whether forward input `at` (given, possibly defaulted away) needs a gradient.
    return t is not None and at < len(ctx.needs_input_grad) and ctx.needs_input_grad[at]


def _step_backward(ctx, gx, gv, gC, gF, gJp=None, gF_trial=None, g_impulse=None):
    everything = ctx.saved_tensors  # once: a checkpointed segment unpacks each saved tensor only once
    saved = everything[:_N_GRAD]
    collider_params, collider_data, material_id, plastic, Jp, viscosity, F_trial, field, field_friction = \
        everything[_N_GRAD:]
    # False for a None actuation / no colliders / no plastic parameters, Jp or viscosity; a 14th flag
    # (field_friction's) only with fields.
    needs: List[bool] = list(ctx.needs_input_grad[:_N_GRAD]) + [
        _wants(ctx, _COLLIDER_AT, collider_params), _wants(ctx, _PLASTIC_AT, plastic),
        _wants(ctx, _JP_AT, Jp), _wants(ctx, _VISCOSITY_AT, viscosity)]
    if field is not None:
        needs.append(_wants(ctx, _FRICTION_AT, field_friction))
    grads = [None] * len(GRAD_OUTPUTS)
    if any(needs):
        # Cotangents of unused outputs arrive as None: they are zeros.
        cot = [torch.zeros_like(t) if g is None else g.contiguous() for g, t in zip((gx, gv, gC, gF), saved[:4])]
        grad_Jp = None if Jp is None or gJp is None else gJp.contiguous()
        grad_impulse = None if not ctx.impulse or g_impulse is None else g_impulse.contiguous()
        args = (*cot, *saved, *ctx.scalars, collider_params, collider_data, material_id, plastic, Jp,
                F_trial if F_trial.numel() else None, grad_Jp, needs, viscosity, grad_impulse, field,
                field_friction, ctx.field_contact_distance)
        if torch.is_grad_enabled():  # create_graph: the op's own autograd makes a double backward raise
            out = torch.ops.torchmpm.mpm_step_backward(*args)
        else:
            with torch._C._AutoDispatchBelowAutograd():
                out = torch.ops.torchmpm.mpm_step_backward(*args)
        grads = [g if want else None for g, want in zip(out, needs)]
        grads += [None] * (len(GRAD_OUTPUTS) - len(grads))
    collider_grad, plastic_grad, Jp_grad, viscosity_grad, friction_grad = grads[_N_GRAD:]
    return (*grads[:_N_GRAD], *([None] * _N_SCALAR), collider_grad, None, None, plastic_grad,
            Jp_grad, viscosity_grad, None, None, friction_grad, None)[:len(ctx.needs_input_grad)]


class _StepFunction(torch.autograd.Function):
    """The op's registered autograd (same context, same backward) as a plain ``autograd.Function``.

    Its forward calls the kernel below the autograd key. Old-style (``forward(ctx, ...)``):
    ``apply`` then binds no default arguments, which keeps the per-call cost low.
    """

    @staticmethod
    def forward(ctx, *inputs):
        with torch._C._AutoDispatchBelowAutograd():
            out = torch.ops.torchmpm.mpm_step_forward(*inputs)
        _setup_context(ctx, inputs, out)
        return out

    backward = staticmethod(_step_backward)


def step_forward(x: torch.Tensor, v: torch.Tensor, C: torch.Tensor, F: torch.Tensor, mass: torch.Tensor,
                 volume: torch.Tensor, mu: torch.Tensor, lam: torch.Tensor, actuation: Optional[torch.Tensor],
                 dx: float, dt: float, grid_res: List[int], gravity: List[float], bound: int, friction: float,
                 material: int, collider_params: Optional[torch.Tensor] = None,
                 collider_data: Optional[torch.Tensor] = None, material_id: Optional[torch.Tensor] = None,
                 plastic: Optional[torch.Tensor] = None, Jp: Optional[torch.Tensor] = None,
                 viscosity: Optional[torch.Tensor] = None, collider_impulse: bool = False,
                 field: Optional[torch.Tensor] = None, field_friction: Optional[torch.Tensor] = None,
                 field_contact_distance: Optional[float] = None) -> tuple:
    """``torch.ops.torchmpm.mpm_step_forward`` (the schema's arguments, shapes checked by the kernels), differentiable.

    Returns the op's ``(x, v, C, F, Jp, F_trial, impulse)`` after the step (Jp:
    empty without one; F_trial: G2P's F* before the return map, not
    differentiable, empty for the elastic models; impulse: with
    ``collider_impulse``, ``[B, K, IMPULSE_STRIDE]``, the impulse each collider
    received from the grid, differentiable, else empty); outputs and gradients
    are those of the registered op, bitwise (same kernels, same
    :func:`_step_backward`). With ``field`` (``[B, N]`` int32), ``field_friction``
    (``[K, K]``, differentiable) and ``field_contact_distance`` (None: no gap
    criterion), the step with multi-field contact (:mod:`torchmpm.ops.field_args`).
    """
    inputs = (x, v, C, F, mass, volume, mu, lam, actuation, dx, dt, grid_res, gravity, bound, friction, material,
              collider_params, collider_data, material_id, plastic, Jp, viscosity, collider_impulse)
    if field is not None:
        inputs += (field, field_friction, field_contact_distance)
    if torch.compiler.is_compiling() or torch._C._are_functorch_transforms_active():
        return torch.ops.torchmpm.mpm_step_forward(*inputs)
    if torch.is_grad_enabled() and torch._C._any_requires_grad(*inputs[:_N_GRAD], collider_params, plastic, Jp,
                                                               viscosity, field_friction):
        return _StepFunction.apply(*inputs)
    with torch._C._AutoDispatchBelowAutograd():
        return torch.ops.torchmpm.mpm_step_forward(*inputs)


def _double_backward_setup(ctx, inputs, output) -> None:
    pass


def _double_backward(ctx, *grads):
    raise RuntimeError(
        "torchmpm: mpm_step has no second derivative: a gradient of its gradient (double backward, e.g. "
        "torch.autograd.grad(..., create_graph=True) and then backward through the result) is not implemented. "
        "Differentiate the step once, or use torchmpm.reference.mpm_step (plain PyTorch ops) for "
        "higher-order derivatives.")


def register() -> None:
    """Fake kernels and autograd for the ``torchmpm::`` ops (once the extension has loaded them)."""
    torch.library.register_fake("torchmpm::mpm_step_forward")(_forward_fake)
    torch.library.register_fake("torchmpm::mpm_step_backward")(_backward_fake)
    torch.library.register_autograd("torchmpm::mpm_step_forward", _step_backward, setup_context=_setup_context)
    torch.library.register_autograd("torchmpm::mpm_step_backward", _double_backward,
                                    setup_context=_double_backward_setup)


if extension.try_load() is None:
    try:
        check_schema()
    except extension.ExtensionError as e:  # import torchmpm still works; the kernels say why not
        extension.refuse(e)
    else:
        register()
