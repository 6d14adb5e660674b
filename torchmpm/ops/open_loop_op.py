"""The fused open-loop rollout op as one autograd node: ``torchmpm::open_loop_rollout`` and its backward.

A rollout driven by an activation table needs no Python between its steps: each
step is the actuation-stress op on the step's row of the table, then the step
op. :class:`OpenLoopRollout` runs the whole loop inside one ``autograd.Function``
whose forward and backward are one op call each (``csrc/cpu/open_loop_cpu.cpp``):
the forward calls the two compiled ops per step below the autograd key and keeps
each step's input state; the backward walks the steps in reverse, calling
``mpm_step_backward`` and ``actuation_stress_backward`` per step, and sums the
per-particle parameters' gradients in the order autograd sums them over a
step-by-step rollout (last step first). The same kernels on the same inputs, so
the final state and every gradient are bitwise those of the step-by-step loop
(``tests/test_open_loop.py``). When it applies: :func:`torchmpm.simulator.open_loop.fused_rollout`.
"""
from __future__ import annotations

import contextlib
import gc
from typing import Iterator

import torch

__all__ = ["OpenLoopRollout"]


@contextlib.contextmanager
def _no_cyclic_gc() -> Iterator[None]:
    """Python's cyclic garbage collector paused (and restored) around the rollout's op calls.

    The forward returns four Python tensors per step that live until the
    backward; every few hundred new objects the collector runs, and its full
    collections walk every object of the process (about 200,000 with torch
    imported): 5-8% of the walker's iteration when the loop was in Python. The
    calls create no reference cycles, so pausing it frees nothing later than it
    would have been.
    """
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


class OpenLoopRollout(torch.autograd.Function):
    """``steps`` steps from ``(x, v, C, F)`` with ``S_t = actuation_stress(table[t])``; returns the last state.

    Args of ``apply(plan, table, x, v, C, F, mass, volume, mu, lam)``:
        plan: ``(channel [N, m] int64, basis [N, m, dim, dim], strength, scalars, keep, t0)``;
            ``scalars`` the step op's non-tensor arguments, ``keep`` whether to keep the
            states for a backward, ``t0`` the rollout's index of step 0 (for error messages).
        table: ``[T, B, n_actuators]`` activations, the state's dtype, contiguous.
        x, v, C, F: ``[B, N, dim]``, ``[B, N, dim, dim]`` contiguous.
        mass, volume, mu, lam: ``[B, N]`` contiguous, as the step op takes them.
    """

    @staticmethod
    def forward(ctx, plan, table, x, v, C, F, mass, volume, mu, lam):
        channel, basis, strength, scalars, keep, t0 = plan
        params = (mass, volume, mu, lam)
        # The first state is an input (save_for_backward checks it is not modified in place
        # before the backward); the later ones exist only here.
        ctx.save_for_backward(table, x, v, C, F, *params)
        with torch._C._AutoDispatchBelowAutograd(), _no_cyclic_gc():
            out = torch.ops.torchmpm.open_loop_rollout.default(table, channel, basis, strength, x, v, C, F,
                                                               *params, *scalars, keep, t0)
        ctx.states = out[4:]  # the inputs of steps 1 .. T-1, four tensors each
        ctx.plan = plan
        return tuple(out[:4])

    @staticmethod
    def backward(ctx, gx, gv, gC, gF):
        create_graph = torch.is_grad_enabled()
        with torch.no_grad():
            grads = OpenLoopRollout._vjp(ctx, gx, gv, gC, gF)
        if create_graph:
            # The kernels' gradients are not differentiable again: tie them to what they depend
            # on through a node whose backward raises, so that a double backward fails loudly
            # instead of missing this node's terms.
            deps = [t for t in (*ctx.saved_tensors, gx, gv, gC, gF) if t is not None and t.requires_grad]
            given = [i for i, g in enumerate(grads) if g is not None]
            if deps and given:
                tied = _NoSecondDerivative.apply(len(given), *(grads[i] for i in given), *deps)
                grads = list(grads)
                for i, g in zip(given, tied):
                    grads[i] = g
                grads = tuple(grads)
        return grads

    @staticmethod
    def _vjp(ctx, gx, gv, gC, gF):
        table, x0, v0, C0, F0, *params = ctx.saved_tensors
        channel, basis, strength, scalars, _, _ = ctx.plan
        # Kept whole (a retained graph runs this again); freed with the graph.
        states = [x0, v0, C0, F0, *ctx.states]
        needs = ctx.needs_input_grad[1:10]  # table, x, v, C, F, mass, volume, mu, lam
        cot = [torch.zeros_like(s) if g is None else g.contiguous() for g, s in zip((gx, gv, gC, gF), states)]
        with torch._C._AutoDispatchBelowAutograd(), _no_cyclic_gc():
            out = torch.ops.torchmpm.open_loop_rollout_backward.default(
                *cot, table, channel, basis, strength, states, *params, *scalars, list(needs))
        return (None, *(g if want else None for g, want in zip(out, needs)))


class _NoSecondDerivative(torch.autograd.Function):
    """Passes ``n`` gradients through (copies); its own backward raises: no double backward."""

    @staticmethod
    def forward(ctx, n, *tensors):
        return tuple(t.clone() for t in tensors[:n])

    @staticmethod
    def backward(ctx, *grads):
        raise RuntimeError(
            "torchmpm: the fused open-loop rollout (Simulator.rollout with an open-loop controller on the CPU) "
            "has no second derivative: a gradient of its gradient (create_graph=True, then backward through "
            "the result) is not implemented. Differentiate it once, or step with the pure-PyTorch "
            "torchmpm.reference.mpm_step (Simulator(step_fn=...)) for higher-order derivatives.")
