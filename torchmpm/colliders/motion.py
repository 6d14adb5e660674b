"""How colliders move over a rollout: static, scripted (a pose per step from a function), or a
learnable trajectory (an ``nn.Module`` whose parameters are the per-step velocities).

A schedule answers ``at(t)``: the colliders of step ``t`` (a list of
:class:`~torchmpm.colliders.Collider`), each with the pose and velocity that step
uses. ``Simulator(colliders=...)`` takes any of them (:func:`as_schedule`).
"""
from __future__ import annotations

from typing import Callable, List, Optional, Sequence, Union

import torch
from torch import nn

from .base import Collider, as_collider_list
from .rotations import axis_angle_to_matrix, rotation_2d

__all__ = ["StaticColliders", "ScriptedColliders", "LearnableTrajectory", "ColliderGroup", "as_schedule"]


class StaticColliders:
    """The same colliders at every step."""

    def __init__(self, colliders: Union[Collider, Sequence[Collider]]):
        self.colliders = as_collider_list(colliders)

    def prepare(self, t0: int, steps: int) -> None:
        pass

    def at(self, t: int) -> List[Collider]:
        return self.colliders


class ScriptedColliders:
    """Colliders given by ``fn(t)`` (a Collider or a list of them) for step ``t``.

    The function sets both pose and velocity; to keep them consistent, derive the
    velocity from the motion (e.g. ``Collider.with_pose(position=p(t), velocity=p'(t))``).
    """

    def __init__(self, fn: Callable[[int], Union[Collider, Sequence[Collider]]]):
        if not callable(fn):
            raise TypeError(f"ScriptedColliders needs a function of the step, got {type(fn).__name__}")
        self.fn = fn

    def prepare(self, t0: int, steps: int) -> None:
        pass

    def at(self, t: int) -> List[Collider]:
        out = self.fn(t)
        try:
            return as_collider_list(out)
        except TypeError as exc:
            raise TypeError(f"the collider script returned {type(out).__name__} for step {t}; "
                            f"expected a Collider or a list of them") from exc


