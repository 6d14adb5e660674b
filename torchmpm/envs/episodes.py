"""``EpisodeBatch``: B episodes of one task simulated as one batched rollout, tensors in and out.

The gymnasium adapters (:mod:`torchmpm.envs.vector`, :mod:`torchmpm.envs.single`)
are thin layers over it: numpy conversion, spaces, seeding, autoreset. Its
:meth:`EpisodeBatch.step` is differentiable: the state stays in the autograd
graph from step to step (until :meth:`EpisodeBatch.detach`), so a loss built
from a few steps' rewards back-propagates into the actions (the policy) and
into any parameter of :attr:`EpisodeBatch.sim` (e.g. ``sim.make_parameter("E")``).
"""
from __future__ import annotations

import math
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from ..observations import body_observation_bounds
from ..simulator import Simulator, State
from .specs import TaskSpec
from .stepping import Hold, advance

__all__ = ["EpisodeBatch", "given_goals", "action_tensor", "numpy_observation", "as_seeds"]


class EpisodeBatch:
    """``num_envs`` episodes of ``spec`` in one batched :class:`Simulator`.

    Args:
        spec: the task (:data:`torchmpm.envs.specs.WALKER`, ``FINGER``).
        num_envs: ``B``.
        device, dtype: of the simulation (default cpu, float32).
        substeps, max_episode_steps: override the spec's.
    Attributes:
        sim: the batched :class:`Simulator` (shared by all B episodes).
        state: the current :class:`State` ``[B, ...]``.
        goal: ``[B, dim]`` goals (tasks with goals) or None.
        elapsed: ``[B]`` int64 numpy, environment steps taken in each episode.
        subdivisions: ``[B]`` int64 numpy, per environment the most pieces the last
            :meth:`step` cut a time step into (guarded tasks; 1 for an unguarded one, 0
            where the environment was not stepped).
    """

    def __init__(self, spec: TaskSpec, num_envs: int, *, device: Optional[Union[str, torch.device]] = None,
                 dtype: torch.dtype = torch.float32, substeps: Optional[int] = None,
                 max_episode_steps: Optional[int] = None) -> None:
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        self.spec = spec
        self.num_envs = num_envs
        self.substeps = _positive_int("substeps", spec.substeps if substeps is None else substeps)
        self.max_episode_steps = _positive_int("max_episode_steps", spec.max_episode_steps
                                               if max_episode_steps is None else max_episode_steps)
        self.sim = spec.make_simulator(None if device is None else torch.device(device), dtype)
        self.n_actuators = self.sim.n_actuators
        self.obs_dim = self.sim.observation_dim(with_target=spec.goal_box is not None)
        self.state = self.sim.initial_state(num_envs)
        dim = self.sim.dim
        self.goal = None if spec.goal_box is None else self.state.x.new_zeros(num_envs, dim)
        self.elapsed = np.zeros(num_envs, dtype=np.int64)
        self.subdivisions = np.zeros(num_envs, dtype=np.int64)

    # ------------------------------------------------------------------ episodes

    def reset(self, envs: np.ndarray, goals: Optional[np.ndarray] = None) -> None:
        """Start new episodes in the environments where ``envs`` (``[B]`` bool) is True.

        Args:
            envs: ``[B]`` bool mask.
            goals: ``[B, dim]`` goals for tasks with goals (rows outside ``envs`` ignored).
        """
        envs = np.asarray(envs, dtype=bool)
        if envs.shape != (self.num_envs,):
            raise ValueError(f"envs must be a [{self.num_envs}] bool mask, got shape {list(envs.shape)}")
        if not envs.any():
            return
        mask = torch.from_numpy(envs).to(self.state.x.device)
        rest = self.sim.initial_state(self.num_envs)
        # fields(): snow's Jp and the free bodies reset with the rest (None where there are none); a body
        # contact warm start resets to zero impulses (the rest has none yet), which is the same as none.
        self.state = State(*(None if s is None else torch.where(mask.view(-1, *([1] * (s.dim() - 1))),
                                                                torch.zeros_like(s) if r is None else r, s)
                             for s, r in zip(self.state.fields(), rest.fields())))
        if self.goal is not None:
            if goals is None:
                raise ValueError(f"the {self.spec.name} task needs goals [{self.num_envs}, {self.sim.dim}] on reset")
            g = torch.as_tensor(np.asarray(goals, dtype=np.float64), dtype=self.goal.dtype, device=self.goal.device)
            if tuple(g.shape) != tuple(self.goal.shape):
                raise ValueError(f"goals must have shape {list(self.goal.shape)}, got {list(g.shape)}")
            self.goal = torch.where(mask.unsqueeze(1), g, self.goal)
        self.elapsed[envs] = 0

    def detach(self) -> None:
        """Cut the state (and goals) from the autograd graph: the start of a new differentiable horizon."""
        self.state = self.state.detach()
        if self.goal is not None:
            self.goal = self.goal.detach()

    # ------------------------------------------------------------------ stepping

    def observation(self) -> torch.Tensor:
        """``[B, obs_dim]``: :meth:`Simulator.observe` of the state (then the goal, for tasks with goals)."""
        return self.sim.observe(self.state, self.goal)

    def check_action(self, action: torch.Tensor) -> torch.Tensor:
        """``action`` ``[B, n_actuators]`` as the simulation dtype; refuses wrong shapes, non-finite or out-of-range values."""
        shape = (self.num_envs, self.n_actuators)
        if not isinstance(action, torch.Tensor):
            raise TypeError(f"action must be a tensor of shape {list(shape)}, got {type(action).__name__}")
        if tuple(action.shape) != shape:
            raise ValueError(f"action must have shape {list(shape)} (num_envs, n_actuators), got {list(action.shape)}")
        if not action.is_floating_point():
            raise TypeError(f"action must be floating point, got {action.dtype}")
        a = action.detach()
        if not bool(torch.isfinite(a).all()):
            raise ValueError("action has non-finite entries")
        if bool((a.abs() > 1).any()):
            raise ValueError(f"action entries must lie in [-1, 1] (the action space), got range "
                             f"[{float(a.min()):.4g}, {float(a.max()):.4g}]; clip them first "
                             "(e.g. gymnasium.wrappers.ClipAction, or torch.tanh for a differentiable policy)")
        return action.to(device=self.state.x.device, dtype=self.state.x.dtype)

    def step(self, action: torch.Tensor, active: Optional[np.ndarray] = None
             ) -> Tuple[torch.Tensor, torch.Tensor, np.ndarray, np.ndarray, List[Optional[str]]]:
        """Hold ``action`` ``[B, n_actuators]`` for ``substeps`` simulation steps.

        A guarded task (``spec.guard``) advances through
        :func:`torchmpm.envs.stepping.advance`: an environment whose state cannot go on
        stably or on the grid stops and is truncated, with the reason. An unguarded
        one (v0) runs one rollout, which raises ValueError if the state leaves the
        stable range or the grid.

        Args:
            action: ``[B, n_actuators]`` in ``[-1, 1]``.
            active: ``[B]`` bool, the environments to step (default all); the others keep
                their state and ``elapsed`` (their reward is computed but meaningless).
                Only a guarded task can leave environments out.
        Returns:
            ``(observation [B, obs_dim], reward [B], terminated [B] bool numpy,
            truncated [B] bool numpy, reasons)``: observation and reward are tensors in
            the autograd graph of ``action``, the previous state and the simulator's
            parameters (when gradients are enabled); ``reasons[b]`` says why
            environment ``b`` was truncated (None where it was not): ``"unstable: ..."``,
            ``"left the domain: ..."`` or ``"time limit: ..."``.
        """
        a = self.check_action(action)
        before = self.state
        if self.spec.guard is None:
            if active is not None and not np.all(active):
                raise ValueError(f"the unguarded {self.spec.env_id} steps every environment; active must be None")
            self.state = self.sim.rollout(before, self.substeps, Hold(a)).state
            reasons: List[Optional[str]] = [None] * self.num_envs
            self.subdivisions[:] = 1
            stepped = np.ones(self.num_envs, dtype=bool)
        else:
            stepped = np.ones(self.num_envs, dtype=bool) if active is None else np.asarray(active, dtype=bool)
            if stepped.shape != (self.num_envs,):
                raise ValueError(f"active must be a [{self.num_envs}] bool mask, got shape {list(stepped.shape)}")
            out = advance(self.sim, before, a, self.substeps, self.spec.guard, stepped)
            self.state, reasons, self.subdivisions = out.state, out.reasons, out.subdivisions
        reward = self.spec.reward(self.sim, before, self.state, self.goal)
        self.elapsed[stepped] += 1
        terminated = np.zeros(self.num_envs, dtype=bool)  # neither task has a terminal state
        for b in np.flatnonzero(stepped & (self.elapsed >= self.max_episode_steps)):
            if reasons[b] is None:
                reasons[b] = f"time limit: {self.max_episode_steps} steps"
        truncated = np.array([r is not None for r in reasons], dtype=bool)
        return self.observation(), reward, terminated, truncated, reasons

    def observation_bounds(self) -> Tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` ``[obs_dim]`` float32: centres of mass inside the grid, velocities unbounded, free bodies'
        orientations in ``[-1, 1]``, goals in their box."""
        extent = [(r - 1) * self.sim.dx for r in self.sim.grid_res]
        dim, lo, hi = self.sim.dim, [], []
        for _ in range(self.sim.n_groups):
            lo += [0.0] * dim + [-math.inf] * dim
            hi += extent + [math.inf] * dim
        if self.sim.bodies is not None:
            b_lo, b_hi = body_observation_bounds(dim, len(self.sim.bodies), extent)
            lo += b_lo
            hi += b_hi
        if self.spec.goal_box is not None:
            lo += list(self.spec.goal_box[0])
            hi += list(self.spec.goal_box[1])
        return np.asarray(lo, dtype=np.float32), np.asarray(hi, dtype=np.float32)


def _positive_int(name: str, value: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ValueError(f"{name} must be an int >= 1, got {value!r}")
    return value


def given_goals(spec: TaskSpec, goal, n: int, dim: int) -> Optional[np.ndarray]:
    """``reset(options={"goal": ...})``'s goal, ``[dim]`` or ``[n, dim]``, as ``[n, dim]`` float64 (None if not given).

    Refuses a goal for a task without goals, a wrong shape, and a goal outside
    the task's goal box (the observation space bounds the goal by that box).
    """
    if goal is None:
        return None
    if spec.goal_box is None:
        raise ValueError(f"the {spec.name} task has no goal; options['goal'] must not be given")
    g = np.asarray(goal, dtype=np.float64)
    if g.shape not in ((dim,), (n, dim)):
        raise ValueError(f"options['goal'] must have shape [{dim}] or [{n}, {dim}], got {list(g.shape)}")
    lo, hi = (np.asarray(b, dtype=np.float64) for b in spec.goal_box)
    if not (np.isfinite(g).all() and (g >= lo).all() and (g <= hi).all()):
        raise ValueError(f"options['goal'] must lie in the goal box {spec.goal_box}, got {g.tolist()}")
    return np.broadcast_to(g, (n, dim)).copy()


def action_tensor(actions, device: torch.device) -> torch.Tensor:
    """A numpy (or list) action as a tensor on ``device``; integer actions become float64 values."""
    a = torch.as_tensor(np.asarray(actions), device=device)
    return a if a.is_floating_point() else a.to(torch.float64)


def numpy_observation(obs: torch.Tensor) -> np.ndarray:
    """An observation tensor as a new float32 numpy array (the spaces' dtype)."""
    return obs.detach().cpu().numpy().astype(np.float32)


def as_seeds(seed: Union[None, int, Sequence[int]], n: int) -> Sequence[Optional[int]]:
    """Per-environment seeds: ``seed + i`` for an int (as gymnasium's SyncVectorEnv), a list as given, or Nones."""
    if seed is None:
        return [None] * n
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        return [int(seed) + i for i in range(n)]
    seeds = list(seed)
    if len(seeds) != n:
        raise ValueError(f"seed must be an int, None or {n} ints (one per environment), got {len(seeds)}")
    return seeds
