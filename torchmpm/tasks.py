"""The walker and finger tasks of the examples, as scenes and per-environment scores.

One home for what "the walker task" and "the finger task" are, so the
examples, the batch benchmark and the reinforcement-learning environments
(:mod:`torchmpm.envs`) simulate the same scenes and score them the same way:

- walker: DiffTaichi's ``diffmpm.py`` (:func:`walker_simulator`); its score is
  the progress to the right, the change of the particles' mean ``x``
  (:func:`walker_progress`).
- pusher: the walker with a free rigid box in front of it (:func:`pusher_simulator`); its
  score is the box's progress to the right, plus a tenth of the walker's
  (:func:`pusher_reward`: the walker's share rewards walking up to the box before it moves).
- finger: the ChainQueen paper's soft finger bending towards a goal
  (:func:`finger_simulator`); its score is the distance from the head's
  centre to the goal (:func:`finger_distance`), goals drawn uniformly from
  the reachable box ``FINGER_GOAL_LO .. FINGER_GOAL_HI``
  (:func:`finger_goals`).

Every score is per batch element, ``[B]``, and differentiable.
"""
from __future__ import annotations

from typing import Optional, Union

import numpy as np
import torch

from .robot import finger2d, walker2d
from .simulator import Grid, Simulator, State, Walls

__all__ = ["WALKER_STEPS", "walker_simulator", "walker_progress", "PUSHER_BOX_HALF", "PUSHER_BOX_MASS",
           "PUSHER_WALKER_WEIGHT", "pusher_simulator", "pusher_progress", "pusher_reward", "FINGER_STEPS", "FINGER_GOAL_LO",
           "FINGER_GOAL_HI", "finger_simulator", "finger_head", "finger_goals", "finger_distance"]

Device = Optional[Union[str, torch.device]]

#: DiffTaichi's rollout length for the walker (1,024 steps of dt = 1e-3).
WALKER_STEPS = 1024
#: The finger example's rollout length (400 steps of dt = 2.5e-4, 0.1 s).
FINGER_STEPS = 400
#: Corners of the box the finger's goals are drawn from (its head rests at (0.5, 0.425)).
FINGER_GOAL_LO = (0.35, 0.33)
FINGER_GOAL_HI = (0.65, 0.44)


def walker_simulator(grid_res: int = 128, *, dt: float = 1e-3, device: Device = None,
                     dtype: torch.dtype = torch.float32, **kwargs) -> Simulator:
    """DiffTaichi's diffmpm walker scene (the README's training snippet at ``grid_res = 128``).

    Grid ``grid_res^2`` with ``dx = 1 / grid_res``, ``dt`` (DiffTaichi's 1e-3 by default), the
    :func:`torchmpm.robot.walker2d` robot sampled at ``dx`` (2,976 particles at
    128), fixed corotated with mu = lambda = 10, particle mass and volume 1,
    strength 4, gravity 3.8 down, sticky walls 3 cells thick. Coarser grids
    (e.g. 32, for tests) lift the robot so its feet stay above the floor wall.
    ``kwargs`` go to :meth:`Simulator.from_robot` (e.g. ``parameters``, ``cfl_limit``).

    Returns:
        A :class:`Simulator` with 4 actuators (the legs).
    """
    robot, dx, bound = _walker_robot(grid_res)
    return Simulator.from_robot(robot, grid=Grid(dx, grid_res), walls=Walls(bound=bound, friction=float("inf")),
                                dt=dt, gravity=-3.8, material="fixed_corotated", mu=10.0, lam=10.0, mass=1.0,
                                volume=1.0, strength=4.0, dtype=dtype, device=device, **kwargs)


def _walker_robot(grid_res: int):
    # The walker robot of walker_simulator, its dx and its wall thickness in cells.
    if not isinstance(grid_res, int) or grid_res < 16:
        raise ValueError(f"grid_res must be an int >= 16, got {grid_res!r}")
    dx, bound = 1.0 / grid_res, 3
    lift = max(0.03, (bound + 0.5) * dx)  # 0.03 at 128, DiffTaichi's offset
    return walker2d(dx=dx, offset=(0.1, lift)), dx, bound


#: Half extent of the pusher task's box (a square of side 0.06).
PUSHER_BOX_HALF = 0.03
#: Its mass: about half the walker's 2,976 particles of mass 1 at grid 128.
PUSHER_BOX_MASS = 1500.0
#: The walker's share of the pusher reward.
PUSHER_WALKER_WEIGHT = 0.1


