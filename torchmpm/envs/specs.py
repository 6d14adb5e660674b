"""What an environment is, per task and version: the scene, the control rate, the episode, the goals, the reward.

gymnasium-free: :class:`torchmpm.envs.episodes.EpisodeBatch` and the gymnasium
adapters read these. The scenes and scores themselves live in
:mod:`torchmpm.tasks` (shared with the examples).

Versions (the gymnasium ids ``torchmpm/Walker-v0`` ... are :attr:`TaskSpec.env_id`):

- v0, the examples' time steps (walker dt = 1e-3, finger dt = 2.5e-4), unguarded:
  an action inside the action space can drive the scene past the stability
  criterion or off the grid, and the step then raises ValueError mid-episode
  (random actions do so within about 15 walker steps). Its dynamics are kept
  unchanged for results obtained on it; like v1, a truncation by the time limit
  says so in ``info["truncation_reason"]``.
- v1, a time step that carries the actuation the action space allows, guarded by
  :func:`torchmpm.envs.stepping.advance`: a state that needs it runs each step as
  more, smaller steps; one that would still leave the stable range or the grid
  ends the episode (``truncated``, with the reason in ``info["truncation_reason"]``).
  Same scene, actuation strength, simulated time per action and episode length
  as v0.

Why the v1 time steps: the fastest particle speed an action sequence reaches does
not shrink with the time step (it is the motion, not a numerical artefact), so
the step must carry it. Measured: the largest particle speed over one episode of
2 environments (every simulation step), per policy, with the CFL number
(wave speed + particle speed) dt / dx, the stability criterion's cells per step
(limit 1):

==========  =======  ==============  ==============  =======================
scene       dt       uniform random  random signs    square waves (worst)
==========  =======  ==============  ==============  =======================
walker v0   1e-3     5.55 (1.41)     left the grid   left the grid (5 of 8)
walker v1   4e-4     4.64 (0.52)     7.32 (0.66)     7.83 (0.68)
finger v0   2.5e-4   25.8 (1.00)     left the grid   36.9 (1.18)
finger v1   1.25e-4  25.1 (0.49)     39.3 (0.61)     32.5 (0.55)
==========  =======  ==============  ==============  =======================

Walker: wave speed sqrt((lam + 2 mu) / rho) = 5.48, dx = 1/128, 40 steps of
0.4 ms per action. Finger: wave speed 36.7, dx = 1/64, 20 steps of 0.125 ms per
action. Random signs: each activation -1 or +1 at random per action; square
waves: all activations, or alternate ones, switching sign every 1 to 4 actions.
Random signs at smaller time steps reach the same speeds (4 environments: walker
8.5 at dt = 2.5e-4, finger 41.8 at dt = 6.25e-5). stable-baselines3's PPO
(default settings, 6,144 steps; speeds read after each action) drives Walker-v1
to 9.05 (CFL 0.74) and Finger-v1 to 39.2 (CFL 0.61), neither subdivided nor
truncated but by the time limit.

``max_subdivisions = 8`` lets a step run down to dt / 8, that is up to a particle
speed of about 150 (walker) or 960 (finger), some 20 times the fastest measured
motion: a state beyond that is a blow-up, and its episode ends.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, Optional, Tuple

import numpy as np
import torch

from .. import tasks
from ..simulator import Simulator, State
from .stepping import StepGuard

Domain = Tuple[Tuple[float, float], Tuple[float, float]]

__all__ = ["TaskSpec", "WALKER_V0", "FINGER_V0", "WALKER_V1", "FINGER_V1", "PUSHER_V1", "WALKER", "FINGER",
           "PUSHER", "SPECS",
           "LATEST_VERSION", "spec_for"]


@dataclass(frozen=True)
class TaskSpec:
    """One task as an environment.

    Attributes:
        name: ``"walker"``, ``"finger"`` or ``"pusher"``.
        version: the environment version (the ``-v<version>`` of :attr:`env_id`).
        make_simulator: ``(device, dtype) -> Simulator``.
        substeps: simulation steps per environment step (the action is held).
        max_episode_steps: environment steps until an episode is truncated.
        goal_box: ``(lo [dim], hi [dim])`` the goals lie in, or None (no goal):
            the observation ends with the goal.
        sample_goal: ``rng -> [dim]`` float64 goal drawn with a numpy Generator (with ``goal_box``).
        reward: ``(sim, before, after, goal [B, dim] or None) -> [B]``, differentiable.
        render_domain: world rectangle of the rendered frame.
        guard: how a step stays stable (:class:`torchmpm.envs.stepping.StepGuard`), or
            None: one unchecked rollout per step, which raises if the state leaves the
            stable range or the grid (v0).
    """

    name: str
    version: int
    make_simulator: Callable[[Optional[torch.device], torch.dtype], Simulator]
    substeps: int
    max_episode_steps: int
    goal_box: Optional[Tuple[Tuple[float, ...], Tuple[float, ...]]]
    sample_goal: Optional[Callable[[np.random.Generator], np.ndarray]]
    reward: Callable[[Simulator, State, State, Optional[torch.Tensor]], torch.Tensor]
    render_domain: Domain
    guard: Optional[StepGuard]

    @property
    def env_id(self) -> str:
        """The gymnasium id, e.g. ``"torchmpm/Walker-v1"``."""
        return f"torchmpm/{self.name.capitalize()}-v{self.version}"


def _walker_reward(sim: Simulator, before: State, after: State, goal: Optional[torch.Tensor]) -> torch.Tensor:
    return tasks.walker_progress(before, after)


def _finger_goal(rng: np.random.Generator) -> np.ndarray:
    return tasks.finger_goals(1, rng, dtype=torch.float64)[0].numpy()


def _finger_reward(sim: Simulator, before: State, after: State, goal: Optional[torch.Tensor]) -> torch.Tensor:
    return -tasks.finger_distance(sim, after, goal)


def _pusher_reward(sim: Simulator, before: State, after: State, goal: Optional[torch.Tensor]) -> torch.Tensor:
    return tasks.pusher_reward(before, after)


def _pusher_v1_scene(device: Optional[torch.device], dtype: torch.dtype) -> Simulator:
    return tasks.pusher_simulator(dt=4e-4, device=device, dtype=dtype)


def _walker_v0_scene(device: Optional[torch.device], dtype: torch.dtype) -> Simulator:
    return tasks.walker_simulator(device=device, dtype=dtype)


def _walker_v1_scene(device: Optional[torch.device], dtype: torch.dtype) -> Simulator:
    return tasks.walker_simulator(dt=4e-4, device=device, dtype=dtype)


def _finger_v0_scene(device: Optional[torch.device], dtype: torch.dtype) -> Simulator:
    return tasks.finger_simulator(device=device, dtype=dtype)


def _finger_v1_scene(device: Optional[torch.device], dtype: torch.dtype) -> Simulator:
    return tasks.finger_simulator(dt=1.25e-4, device=device, dtype=dtype)


# What both versions of a task share; the episode is the examples' rollout, in actions of v0's length.
_WALKER_TASK = dict(name="walker", max_episode_steps=tasks.WALKER_STEPS // 16, goal_box=None, sample_goal=None,
                    reward=_walker_reward, render_domain=((0.0, 1.0), (0.0, 0.32)))
_FINGER_TASK = dict(name="finger", max_episode_steps=tasks.FINGER_STEPS // 10,
                    goal_box=(tasks.FINGER_GOAL_LO, tasks.FINGER_GOAL_HI), sample_goal=_finger_goal,
                    reward=_finger_reward, render_domain=((0.2, 0.8), (0.05, 0.65)))

#: The DiffTaichi walker as DiffTaichi steps it: reward = progress to the right per
#: environment step (an episode's return is the distance walked); 16 steps of 1 ms
#: per action, 64 actions = the example's 1,024 simulation steps. Unguarded: random
#: actions make it raise mid-episode (see the module docstring).
WALKER_V0 = TaskSpec(version=0, make_simulator=_walker_v0_scene, substeps=16, guard=None, **_WALKER_TASK)
#: The walker at dt = 0.4 ms: 40 steps per action (16 ms, as v0), 64 actions (1.024 s), guarded.
WALKER_V1 = TaskSpec(version=1, make_simulator=_walker_v1_scene, substeps=40,
                     guard=StepGuard(check_every=20, max_subdivisions=8), **_WALKER_TASK)
#: The soft finger at the example's dt = 0.25 ms: reward = minus the head's distance
#: to the goal after each environment step; a new goal per episode; 10 steps per
#: action, 40 actions = the example's 400 simulation steps. Unguarded (see the module docstring).
FINGER_V0 = TaskSpec(version=0, make_simulator=_finger_v0_scene, substeps=10, guard=None, **_FINGER_TASK)
#: The finger at dt = 0.125 ms: 20 steps per action (2.5 ms, as v0), 40 actions (0.1 s), guarded.
FINGER_V1 = TaskSpec(version=1, make_simulator=_finger_v1_scene, substeps=20,
                     guard=StepGuard(check_every=10, max_subdivisions=8), **_FINGER_TASK)

#: The walker pushing a free rigid box (:func:`torchmpm.tasks.pusher_simulator`), as Walker-v1 steps it
#: (dt = 0.4 ms, 40 steps per action, 64 actions, guarded): reward = the box's progress to the right per
#: environment step plus a tenth of the walker's; the observation adds the box's pose and velocity.
PUSHER_V1 = TaskSpec(name="pusher", version=1, make_simulator=_pusher_v1_scene, substeps=40,
                     guard=StepGuard(check_every=20, max_subdivisions=8), max_episode_steps=tasks.WALKER_STEPS // 16,
                     goal_box=None, sample_goal=None, reward=_pusher_reward, render_domain=((0.0, 1.0), (0.0, 0.32)))

#: Every environment by its gymnasium id.
SPECS: Dict[str, TaskSpec] = {s.env_id: s for s in (WALKER_V0, WALKER_V1, FINGER_V0, FINGER_V1, PUSHER_V1)}
#: The version the environment classes build by default.
LATEST_VERSION = 1
#: The latest walker and finger.
WALKER = WALKER_V1
FINGER = FINGER_V1
PUSHER = PUSHER_V1


def spec_for(name: str, version: int) -> TaskSpec:
    """The :class:`TaskSpec` of task ``name`` (``"walker"``, ``"finger"``, ``"pusher"``) at ``version``; ValueError
    if none."""
    env_id = f"torchmpm/{name.capitalize()}-v{version}"
    if isinstance(version, bool) or env_id not in SPECS:
        known = sorted(s.version for s in SPECS.values() if s.name == name)
        raise ValueError(f"no {name} environment of version {version!r}; versions: {known}")
    return SPECS[env_id]
