"""The rollout loop: a controller and a step function, recording, and gradient checkpointing.

:func:`rollout` knows nothing about particles beyond :class:`State`; it takes the
step as a callable, so it runs the same with :func:`torchmpm.mpm_step`, the
pure-PyTorch reference or anything else of that shape::

    def step(t, state, action):            # action: the controller's output, or None
        return State(*torchmpm.reference.mpm_step(*state, **particle_args, **scene_args))

    result = rollout(step, state, 100, checkpoint_every=10)

With ``checkpoint_every=k`` the loop runs in segments of ``k`` steps under
``torch.utils.checkpoint`` (non-reentrant): only each segment's input state is
kept, and the segment is recomputed during backward. Memory then grows like
``steps / k`` states plus one segment's graph, instead of every step's graph,
at the cost of running the forward pass twice. The recomputation repeats the
same operations on the same inputs, so with a deterministic step the
gradients are bitwise the un-checkpointed ones.

An open-loop controller with an activation table (see :mod:`torchmpm.controllers`:
``uses_observation = False`` and ``activation_table(t0, steps, batch_size)``)
is asked for all its rows once per rollout, before the segments, instead of
once per step: bitwise the same activations and gradients, with one autograd
node for the whole rollout in place of a few per step.
"""
from __future__ import annotations

from typing import Callable, Optional, Sequence, Tuple, Union

import torch
from torch.utils.checkpoint import checkpoint

from ..progress import ProgressBar
from ..bodies.state import BodyState
from .state import RECORDABLE, STATE_FIELDS, RolloutResult, State, as_state

__all__ = ["rollout", "check_rollout_args", "needs_observation", "open_loop_rows", "open_loop_table", "Controller",
           "RolloutStep"]

#: ``controller(t: int, obs: Tensor[B, obs_dim]) -> Tensor[B, n_actuators]``
Controller = Callable[[int, torch.Tensor], torch.Tensor]
#: ``step(t: int, state: State, action: Optional[Tensor]) -> State``
RolloutStep = Callable[[int, State, Optional[torch.Tensor]], State]


def check_rollout_args(steps: int, checkpoint_every: Optional[int], record: Sequence[str], controller,
                       observe) -> None:
    """Raise ValueError for arguments :func:`rollout` refuses (``steps``, ``checkpoint_every``, ``record``)."""
    if not isinstance(steps, int) or isinstance(steps, bool) or steps < 1:
        raise ValueError(f"steps must be an int >= 1, got {steps!r}")
    if checkpoint_every is not None and (not isinstance(checkpoint_every, int) or isinstance(checkpoint_every, bool)
                                         or checkpoint_every < 1):
        raise ValueError(f"checkpoint_every must be an int >= 1 or None, got {checkpoint_every!r}")
    bad = [r for r in record if r not in RECORDABLE]
    if bad or isinstance(record, str):
        raise ValueError(f"record must be a sequence of names from {RECORDABLE}, got {record!r}")
    if "activation" in record and controller is None:
        raise ValueError("record=('activation',) needs a controller")
    if "observation" in record and observe is None:
        raise ValueError("record=('observation',) needs an observe function")


def _defining_class(cls: type, name: str) -> Optional[type]:
    return next((k for k in cls.__mro__ if name in vars(k)), None)


