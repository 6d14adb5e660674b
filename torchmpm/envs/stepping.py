"""One environment step that stays in the stable range and on the grid, or says why it cannot.

An environment step holds one activation ``[B, n_actuators]`` for ``steps``
simulation steps of the simulator's ``dt``. :func:`advance` runs them in chunks
of ``guard.check_every`` steps and, per environment:

- before each chunk, asks the stability criterion (:func:`torchmpm.physics.max_stable_dt`,
  the rule the Simulator's own check applies to the current velocities) how many
  pieces ``k = ceil(dt / max_stable_dt)`` each ``dt`` must be cut into; the chunk then
  runs as ``k * n`` steps of ``dt / k``, the same simulated time. An environment that
  needs more than ``guard.max_subdivisions`` stops: ``"unstable: ..."``;
- after each chunk, stops an environment whose state is not finite (``"unstable: ..."``)
  or has a particle outside the box the step accepts (:func:`torchmpm.domain.outside_box`,
  ``"left the domain: ..."``), and puts it back to its state before the chunk, the last
  one known to be valid.

Environments are grouped by ``k`` and each group runs as one sub-batch. The CPU
kernels' results do not depend on the batch composition, so an environment's
trajectory does not depend on the other environments'. A particle can leave the
grid in the middle of a chunk; the step refuses such a state with a ValueError,
and the chunk is then replayed one step at a time, checking after each step, so
the environments that leave stop at their last valid state (a ValueError that the
checks do not explain still propagates).

A stopped environment's state stays in place (its episode is over: the caller
truncates it). The state stays in the autograd graph: gathers and scatters
of the rows are differentiable; the choice of ``k`` is not (a step size).
"""
from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Dict, Iterator, List, Optional, Tuple

import numpy as np
import torch

from ..domain import outside_box, particle_box
from ..physics import max_stable_dt
from ..simulator import Simulator, State

__all__ = ["StepGuard", "GuardedStep", "Hold", "advance"]

# dt / k is chosen this far (relative) below max_stable_dt, so that the Simulator's own check of the same
# criterion, evaluated the other way round ((c + |v|) dt / dx <= cfl_limit), accepts it despite rounding.
_ROUNDING_MARGIN = 1e-9


@dataclass(frozen=True)
class StepGuard:
    """How :func:`advance` keeps a task's environment step stable.

    Attributes:
        check_every: simulation steps (of the scene's ``dt``) between two checks, ``>= 1``.
        max_subdivisions: the most pieces a ``dt`` may be cut into before the episode
            ends as unstable, ``>= 1``.
    """

    check_every: int
    max_subdivisions: int

    def __post_init__(self) -> None:
        for name in ("check_every", "max_subdivisions"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"StepGuard.{name} must be an int >= 1, got {value!r}")


@dataclass
class GuardedStep:
    """What :func:`advance` did.

    Attributes:
        state: the :class:`State` ``[B, ...]`` after the step (stopped environments:
            their last valid state).
        reasons: ``B`` entries, None or why that environment had to stop.
        subdivisions: ``[B]`` int64 numpy, the largest ``k`` an environment ran with
            (0 where it was not advanced).
    """

    state: State
    reasons: List[Optional[str]]
    subdivisions: np.ndarray


class Hold:
    """Controller that applies one activation ``[B, n_actuators]`` at every step."""

    uses_observation = False

    def __init__(self, activation: torch.Tensor) -> None:
        self.activation = activation

    def __call__(self, t: int, obs: torch.Tensor) -> torch.Tensor:
        return self.activation