def pusher_simulator(grid_res: int = 128, *, dt: float = 1e-3, device: Device = None,
                     dtype: torch.dtype = torch.float32, **kwargs) -> Simulator:
    """The walker scene of :func:`walker_simulator` with a free rigid box to push (examples/walker_pushes_box.py).

    The box (:mod:`torchmpm.bodies`): half extent ``PUSHER_BOX_HALF``, mass ``PUSHER_BOX_MASS``,
    friction 0.5 against the grid and 0.2 against the floor, resting on the floor two cells in
    front of the walker. It moves only by the grid's impulses and its contact with the floor and walls.
    ``kwargs`` go to :meth:`Simulator.from_robot`.

    Returns:
        A :class:`Simulator` with 4 actuators and one free body (``sim.bodies``).
    """
    from .bodies import RigidBodies, RigidBody
    from .colliders import Box

    robot, dx, bound = _walker_robot(grid_res)
    front = float(torch.as_tensor(robot.positions)[:, 0].max())
    h = PUSHER_BOX_HALF
    box = Box([h, h], position=[front + h + 2 * dx, bound * dx + h], friction=0.5)
    bodies = RigidBodies([RigidBody(box, mass=PUSHER_BOX_MASS, contact_friction=0.2, name="box")])
    return Simulator.from_robot(robot, grid=Grid(dx, grid_res), walls=Walls(bound=bound, friction=float("inf")),
                                dt=dt, gravity=-3.8, material="fixed_corotated", mu=10.0, lam=10.0, mass=1.0,
                                volume=1.0, strength=4.0, dtype=dtype, device=device, bodies=bodies, **kwargs)


def pusher_progress(before: State, after: State) -> torch.Tensor:
    """The box's progress to the right: its centre's ``x`` in ``after`` minus in ``before``, ``[B]``."""
    return after.bodies.t[:, 0, 0] - before.bodies.t[:, 0, 0]


def pusher_reward(before: State, after: State) -> torch.Tensor:
    """``pusher_progress + PUSHER_WALKER_WEIGHT * walker_progress``, ``[B]``: the box's progress, and a
    tenth of the walker's, which rewards walking up to the box before it moves."""
    return pusher_progress(before, after) + PUSHER_WALKER_WEIGHT * walker_progress(before, after)


def walker_progress(before: State, after: State) -> torch.Tensor:
    """Progress to the right: mean ``x`` of all particles in ``after`` minus in ``before``, ``[B]``."""
    return after.x[..., 0].mean(1) - before.x[..., 0].mean(1)


def finger_simulator(*, dt: float = 2.5e-4, device: Device = None, dtype: torch.dtype = torch.float32,
                     **kwargs) -> Simulator:
    """The soft finger scene: :func:`torchmpm.robot.finger2d` with its base pinned.

    Grid 64^2, dx = 1/64, ``dt`` (the example's 2.5e-4 by default), gravity 9.8 down, sticky walls, actuation
    strength 200 (Neo-Hookean, E = 1000, nu = 0.3, density 1 from the robot).
    ``kwargs`` go to :meth:`Simulator.from_robot`.

    Returns:
        A :class:`Simulator` with 2 actuators (the left and right columns).
    """
    return Simulator.from_robot(finger2d(), grid=Grid(1 / 64, 64), walls=Walls(friction=float("inf")), dt=dt,
                                gravity=-9.8, strength=200.0, dtype=dtype, device=device, **kwargs)


def finger_head(sim: Simulator) -> torch.Tensor:
    """``[N]`` bool: the finger's head, the passive particles that are not pinned."""
    return (sim.group < 0) & ~sim.fixed


def finger_goals(n: int, generator: Union[torch.Generator, np.random.Generator], *,
                 dtype: torch.dtype = torch.float32, device: Device = None) -> torch.Tensor:
    """``[n, 2]`` goals drawn uniformly from the box ``FINGER_GOAL_LO .. FINGER_GOAL_HI``.

    ``generator``: a ``torch.Generator`` (the examples) or a numpy ``Generator``
    (the gymnasium environments' ``np_random``).
    """
    # Drawn in torch's default dtype, as examples/finger2d.py does, so a seed gives its goals.
    lo, hi = torch.tensor(FINGER_GOAL_LO), torch.tensor(FINGER_GOAL_HI)
    if isinstance(generator, np.random.Generator):
        u = torch.from_numpy(generator.random((n, 2))).to(lo.dtype)
    else:
        u = torch.rand(n, 2, generator=generator)
    return (lo + (hi - lo) * u).to(dtype=dtype, device=device)


def finger_distance(sim: Simulator, state: State, goal: torch.Tensor) -> torch.Tensor:
    """Distance from the head's centre (unweighted mean position) to ``goal`` ``[B, 2]``: ``[B]``."""
    tip = state.x[:, finger_head(sim)].mean(1)
    return (tip - goal).norm(dim=-1)
