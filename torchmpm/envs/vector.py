"""``MPMVectorEnv``: a ``gymnasium.vector.VectorEnv`` whose ``num_envs`` environments are one batched rollout.

gymnasium's vector conventions: ``single_observation_space`` /
``single_action_space`` (float32 Boxes, actions in ``[-1, 1]``), batched
``observation_space`` / ``action_space``, ``reset(seed=, options=)`` and
``step(actions)`` returning ``(obs [B, obs_dim], rewards [B], terminations [B],
truncations [B], infos)`` as numpy, and next-step autoreset
(``metadata["autoreset_mode"] = AutoresetMode.NEXT_STEP``): the step after an
environment's episode ended ignores its action, restarts it and returns its
first observation with reward 0.

For short-horizon differentiable RL, :meth:`MPMVectorEnv.step_torch` takes the
actions as a tensor and returns tensors in the autograd graph (same episode
logic); :meth:`MPMVectorEnv.detach` starts a new horizon.
"""
from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import gymnasium
import numpy as np
import torch
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .episodes import EpisodeBatch, action_tensor, as_seeds, given_goals, numpy_observation
from .specs import LATEST_VERSION, TaskSpec, spec_for

__all__ = ["MPMVectorEnv", "WalkerVectorEnv", "FingerVectorEnv", "PusherVectorEnv", "truncation_info"]