def open_loop_table(controller: Optional[Controller], t0: int, steps: int,
                    batch_size: int) -> Optional[torch.Tensor]:
    """The controller's activations for steps ``t0 .. t0 + steps - 1`` from its ``activation_table``.

    None (call the controller at every step) unless it is an open-loop ``nn.Module``
    (``uses_observation = False``) without forward hooks whose ``forward`` is
    defined by the class that defines ``activation_table``: a subclass that
    overrides only ``forward`` is called step by step.

    Returns:
        ``[steps, B, n_actuators]``.
    """
    if not isinstance(controller, torch.nn.Module) or getattr(controller, "uses_observation", True):
        return None
    owner = _defining_class(type(controller), "activation_table")
    if owner is None or owner is not _defining_class(type(controller), "forward"):
        return None
    if controller._forward_hooks or controller._forward_pre_hooks:
        return None
    table = controller.activation_table(t0, steps, batch_size)
    if not isinstance(table, torch.Tensor) or table.dim() != 3 or tuple(table.shape[:2]) != (steps, batch_size):
        raise ValueError(f"{type(controller).__name__}.activation_table({t0}, {steps}, {batch_size}) must return "
                         f"a tensor of shape [{steps}, {batch_size}, n_actuators], got "
                         f"{list(table.shape) if isinstance(table, torch.Tensor) else type(table).__name__}")
    return table


def open_loop_rows(controller: Optional[Controller], t0: int, steps: int,
                   batch_size: int) -> Optional[Tuple[torch.Tensor, ...]]:
    """:func:`open_loop_table` as ``steps`` tensors ``[B, n_actuators]`` (views of the table), or None."""
    table = open_loop_table(controller, t0, steps, batch_size)
    return None if table is None else table.unbind(0)


def needs_observation(controller: Optional[Controller], record: Sequence[str]) -> bool:
    """Whether :func:`rollout` will call ``observe``: to record it, or for a controller that uses it.

    A controller declares it does not with ``uses_observation = False``.
    """
    return "observation" in record or (controller is not None and getattr(controller, "uses_observation", True))


