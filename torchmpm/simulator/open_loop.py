"""An open-loop rollout on the CPU as one autograd node (less fixed cost per step).

A rollout driven by an activation table (an open-loop controller: ``uses_observation
= False`` and ``activation_table``, :func:`torchmpm.simulator.rollout.open_loop_rows`)
needs no Python between its steps: each step is the actuation-stress op on the
step's row of the table, then the step op: the op wiring's
:class:`torchmpm.ops.open_loop_op.OpenLoopRollout` runs the whole loop as one
autograd node (one op call each way), bitwise the step-by-step loop
(``tests/test_open_loop.py``).

:func:`fused_rollout` says when it applies (see its docstring); everywhere else
:meth:`torchmpm.Simulator.rollout` takes the general loop.
"""
from __future__ import annotations

from typing import Callable, Optional

import torch

from ..ops.open_loop_op import OpenLoopRollout
from .state import State

__all__ = ["fused_rollout"]


def fused_rollout(prepared, state: State, make_table: Callable[[], Optional[torch.Tensor]], channel: torch.Tensor,
                  basis: torch.Tensor, strength: float, t0: int = 0) -> Optional[State]:
    """The state after the table's ``T`` steps as one autograd node, or None where that does not apply.

    It applies on the CPU with the compiled kernels, eager mode, an actuation basis
    that needs no gradient, an elastic scene of one material (``prepared.open_loop_args()``: no Jp, no plastic parameters, each
    per-particle parameter the same tensor at every step, ``set_check_finite`` off)
    and a number ``strength``. The caller owns the rest of the decision: no
    colliders, pinned particles, recording, callback, checkpoints or progress bar,
    and no viscosity (the op takes none: a step prepared with one is refused).

    Args:
        prepared: the rollout's :class:`torchmpm.step.PreparedStep`.
        state: the initial :class:`State` (``x [B, N, dim]`` ...), without Jp.
        make_table: returns the ``[T, B, n_actuators]`` floating activations (the controller's
            table, shape-checked), or None for a controller without one; called only
            once the rest applies.
        channel: ``[N, m]`` int64 padded channels; basis: ``[N, m, dim, dim]``.
        strength: the actuation strength.
        t0: the rollout's index of its first step (a step's error names ``t0 + i``).
    Returns:
        The final :class:`State`, or None.
    Raises:
        ValueError: ``prepared`` has a viscosity.
    """
    from ..ops import actuation_op  # noqa: PLC0415 (loads the extension)

    if prepared.has_viscosity:
        raise ValueError("fused_rollout: the fused open-loop rollout op takes no viscosity; step a viscous scene "
                         "one step at a time (Simulator.rollout does)")

    args = prepared.open_loop_args()
    x = state.x
    if (args is None or x.device.type != "cpu" or isinstance(strength, torch.Tensor) or state.Jp is not None
            or basis.requires_grad  # the node differentiates the activations only
            or not actuation_op.available() or torch.compiler.is_compiling()
            or torch._C._are_functorch_transforms_active()):
        return None
    params, scalars = args
    table = make_table()
    if table is None:
        return None
    table = table.to(x.dtype).contiguous()
    inputs = (table, *(t.contiguous() for t in state.fields()[:4]), *params)
    keep = torch.is_grad_enabled() and any(t.requires_grad for t in inputs)
    plan = (channel.contiguous(), basis.to(x.dtype).contiguous(), float(strength), tuple(scalars), keep, int(t0))
    return State(*OpenLoopRollout.apply(plan, *inputs))
