"""The actuation-stress op: the compiled kernel (``csrc/cpu/actuation_cpu.cpp``) with its
autograd, and :func:`actuation_stress`, which takes it where it applies and the reference elsewhere.

``torch.ops.torchmpm.actuation_stress`` forms ``S [B, N, dim, dim]`` from the
activations on torchmpm's own CPU threads, where the same five ATen
operations (:func:`torchmpm.reference.actuation.actuation_stress`, the reference)
would wake ATen's OpenMP team from B = 4 on the walker and slow the next step
down (docs/benchmarks.md, "Batched rollouts"; the measurement before and after:
``git show 4eb5757:benchmarks/RESULTS.md``, "The actuation stress as an op"). Its backward is the
hand-written ``actuation_stress_backward``; with ``create_graph`` the
gradient is taken through the reference instead, so a double backward is
right rather than zero.
"""
from __future__ import annotations

from typing import List, Optional

import torch

from . import extension
from ..reference.actuation import actuation_stress as reference_actuation_stress


def _stress_fake(activation, channel, basis, strength):
    torch._check(activation.dim() == 2, lambda: f"torchmpm: activation must be [B, n_actuators], got "
                                                f"{list(activation.shape)}")
    torch._check(basis.dim() == 4, lambda: f"torchmpm: basis must be [N, m, dim, dim], got {list(basis.shape)}")
    return activation.new_empty((activation.shape[0], basis.shape[0], basis.shape[2], basis.shape[3]))


def _backward_fake(grad_stress, activation, channel, basis, strength, needs_grad):
    return [torch.empty_like(activation) if needs_grad[0] else activation.new_empty((0,)),
            torch.empty_like(basis) if needs_grad[1] else basis.new_empty((0,))]


def _setup_context(ctx, inputs, output) -> None:
    activation, channel, basis, strength = inputs
    ctx.save_for_backward(activation, channel, basis)
    ctx.strength = strength


def _backward(ctx, grad_stress):
    activation, channel, basis = ctx.saved_tensors
    needs = [bool(ctx.needs_input_grad[0]), bool(ctx.needs_input_grad[2])]
    if not any(needs):
        return None, None, None, None
    if torch.is_grad_enabled():  # create_graph: differentiate the reference, which is differentiable again
        with torch.enable_grad():
            S = reference_actuation_stress(activation, channel, basis, ctx.strength)
        wrt = [t for t, want in zip((activation, basis), needs) if want]
        got = iter(torch.autograd.grad(S, wrt, grad_stress, create_graph=True))
        grad_a, grad_basis = (next(got) if want else None for want in needs)
        return grad_a, None, grad_basis, None
    with torch._C._AutoDispatchBelowAutograd():
        grad_a, grad_basis = torch.ops.torchmpm.actuation_stress_backward(
            grad_stress.contiguous(), activation, channel, basis, ctx.strength, needs)
    return (grad_a if needs[0] else None), None, (grad_basis if needs[1] else None), None


class _ActuationStress(torch.autograd.Function):
    """The op with its registered autograd, as a plain ``autograd.Function`` (cheaper per call)."""

    @staticmethod
    def forward(ctx, activation, channel, basis, strength):
        with torch._C._AutoDispatchBelowAutograd():
            out = torch.ops.torchmpm.actuation_stress(activation, channel, basis, strength)
        _setup_context(ctx, (activation, channel, basis, strength), out)
        return out

    backward = staticmethod(_backward)


_available: Optional[bool] = None


def available() -> bool:
    """Whether the compiled op is there (the extension loaded and is current)."""
    global _available
    if _available is None:
        _available = extension.try_load() is None and hasattr(torch.ops.torchmpm, "actuation_stress")
    return _available


def actuation_stress(activation: torch.Tensor, channel: torch.Tensor, basis: torch.Tensor,
                     strength: float = 1.0) -> torch.Tensor:
    """Material-space stress ``S_p = strength * sum_k a[channel[p, k]] basis[p, k]``.

    On the CPU (eager mode, extension built) the compiled op
    ``torch.ops.torchmpm.actuation_stress`` computes it and its gradient
    (``csrc/include/torchmpm/actuation.h``); elsewhere, and for a tensor
    ``strength``, :func:`torchmpm.reference.actuation.actuation_stress`.

    Args:
        activation: ``[B, n_actuators]``.
        channel: ``[N, m]`` long, padded by :func:`torchmpm.actuation.pad_channels`
            (unused slots = ``n_actuators``).
        basis: ``[N, m, dim, dim]``.
        strength: a number (or a tensor: the reference).
    Returns:
        ``[B, N, dim, dim]`` in ``activation``'s dtype, differentiable in ``activation`` and ``basis``.
    """
    basis = basis.to(activation.dtype)
    if (activation.device.type == "cpu" and not isinstance(strength, torch.Tensor)
            and not torch.compiler.is_compiling() and not torch._C._are_functorch_transforms_active()
            and available()):
        return compiled_actuation_stress(activation, channel, basis, strength)
    return reference_actuation_stress(activation, channel, basis, strength)


def compiled_actuation_stress(activation: torch.Tensor, channel: torch.Tensor, basis: torch.Tensor,
                              strength: float) -> torch.Tensor:
    """The compiled op, differentiable in ``activation`` and ``basis``.

    Args:
        activation: ``[B, n_actuators]`` CPU float32/64.
        channel: ``[N, m]`` int64 padded by :func:`torchmpm.actuation.pad_channels`.
        basis: ``[N, m, dim, dim]``, ``activation``'s dtype.
        strength: a number.
    Returns:
        ``[B, N, dim, dim]``.
    """
    args = (activation.contiguous(), channel.contiguous(), basis.contiguous(), float(strength))
    if torch.is_grad_enabled() and (activation.requires_grad or basis.requires_grad):
        return _ActuationStress.apply(*args)
    with torch._C._AutoDispatchBelowAutograd():
        return torch.ops.torchmpm.actuation_stress(*args)


def register() -> None:
    """Fake kernels and autograd for the actuation ops (once the extension has loaded them)."""
    torch.library.register_fake("torchmpm::actuation_stress")(_stress_fake)
    torch.library.register_fake("torchmpm::actuation_stress_backward")(_backward_fake)
    torch.library.register_autograd("torchmpm::actuation_stress", _backward, setup_context=_setup_context)
    torch.library.register_autograd("torchmpm::actuation_stress_backward", _no_double_backward,
                                    setup_context=lambda ctx, inputs, output: None)


def _no_double_backward(ctx, *grads) -> List[None]:
    # Only the raw backward op called with inputs that need gradients gets here: the library's
    # own backward takes the reference path under create_graph.
    raise RuntimeError("torchmpm: actuation_stress_backward has no derivative of its own; differentiate "
                       "torchmpm.ops.actuation_op.actuation_stress with create_graph=True instead (its gradient is "
                       "then taken through the twice-differentiable reference)")


if available():
    register()