def advance(sim: Simulator, state: State, activation: torch.Tensor, steps: int, guard: StepGuard,
            active: Optional[np.ndarray] = None) -> GuardedStep:
    """Hold ``activation`` for ``steps`` steps of ``sim.dt`` in every active environment, stopping the ones that cannot.

    Args:
        sim: the batched simulator (its ``dt`` is changed only during a subdivided chunk).
        state: :class:`State` ``[B, ...]``.
        activation: ``[B, n_actuators]`` in the state's dtype.
        steps: simulation steps of ``sim.dt``, ``>= 1``.
        guard: the task's :class:`StepGuard`.
        active: ``[B]`` bool, the environments to advance (default all); the others keep their state.
    Returns:
        :class:`GuardedStep`.
    """
    B = state.batch_size
    running = np.ones(B, dtype=bool) if active is None else np.array(active, dtype=bool)
    reasons: List[Optional[str]] = [None] * B
    subdivisions = np.zeros(B, dtype=np.int64)
    # A state handed in from outside (e.g. edited) may already be invalid: such an environment stops as it is.
    for b, why in enumerate(_invalid(sim, state)):
        if why is not None and running[b]:
            reasons[b], running[b] = why, False
    done = 0
    while done < steps and running.any():
        n = min(guard.check_every, steps - done)
        pieces = _subdivisions(sim, state, np.flatnonzero(running), guard, reasons)
        for b, k in pieces.items():
            if k is None:
                running[b] = False
            else:
                subdivisions[b] = max(subdivisions[b], k)
        for k in sorted({k for k in pieces.values() if k is not None}):
            members = [b for b, kb in pieces.items() if kb == k]
            state = _run_group(sim, state, activation, members, n, k, reasons, running)
        done += n
    return GuardedStep(state, reasons, subdivisions)


# ---------------------------------------------------------------------- the checks


def _subdivisions(sim: Simulator, state: State, envs: np.ndarray, guard: StepGuard,
                  reasons: List[Optional[str]]) -> Dict[int, Optional[int]]:
    # k per environment in envs, or None (and its reason) where more than guard.max_subdivisions are needed.
    if envs.size == 0:
        return {}
    if sim.cfl_limit is None:  # the scene's stability check is off: nothing to subdivide for
        return {int(b): 1 for b in envs}
    params = sim.step_kwargs()

    def stable_dt(velocity: torch.Tensor) -> float:
        return max_stable_dt(dx=sim.dx, **params, velocity=velocity, cfl_limit=sim.cfl_limit) * (1 - _ROUNDING_MARGIN)

    v = state.v.detach()
    some = v if envs.size == state.batch_size else v[torch.as_tensor(envs, device=v.device)]
    if sim.dt <= stable_dt(some):  # the usual case: one sync for all
        return {int(b): 1 for b in envs}
    out: Dict[int, Optional[int]] = {}
    for b in envs:
        b = int(b)
        limit = stable_dt(v[b])
        k = math.ceil(sim.dt / limit) if math.isfinite(limit) and limit > 0 else math.inf
        if k > guard.max_subdivisions:
            speed = float(v[b].norm(dim=-1).max())
            reasons[b] = (f"unstable: the fastest particle moves at {speed:.4g} per unit time; with the elastic wave "
                          f"speed the stability criterion needs dt <= {limit:.3g}, more than max_subdivisions="
                          f"{guard.max_subdivisions} pieces of dt={sim.dt:.3g}")
            out[b] = None
        else:
            out[b] = k
    return out


def _invalid(sim: Simulator, state: State) -> List[Optional[str]]:
    # Per row of state: None, or why the step cannot continue from it: a non-finite velocity, or a particle
    # off the grid (outside_box also flags non-finite positions). C and F feed the next velocity, so a
    # non-finite one shows there one chunk later. One sync in the usual case.
    B = state.batch_size
    x, v = state.x.detach(), state.v.detach()
    outside = outside_box(x, sim.dx, sim.grid_res)  # [B, N]
    bad = ~torch.isfinite(v).reshape(B, -1).all(1) | outside.any(1)
    body_bad = None
    if state.bodies is not None:  # a free body's pose or velocity that is not finite ends the episode too
        body_bad = ~torch.cat([f.detach().reshape(B, -1) for f in state.bodies[:4]], 1).isfinite().all(1)
        bad = bad | body_bad
    out: List[Optional[str]] = [None] * B
    if not bool(bad.any()):
        return out
    for b in torch.nonzero(bad).flatten().tolist():
        if not bool(torch.isfinite(x[b]).all() and torch.isfinite(v[b]).all()):
            out[b] = "unstable: the state became non-finite (NaN or inf)"
            continue
        if body_bad is not None and bool(body_bad[b]):
            out[b] = "unstable: a free body's pose or velocity became non-finite (NaN or inf)"
            continue
        p = int(torch.nonzero(outside[b])[0, 0])
        pos = ", ".join(f"{float(c):.4g}" for c in x[b, p])
        box = " x ".join(f"[{lo:.4g}, {hi:.4g})" for lo, hi in particle_box(sim.dx, sim.grid_res))
        out[b] = (f"left the domain: {int(outside[b].sum())} particle(s) outside the grid box {box} "
                  f"(first: particle {p} at [{pos}])")
    return out