def rollout(step: RolloutStep, state: State, steps: int, *, controller: Optional[Controller] = None,
            observe: Optional[Callable[[State], torch.Tensor]] = None,
            check_action: Optional[Callable[[torch.Tensor, State], torch.Tensor]] = None,
            record: Sequence[str] = (), callback: Optional[Callable[[int, State], None]] = None,
            checkpoint_every: Optional[int] = None, t0: int = 0,
            progress: Union[bool, ProgressBar] = False) -> RolloutResult:
    """Run ``steps`` steps of ``step`` from ``state``, driven by ``controller``.

    Each step ``t`` (``t0 <= t < t0 + steps``): ``obs = observe(state)``;
    ``a = check_action(controller(t, obs), state)``; ``state = step(t, state, a)``.
    A controller with ``uses_observation = False`` (or no ``observe``) gets an
    empty ``[B, 0]`` observation, and the observation is not computed for it;
    one with an activation table (:func:`open_loop_rows`) is asked for every
    step's ``controller(t, obs)`` at once, before the first step.

    Args:
        step: ``step(t, state, action) -> State`` (or a 4-tuple); ``action`` is None
            without a controller.
        state: the initial :class:`State` (``x, v [B, N, dim]``, ``C, F [B, N, dim, dim]``,
            ``Jp [B, N]`` or None, free bodies' ``bodies`` or None); the step gets and returns all of it
            (checkpointed segments carry every field, so the gradients stay bitwise those without).
        steps: number of steps ``T >= 1``.
        controller: ``controller(t, obs) -> Tensor[B, n_actuators]``, or None.
        observe: ``observe(state) -> Tensor[B, obs_dim]``, or None.
        check_action: validates/converts the controller's output before it is
            recorded and stepped (e.g. shape and dtype); default: as it is.
        record: any of ``"x", "v", "C", "F", "Jp"`` (the state after each step, stacked to
            ``[T, B, ...]``), ``"bodies"`` (the free bodies' ``t, Q, u, w`` after each step, as
            :attr:`RolloutResult.bodies`), ``"observation"``, ``"activation"``.
        callback: ``callback(t, state_after_step_t)``, once per step in the forward
            pass (never during checkpoint recomputation). Its tensors are not
            checkpointed: do not build a loss from them.
        checkpoint_every: ``k``: checkpoint segments of ``k`` steps (see the module
            docstring); ignored when grad mode is off. Recorded tensors are kept in full.
        t0: step index of the first step (what the controller and ``step`` see).
        progress: True (or a :class:`ProgressBar`, then not closed here) to show
            forward progress; recomputation does not advance it.
    Returns:
        :class:`RolloutResult` with the final state and what was recorded.
    """
    check_rollout_args(steps, checkpoint_every, record, controller, observe)
    state = as_state(state)
    B = state.batch_size
    want_obs = observe is not None and needs_observation(controller, record)
    state_keys = [r for r in STATE_FIELDS if r in record]
    if "Jp" in record and state.Jp is None:
        raise ValueError("record=('Jp',) needs a state with Jp (snow's plastic volume ratio); this one has none")
    rec_bodies = "bodies" in record
    if rec_bodies and state.bodies is None:
        raise ValueError("record=('bodies',) needs a state with free bodies (State.bodies); this one has none")
    body_keys = ["t", "Q", "u", "w"] if rec_bodies else []
    n_fields = len(state.fields())  # 5, or 10 with free bodies: what each checkpointed segment carries
    rec_obs, rec_act = "observation" in record, "activation" in record
    bar = progress if isinstance(progress, ProgressBar) else ProgressBar(
        steps, "rollout", enabled=bool(progress))
    done_segments = set()
    rows = open_loop_rows(controller, t0, steps, B)  # computed once, outside the checkpointed segments

    recorded = (state_keys + ["bodies." + k for k in body_keys] + (["observation"] if rec_obs else [])
                + (["activation"] if rec_act else []))

    def segment(t_start: int, n: int, *tensors: torch.Tensor) -> Tuple[torch.Tensor, ...]:
        # Runs in the forward pass and again during backward when checkpointed;
        # side effects (callback, progress) only happen the first time.
        first = t_start not in done_segments
        s = State(*tensors)  # x, v, C, F, Jp (and the bodies' t, Q, u, w, contact)
        out = []  # per step, the recorded tensors in the order of `recorded`
        for t in range(t_start, t_start + n):
            obs = observe(s) if want_obs else None
            a = None
            if controller is not None:
                a = rows[t - t0] if rows is not None else controller(t, obs if obs is not None else s.x.new_zeros(B, 0))
                if check_action is not None:
                    a = check_action(a, s)
            s = as_state(step(t, s, a))
            out += ([getattr(s, k) for k in state_keys] + [getattr(s.bodies, k) for k in body_keys]
                    + ([obs] if rec_obs else []) + ([a] if rec_act else []))
            if first:
                if callback is not None:
                    callback(t, s)
                bar.update()
        done_segments.add(t_start)
        return s.fields() + tuple(out)

    use_ckpt = checkpoint_every is not None and torch.is_grad_enabled()
    k = checkpoint_every if use_ckpt else steps
    per_step = []
    tensors = state.fields()
    try:
        for t_start in range(t0, t0 + steps, k):
            n = min(k, t0 + steps - t_start)
            if use_ckpt:
                out = checkpoint(segment, t_start, n, *tensors, use_reentrant=False)
            else:
                out = segment(t_start, n, *tensors)
            tensors = out[:n_fields]
            per_step += out[n_fields:]
    finally:
        if not isinstance(progress, ProgressBar):
            bar.close()
    # One stack per name over all steps, whatever the segments: the autograd graph, and
    # so the order in which gradients are summed, is the same with and without checkpointing.
    result = RolloutResult(State(*tensors), steps=steps)
    m = len(recorded)
    body_traj = {}
    for i, name in enumerate(recorded):
        stacked = torch.stack(per_step[i::m])
        if name.startswith("bodies."):
            body_traj[name[len("bodies."):]] = stacked
        elif name == "observation":
            result.observations = stacked
        elif name == "activation":
            result.activations = stacked
        else:
            result.trajectory[name] = stacked
    if body_traj:
        result.bodies = BodyState(**body_traj)
    return result
