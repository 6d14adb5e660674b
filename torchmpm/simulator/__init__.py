"""The differentiable simulator: a scene, a body's particles and a controller loop.

- :mod:`.simulator`: :class:`Simulator`, the ``nn.Module`` that composes the parts below.
- :mod:`.scene`: :class:`Grid` and :class:`Walls`, the grouped scene values.
- :mod:`.state`: :class:`State` (``x, v, C, F``) and :class:`RolloutResult`.
- :mod:`.quantities`: :class:`ParticleQuantities`, the stored per-particle quantities
  (log-parametrised, bounded) that :meth:`Simulator.make_parameter` makes trainable.
- :mod:`.rollout`: :func:`.rollout.rollout`, the controller loop with recording and
  gradient checkpointing, for any step function.

Shared with :class:`torchmpm.robot.Robot`: :mod:`torchmpm.physics` (Lamé parameters,
rest state, the stability check), :mod:`torchmpm.actuation` (the actuation basis)
and :mod:`torchmpm.domain` (the valid particle box).
"""
from ..actuation import uniaxial_actuation
from .quantities import ParticleQuantities
from .rollout import Controller
from .scene import Grid, Walls
from .simulator import Simulator, StepFn, default_step_fn
from .state import RolloutResult, State

__all__ = ["Simulator", "Grid", "Walls", "State", "RolloutResult", "ParticleQuantities", "StepFn", "Controller",
           "default_step_fn", "uniaxial_actuation"]