class LearnableTrajectory(nn.Module):
    """A learnable rigid trajectory of one collider over ``steps`` steps of length ``dt``.

    Parameters: ``velocity`` ``[steps, dim]`` and ``angular_velocity`` ``[steps]`` (2D) or
    ``[steps, 3]`` (3D), the collider's velocity during each step. The pose is their
    integral from the collider's initial pose, exactly as :meth:`Collider.advanced`
    moves it: ``t_{k+1} = t_k + dt u_k``, ``Q_{k+1} = rot(dt w_k) Q_k``; so the pose and
    the velocity a step uses are consistent and both carry gradients to the parameters.

    Args:
        collider: the shape and the pose at step 0 (its own velocity is the initial guess
            of every step's velocity unless ``velocity`` / ``angular_velocity`` are given).
        steps, dt: length of the trajectory.
        velocity, angular_velocity: optional initial values ``[steps, ...]``.
        rotate: False keeps the orientation fixed (no angular velocity parameter).
        dtype: of the parameters and poses: the simulation's (default: torch's default dtype).
    """

    def __init__(self, collider: Collider, steps: int, dt: float, *, velocity: Optional[torch.Tensor] = None,
                 angular_velocity: Optional[torch.Tensor] = None, rotate: bool = True,
                 dtype: Optional[torch.dtype] = None):
        super().__init__()
        if not isinstance(collider, Collider):
            raise TypeError(f"LearnableTrajectory needs a Collider, got {type(collider).__name__}")
        if collider.batch is not None:
            raise ValueError("LearnableTrajectory takes a collider with an unbatched pose")
        if not (isinstance(steps, int) and steps >= 1):
            raise ValueError(f"steps must be an int >= 1, got {steps!r}")
        if not (isinstance(dt, (int, float)) and dt > 0):
            raise ValueError(f"dt must be > 0, got {dt!r}")
        self.collider, self.steps, self.dt = collider, steps, float(dt)
        d = collider.dim
        dt_ = dtype or torch.get_default_dtype()
        self.rotate = bool(rotate and collider.uses_rotation)
        self.register_buffer("t0", collider.t.detach().to(dt_).clone())
        self.register_buffer("Q0", collider.Q.detach().to(dt_).clone())
        u = collider.u.detach().expand(steps, d) if velocity is None else velocity
        self.velocity = nn.Parameter(torch.as_tensor(u).to(dt_).reshape(steps, d).clone())
        w_tail = () if d == 2 else (3,)
        if self.rotate:
            w = collider.w.detach().expand(steps, *w_tail) if angular_velocity is None else angular_velocity
            self.angular_velocity = nn.Parameter(torch.as_tensor(w).to(dt_).reshape(steps, *w_tail).clone())
        else:
            self.register_buffer("angular_velocity", torch.zeros(steps, *w_tail, dtype=dt_))
        self._poses = None  # (parameter versions, poses) from prepare()

    def poses(self):
        """``(t [steps, dim], Q [steps, dim, dim])``: the pose at the start of each step."""
        u, w = self.velocity, self.angular_velocity
        before = torch.cumsum(u, 0) - u  # sum of the velocities of the previous steps
        t = self.t0 + self.dt * before
        if not self.rotate:
            return t, self.Q0.expand(self.steps, -1, -1)
        if self.collider.dim == 2:
            angle = self.dt * (torch.cumsum(w, 0) - w)
            return t, rotation_2d(angle) @ self.Q0
        Qs = [self.Q0]
        for k in range(self.steps - 1):
            Qs.append(axis_angle_to_matrix(self.dt * w[k]) @ Qs[-1])
        return t, torch.stack(Qs)

    def _versions(self):
        return (self.velocity._version, self.angular_velocity._version)

    def prepare(self, t0: int, steps: int) -> None:
        """Computes the poses once for a rollout of ``steps`` steps from ``t0`` (before it, outside any
        checkpointed segment); later ``at`` calls use them until the parameters change."""
        if t0 < 0 or t0 + steps > self.steps:
            raise ValueError(f"the rollout covers steps [{t0}, {t0 + steps}) but the trajectory has {self.steps}")
        self._poses = (self._versions(), self.poses())

    def at(self, t: int) -> List[Collider]:
        if not 0 <= t < self.steps:
            raise ValueError(f"step {t} is outside the trajectory's {self.steps} steps")
        fresh = self._poses is not None and self._poses[0] == self._versions()
        pos, Q = self._poses[1] if fresh else self.poses()
        kw = dict(position=pos[t], velocity=self.velocity[t])
        if self.collider.uses_rotation:
            kw["rotation"] = Q[t]
        if self.rotate:
            kw["angular_velocity"] = self.angular_velocity[t]
        return [self.collider.with_pose(**kw, check_values=False)]  # rotations by construction

    def forward(self, t: int) -> List[Collider]:
        return self.at(t)


class ColliderGroup(nn.Module):
    """Several schedules at once (e.g. two learnable fingers and a static floor), in order."""

    def __init__(self, *schedules):
        super().__init__()
        self.schedules = [as_schedule(s) for s in schedules]
        self.modules_ = nn.ModuleList([s for s in self.schedules if isinstance(s, nn.Module)])

    def prepare(self, t0: int, steps: int) -> None:
        for s in self.schedules:
            s.prepare(t0, steps)

    def at(self, t: int) -> List[Collider]:
        return [c for s in self.schedules for c in s.at(t)]


def as_schedule(colliders):
    """``None``; a Collider or a list of them (static); a function of the step (scripted); or an
    object with ``at(t)`` / ``prepare(t0, steps)`` (e.g. :class:`LearnableTrajectory`), as is."""
    if colliders is None:
        return None
    if hasattr(colliders, "at") and hasattr(colliders, "prepare"):
        return colliders
    if isinstance(colliders, (Collider, list, tuple)):
        return StaticColliders(colliders)
    if callable(colliders):
        return ScriptedColliders(colliders)
    raise TypeError(f"colliders must be a Collider, a list of them, a function of the step or a schedule "
                    f"(LearnableTrajectory, ...), got {type(colliders).__name__}")
