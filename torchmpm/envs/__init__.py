"""gymnasium environments over batched torchmpm simulations: the walker, the finger, the walker pushing a box.

The gymnasium adapters need the optional dependency gymnasium (``pip install gymnasium``,
or the ``rl`` extra: ``pip install -e ".[rl]"``); the rest of this package does not.

- :class:`MPMVectorEnv` (:class:`WalkerVectorEnv`, :class:`FingerVectorEnv`): a
  ``gymnasium.vector.VectorEnv`` whose ``num_envs`` environments are one batched
  :class:`torchmpm.Simulator` rollout; next-step autoreset; ``step_torch`` for
  differentiable short-horizon RL.
- :class:`MPMEnv` (:class:`WalkerEnv`, :class:`FingerEnv`): one environment, a
  ``gymnasium.Env`` (passes ``gymnasium.utils.env_checker.check_env``).
- :class:`EpisodeBatch`: the episodes as tensors, under both (gymnasium-free).
- Registered ids (:mod:`torchmpm.envs.registration`, on ``import torchmpm`` where
  gymnasium is installed): ``torchmpm/Walker-v1``, ``torchmpm/Finger-v1`` and
  ``torchmpm/Pusher-v1``, and the
  old dynamics ``torchmpm/Walker-v0`` and ``torchmpm/Finger-v0``, for
  ``gymnasium.make`` and ``gymnasium.make_vec``.

The tasks (:mod:`torchmpm.envs.specs`): walker, reward = progress to the right
per step (64 steps per episode, 16 ms simulated per step); finger, reward =
minus the head's distance to a goal drawn per episode (40 steps per episode,
2.5 ms per step); pusher, the walker with a free rigid box in front of it, reward = the
box's progress to the right plus a tenth of the walker's (as the walker's episode), the
observation with the box's pose and velocity. Actions are activations in ``[-1, 1]``; observations are each
actuator group's centre of mass and mean velocity (then the goal).

v1 never raises mid-episode for an action inside the action space: a state that
needs it runs a step as more, smaller time steps, and one that would still leave
the stable range or the grid ends the episode with ``truncated=True`` and
``info["truncation_reason"]`` (:mod:`torchmpm.envs.stepping`). v0 is the old,
unguarded dynamics: random actions make it raise ValueError mid-episode.
"""
from importlib import import_module
from typing import Any

from .episodes import EpisodeBatch
from .specs import (FINGER, FINGER_V0, FINGER_V1, PUSHER, PUSHER_V1, SPECS, WALKER, WALKER_V0, WALKER_V1, TaskSpec,
                    spec_for)
from .stepping import StepGuard

# The gymnasium adapters, imported on first use (they import gymnasium): name -> module.
_ADAPTERS = {"MPMEnv": "single", "WalkerEnv": "single", "FingerEnv": "single", "PusherEnv": "single",
             "MPMVectorEnv": "vector", "WalkerVectorEnv": "vector", "FingerVectorEnv": "vector",
             "PusherVectorEnv": "vector"}

__all__ = ["EpisodeBatch", "TaskSpec", "StepGuard", "WALKER", "FINGER", "PUSHER", "WALKER_V0", "WALKER_V1",
           "FINGER_V0", "FINGER_V1", "PUSHER_V1", "SPECS", "spec_for", *_ADAPTERS]


def __getattr__(name: str) -> Any:
    module = _ADAPTERS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    try:
        import gymnasium  # noqa: F401
    except ImportError as exc:
        raise ImportError(f"torchmpm.envs.{name} needs gymnasium: pip install gymnasium (or the extra: "
                          "pip install -e '.[rl]')") from exc
    return getattr(import_module(f".{module}", __name__), name)