# ---------------------------------------------------------------------- running a group


def _run_group(sim: Simulator, state: State, activation: torch.Tensor, members: List[int], n: int, k: int,
               reasons: List[Optional[str]], running: np.ndarray) -> State:
    # Advance the rows `members` by n steps of dt, as n * k steps of dt / k; stop the rows that fail.
    whole = members == list(range(state.batch_size))
    idx = torch.as_tensor(members, device=state.x.device)
    before = state if whole else _rows(state, idx)
    act = activation if whole else activation.index_select(0, idx)
    why_stopped: List[Optional[str]] = [None] * len(members)
    with _time_step(sim, sim.dt / k):
        try:
            after = sim.rollout(before, n * k, Hold(act)).state
        except ValueError:
            after, why_stopped = _replay(sim, before, act, n * k)  # a particle left the grid inside the chunk
    for local, why in enumerate(why_stopped):
        if why is not None:
            reasons[members[local]] = why
            running[members[local]] = False
    # Rows that end invalid go back to their state before the chunk.
    bad = []
    for local, why in enumerate(_invalid(sim, after)):
        if why is not None:
            bad.append(local)
            reasons[members[local]] = why
            running[members[local]] = False
    if bad:
        keep = torch.zeros(len(members), dtype=torch.bool, device=state.x.device)
        keep[bad] = True
        after = _where_rows(keep, before, after)
    return after if whole else _put_rows(state, idx, after)


def _replay(sim: Simulator, state: State, activation: torch.Tensor, steps: int) -> Tuple[State, List[Optional[str]]]:
    # One step at a time (Simulator.step: the same kernels, no stability check), holding each row that
    # becomes invalid at its last valid state; held rows are not stepped again. Returns the state and,
    # per row, why it was held (None where it was not).
    B = state.batch_size
    reasons: List[Optional[str]] = [None] * B
    for _ in range(steps):
        live = [b for b in range(B) if reasons[b] is None]
        if not live:
            break
        idx = torch.as_tensor(live, device=state.x.device)
        current = _rows(state, idx)
        nxt = sim.step(current, activation.index_select(0, idx))
        broken = _invalid(sim, nxt)
        for local, why in enumerate(broken):
            if why is not None:
                reasons[live[local]] = why
        held = torch.tensor([why is not None for why in broken], dtype=torch.bool, device=state.x.device)
        state = _put_rows(state, idx, _where_rows(held, current, nxt))
    return state, reasons


# ---------------------------------------------------------------------- rows of a State


@contextmanager
def _time_step(sim: Simulator, dt: float) -> Iterator[None]:
    # The simulator's dt for the duration of a subdivided chunk (its rollout and check read sim.dt).
    saved = sim.dt
    sim.dt = dt
    try:
        yield
    finally:
        sim.dt = saved


# A free body's contact warm start is None before the first step and a tensor after it: where one of
# two states has it and the other not, None stands for zero impulses (the same as no warm start).


def _zeros_for(f: Optional[torch.Tensor], like: Optional[torch.Tensor], B: int) -> Optional[torch.Tensor]:
    return f if f is not None or like is None else like.new_zeros((B,) + tuple(like.shape[1:]))


def _rows(state: State, idx: torch.Tensor) -> State:
    return State(*(None if f is None else f.index_select(0, idx) for f in state.fields()))


def _put_rows(state: State, idx: torch.Tensor, rows: State) -> State:
    B = state.batch_size
    return State(*(None if r is None and f is None else _zeros_for(f, r, B).index_copy(0, idx, _zeros_for(r, f, len(idx)))
                   for f, r in zip(state.fields(), rows.fields())))


def _where_rows(mask: torch.Tensor, yes: State, no: State) -> State:
    # Row b from `yes` where mask[b], else from `no`.
    B = yes.batch_size

    def pick(a: Optional[torch.Tensor], b: Optional[torch.Tensor]) -> Optional[torch.Tensor]:
        if a is None and b is None:
            return None
        a, b = _zeros_for(a, b, B), _zeros_for(b, a, B)
        return torch.where(mask.view(-1, *([1] * (a.dim() - 1))), a, b)

    return State(*(pick(a, b) for a, b in zip(yes.fields(), no.fields())))
