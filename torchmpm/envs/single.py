"""``MPMEnv``: one episode of a task as a ``gymnasium.Env`` (what ``gymnasium.utils.env_checker.check_env`` checks).

The same :class:`torchmpm.envs.episodes.EpisodeBatch` as the vector environment,
with one environment: a vector environment seeded ``s`` runs, in environment
``i``, exactly the episode of an ``MPMEnv`` seeded ``s + i`` (bitwise on the
CPU: the kernels' results do not depend on the batch composition).
"""
from __future__ import annotations

from typing import Any, Dict, Optional, Tuple, Union

import gymnasium
import numpy as np
import torch

from ..viz.frames2d import render_frame_2d
from .episodes import EpisodeBatch, action_tensor, given_goals, numpy_observation
from .specs import LATEST_VERSION, TaskSpec, spec_for

__all__ = ["MPMEnv", "WalkerEnv", "FingerEnv", "PusherEnv"]


class MPMEnv(gymnasium.Env):
    """One episode of ``spec``.

    Args:
        spec: the task and version (a :class:`torchmpm.envs.TaskSpec`, e.g. ``torchmpm.envs.WALKER``).
        render_mode: None or ``"rgb_array"`` (``render()`` returns ``uint8 [H, W, 3]``).
        device, dtype, substeps, max_episode_steps: as :class:`torchmpm.envs.MPMVectorEnv`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, spec: TaskSpec, *, render_mode: Optional[str] = None,
                 device: Optional[Union[str, torch.device]] = None, dtype: torch.dtype = torch.float32,
                 substeps: Optional[int] = None, max_episode_steps: Optional[int] = None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.episodes = EpisodeBatch(spec, 1, device=device, dtype=dtype, substeps=substeps,
                                     max_episode_steps=max_episode_steps)
        self.spec_task = spec
        low, high = self.episodes.observation_bounds()
        self.observation_space = gymnasium.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (self.episodes.n_actuators,), dtype=np.float32)
        self._done = True

    @property
    def sim(self):
        """The :class:`torchmpm.Simulator` (batch 1)."""
        return self.episodes.sim

    def reset(self, *, seed: Optional[int] = None,
              options: Optional[Dict[str, Any]] = None) -> Tuple[np.ndarray, Dict[str, Any]]:
        """Start an episode; ``options={"goal": [dim]}`` fixes the goal (tasks with goals)."""
        super().reset(seed=seed)
        goals = given_goals(self.spec_task, (options or {}).get("goal"), 1, self.sim.dim)
        if self.spec_task.goal_box is not None and goals is None:
            goals = self.spec_task.sample_goal(self.np_random).reshape(1, -1)
        self.episodes.reset(np.ones(1, dtype=bool), goals)
        self._done = False
        return numpy_observation(self.episodes.observation()[0]), {}

    def step(self, action: np.ndarray) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
        """Hold ``action`` ``[n_actuators]`` in ``[-1, 1]`` for the task's substeps (no gradients).

        Returns:
            ``(observation [obs_dim] float32, reward, terminated, truncated, info)``;
            a truncated step's ``info["truncation_reason"]`` says why: ``"time limit: ..."``,
            or (v1) ``"unstable: ..."`` / ``"left the domain: ..."`` where the state could
            not go on.
        """
        with torch.no_grad():
            obs, reward, terminated, truncated, info = self.step_torch(action_tensor(action, self.sim.positions.device))
        return numpy_observation(obs), float(reward), bool(terminated), bool(truncated), info

    def step_torch(self, action: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, bool, bool, Dict[str, Any]]:
        """:meth:`step` on tensors: ``action`` ``[n_actuators]`` -> ``(obs [obs_dim], reward [], terminated,
        truncated, info)``, observation and reward in the autograd graph (see :meth:`detach`)."""
        if self._done:
            raise RuntimeError("the episode has ended (or not started): call reset() before step()")
        if not isinstance(action, torch.Tensor) or action.dim() != 1:
            raise ValueError(f"action must be a tensor of shape [{self.episodes.n_actuators}], got "
                             f"{list(action.shape) if isinstance(action, torch.Tensor) else type(action).__name__}")
        obs, reward, terminated, truncated, reasons = self.episodes.step(action.unsqueeze(0))
        self._done = bool(terminated[0] or truncated[0])
        info = {} if reasons[0] is None else {"truncation_reason": reasons[0]}
        return obs[0], reward[0], bool(terminated[0]), bool(truncated[0]), info

    def detach(self) -> None:
        """Cut the state from the autograd graph (start a new differentiable horizon)."""
        self.episodes.detach()

    def render(self) -> Optional[np.ndarray]:
        """``uint8 [H, W, 3]`` of the current state (``render_mode="rgb_array"``), else None."""
        if self.render_mode != "rgb_array":
            return None
        sim = self.sim
        state = self.episodes.state
        bodies = None if sim.bodies is None else (sim.bodies, state.bodies.map(lambda t: t.detach().cpu()))
        return render_frame_2d(state.x[0].detach().cpu(), groups=sim.group.cpu(),
                               domain=self.spec_task.render_domain, resolution=(240, 320),
                               floor=sim.bound * sim.dx, bodies=bodies)


class WalkerEnv(MPMEnv):
    """The DiffTaichi walker (:data:`torchmpm.envs.specs.WALKER_V1`): reward = progress to the right.

    ``version``: 1 (default, ``torchmpm/Walker-v1``) or 0 (the old, unguarded dynamics
    of ``torchmpm/Walker-v0``, which raise mid-episode under random actions).
    """

    def __init__(self, *, version: int = LATEST_VERSION, **kwargs) -> None:
        super().__init__(spec_for("walker", version), **kwargs)


class FingerEnv(MPMEnv):
    """The soft finger (:data:`torchmpm.envs.specs.FINGER_V1`): reward = minus the head's distance to its goal.

    ``version``: 1 (default, ``torchmpm/Finger-v1``) or 0 (the old, unguarded dynamics
    of ``torchmpm/Finger-v0``).
    """

    def __init__(self, *, version: int = LATEST_VERSION, **kwargs) -> None:
        super().__init__(spec_for("finger", version), **kwargs)


class PusherEnv(MPMEnv):
    """The walker pushing a free rigid box (:data:`torchmpm.envs.specs.PUSHER_V1`): reward = the box's progress to
    the right plus a tenth of the walker's; the observation ends with the box's pose and velocity.

    ``version``: 1 (default, ``torchmpm/Pusher-v1``).
    """

    def __init__(self, *, version: int = LATEST_VERSION, **kwargs) -> None:
        super().__init__(spec_for("pusher", version), **kwargs)