class MPMVectorEnv(VectorEnv):
    """``num_envs`` episodes of ``spec``, simulated as one batch.

    Args:
        spec: the task and version (a :class:`torchmpm.envs.TaskSpec`, e.g. ``torchmpm.envs.WALKER``).
        num_envs: ``B``.
        device, dtype: of the simulation (default cpu, float32).
        substeps, max_episode_steps: override the task's.
    Attributes:
        episodes: the :class:`EpisodeBatch` (``episodes.sim`` is the Simulator).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, spec: TaskSpec, num_envs: int, *, device: Optional[Union[str, torch.device]] = None,
                 dtype: torch.dtype = torch.float32, substeps: Optional[int] = None,
                 max_episode_steps: Optional[int] = None) -> None:
        self.episodes = EpisodeBatch(spec, num_envs, device=device, dtype=dtype, substeps=substeps,
                                     max_episode_steps=max_episode_steps)
        self.spec_task = spec
        self.num_envs = num_envs
        low, high = self.episodes.observation_bounds()
        self.single_observation_space = gymnasium.spaces.Box(low, high, dtype=np.float32)
        self.single_action_space = gymnasium.spaces.Box(-1.0, 1.0, (self.episodes.n_actuators,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._rngs = [seeding.np_random()[0] for _ in range(num_envs)]
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._started = False

    @property
    def sim(self):
        """The batched :class:`torchmpm.Simulator`."""
        return self.episodes.sim

    def reset(self, *, seed: Union[None, int, Sequence[int]] = None,
              options: Optional[Dict[str, Any]] = None) -> Tuple[np.ndarray, Dict[str, Any]]:
        """Restart every environment.

        Args:
            seed: an int (environment ``i`` is seeded ``seed + i``), one int per environment, or None.
            options: ``{"goal": [B, dim] or [dim]}`` fixes the goals (tasks with goals);
                otherwise each environment draws its goal with its own generator.
        Returns:
            ``(observations [B, obs_dim] float32, {})``.
        """
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            super().reset(seed=int(seed))
        for i, s in enumerate(as_seeds(seed, self.num_envs)):
            if s is not None:
                self._rngs[i] = seeding.np_random(s)[0]
        goal = given_goals(self.spec_task, (options or {}).get("goal"), self.num_envs, self.sim.dim)
        self._restart(np.ones(self.num_envs, dtype=bool), goal)
        self._autoreset[:] = False
        self._started = True
        return numpy_observation(self.episodes.observation()), {}

    def _restart(self, envs: np.ndarray, goals: Optional[np.ndarray] = None) -> None:
        # Environments without a given goal draw theirs, each with its own generator.
        if self.spec_task.goal_box is not None and goals is None:
            goals = np.zeros((self.num_envs, self.sim.dim))
            for i in np.flatnonzero(envs):
                goals[i] = self.spec_task.sample_goal(self._rngs[i])
        self.episodes.reset(envs, goals)

    def step_torch(self, actions: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, np.ndarray, np.ndarray,
                                                          Dict[str, Any]]:
        """:meth:`step` on tensors, differentiable.

        Args:
            actions: ``[B, n_actuators]`` in ``[-1, 1]``, any float dtype, e.g. a policy's output.
        Returns:
            ``(observations [B, obs_dim], rewards [B], terminations [B], truncations [B], infos)``:
            observations and rewards are tensors (simulation dtype) in the autograd
            graph of ``actions``, of earlier steps since the last :meth:`detach` or
            reset, and of the simulator's parameters; environments restarted by the
            autoreset contribute constants (reward 0). ``infos``: gymnasium's vector
            form, ``{"truncation_reason": [B] object array, "_truncation_reason": [B] bool}``
            where an environment was truncated (``"unstable: ..."``, ``"left the
            domain: ..."``, ``"time limit: ..."``), else ``{}``.
        """
        if not self._started:
            raise RuntimeError("call reset() before step()")
        restart = self._autoreset
        # A guarded task does not simulate the environments it restarts (their action is ignored anyway).
        active = None if self.spec_task.guard is None else ~restart
        obs, reward, terminated, truncated, reasons = self.episodes.step(actions, active)
        if restart.any():
            self._restart(restart)
            obs = self.episodes.observation()
            keep = torch.from_numpy(~restart).to(reward.device)
            reward = torch.where(keep, reward, torch.zeros_like(reward))
            terminated, truncated = terminated & ~restart, truncated & ~restart
        self._autoreset = terminated | truncated
        return obs, reward, terminated, truncated, truncation_info(truncated, reasons)

    def step(self, actions: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Dict[str, Any]]:
        """One environment step of every environment (no gradients).

        Args:
            actions: ``[B, n_actuators]`` in ``[-1, 1]``.
        Returns:
            ``(observations [B, obs_dim] float32, rewards [B] float64, terminations [B],
            truncations [B], infos)`` (``infos`` as :meth:`step_torch`'s), next-step autoreset.
        """
        with torch.no_grad():
            obs, reward, terminated, truncated, info = self.step_torch(action_tensor(actions, self.sim.positions.device))
        return (numpy_observation(obs), reward.detach().cpu().numpy().astype(np.float64), terminated.copy(),
                truncated.copy(), info)

    def detach(self) -> None:
        """Cut the environments' state from the autograd graph (start a new differentiable horizon)."""
        self.episodes.detach()


def truncation_info(truncated: np.ndarray, reasons: List[Optional[str]]) -> Dict[str, np.ndarray]:
    """gymnasium's vector ``infos`` for ``truncated`` ``[B]``: each truncated environment's reason, with its mask."""
    if not truncated.any():
        return {}
    values = np.array([r if t else None for r, t in zip(reasons, truncated)], dtype=object)
    return {"truncation_reason": values, "_truncation_reason": truncated.copy()}


class WalkerVectorEnv(MPMVectorEnv):
    """The DiffTaichi walker (:data:`torchmpm.envs.specs.WALKER_V1`): reward = progress to the right.

    ``version``: 1 (default, ``torchmpm/Walker-v1``) or 0 (the old, unguarded dynamics
    of ``torchmpm/Walker-v0``, which raise mid-episode under random actions).
    """

    def __init__(self, num_envs: int = 1, *, version: int = LATEST_VERSION, **kwargs) -> None:
        super().__init__(spec_for("walker", version), num_envs, **kwargs)


class FingerVectorEnv(MPMVectorEnv):
    """The soft finger (:data:`torchmpm.envs.specs.FINGER_V1`): reward = minus the head's distance to its goal.

    ``version``: 1 (default, ``torchmpm/Finger-v1``) or 0 (the old, unguarded dynamics
    of ``torchmpm/Finger-v0``).
    """

    def __init__(self, num_envs: int = 1, *, version: int = LATEST_VERSION, **kwargs) -> None:
        super().__init__(spec_for("finger", version), num_envs, **kwargs)


class PusherVectorEnv(MPMVectorEnv):
    """The walker pushing a free rigid box (:data:`torchmpm.envs.specs.PUSHER_V1`): reward = the box's progress to
    the right plus a tenth of the walker's; the observation ends with the box's pose and velocity.

    ``version``: 1 (default, ``torchmpm/Pusher-v1``).
    """

    def __init__(self, num_envs: int = 1, *, version: int = LATEST_VERSION, **kwargs) -> None:
        super().__init__(spec_for("pusher", version), num_envs, **kwargs)
