"""A free body's update in plain PyTorch: the reference of the ``body_velocity_update`` and
``body_pose_update`` ops (``csrc/include/torchmpm/rigid_body.h``) and their formulas where the ops
do not run.

docs/physics.md, "Free rigid bodies": semi-implicit Euler, the velocities from the grid's impulse
and gravity, the contact cull, then (after the contact impulses) the pose from the new velocities.
"""
from __future__ import annotations

from typing import Optional, Tuple

import torch

from ..colliders.rotations import rodrigues, rotation_2d


def world_angular_momentum(Q: torch.Tensor, I_b: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``Q I_b Q^T w`` ``[B, nb, 3]``: the world angular momentum of 3D bodies of body-frame inertia ``I_b``
    ``[nb, 3, 3]``, rotation ``Q`` ``[B, nb, 3, 3]`` and angular velocity ``w`` ``[B, nb, 3]``; with
    ``I_b^-1`` for ``I_b`` and a momentum for ``w``, the angular velocity."""
    return (Q @ I_b @ Q.transpose(-1, -2) @ w.unsqueeze(-1)).squeeze(-1)


def body_velocity_update(Q: torch.Tensor, u: torch.Tensor, w: torch.Tensor, J: torch.Tensor, L: torch.Tensor,
                         mass: torch.Tensor, inertia: torch.Tensor, inv_inertia: torch.Tensor,
                         dt_gravity: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(u*, h*, w*)``: ``u* = u + J / M + dt g``, ``h* = I w + L`` and ``w* = I^-1 h*`` (3D with a full
    inertia: ``h* = Q I_b Q^T w + L``, ``w* = Q I_b^-1 Q^T h*``).

    Args:
        Q: ``[B, nb, dim, dim]``; u: ``[B, nb, dim]``; w: ``[B, nb, 1 or 3]`` the state's velocities.
        J: ``[B, nb, dim]``, L: ``[B, nb, 1 or 3]`` the grid's impulse and angular impulse.
        mass: ``[nb]``; inertia, inv_inertia: ``[nb, 1]`` (2D, or 3D isotropic) or ``[nb, 3, 3]``.
        dt_gravity: ``[dim]``, ``dt g``.
    """
    u_new = u + J / mass.view(1, -1, 1) + dt_gravity
    if inertia.dim() == 2:
        h = inertia * w + L
        return u_new, h, h * inv_inertia
    h = world_angular_momentum(Q, inertia, w) + L
    return u_new, h, world_angular_momentum(Q, inv_inertia, h)


def contact_cull(t: torch.Tensor, u: torch.Tensor, w: torch.Tensor, radius: torch.Tensor, normals: torch.Tensor,
                 offsets: torch.Tensor, plane_speed: Optional[torch.Tensor], slop: float, dt: float) -> torch.Tensor:
    """``keep [nb, P (+ nb when nb > 1)]`` bool: whether each body may touch each plane, then each body,
    within the step somewhere in the batch.

    A body's bounding ball of radius ``r`` grown by its motion within the step and the slop,
    ``R = r + slop + dt (|u| + |w| r)``, may touch the plane ``(x - o) . n >= 0`` moving at speed
    ``s`` when ``t . n - o . n - R - dt s <= 0``, and another body when ``|t_a - t_b| - R_a - R_b <= 0``.

    Args:
        t: ``[B, nb, dim]`` positions at the step's start; u, w: the velocities after the grid's impulse.
        radius: ``[nb]``; normals: ``[P, dim]``; offsets: ``[1 or B, P]`` (``o . n``);
        plane_speed: ``[B, nb, P]`` or None (every plane at rest).
    """
    B, nb, _ = t.shape
    with torch.no_grad():
        ball = torch.add(radius + slop, torch.addcmul(u.norm(dim=-1), w.norm(dim=-1), radius), alpha=dt)
        parts = []
        if normals.numel():
            gap = t @ normals.T - offsets.unsqueeze(1) - ball.unsqueeze(-1)  # [B, nb, P]
            if plane_speed is not None:
                gap = gap - dt * plane_speed
            parts.append(gap)
        if nb > 1:
            dist = (t.unsqueeze(2) - t.unsqueeze(1)).norm(dim=-1)  # [B, nb, nb]
            parts.append(dist - ball.unsqueeze(2) - ball.unsqueeze(1))
        if not parts:
            return torch.zeros(nb, 0, dtype=torch.bool, device=t.device)
        return (torch.cat(parts, -1) <= 0).any(0)


def body_pose_update(t: torch.Tensor, Q: torch.Tensor, u: torch.Tensor, h: torch.Tensor,
                     inv_inertia: torch.Tensor, dt: float) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(t', Q', w')``: ``t' = t + dt u``, ``Q' = rot(dt w*) Q`` and the new angular velocity.

    Args:
        t, u: ``[B, nb, dim]`` positions and the new linear velocities.
        Q: ``[B, nb, dim, dim]`` rotations.
        h: ``[B, nb, 1 or 3]`` the new world angular momenta.
        inv_inertia: the body-frame inverse inertias: ``[nb, 1]`` in 2D and for 3D bodies of isotropic
            inertia (then ``w' = w* = inv_inertia h``), else ``[nb, 3, 3]`` (``w* = Q I_b^-1 Q^T h``,
            ``w' = Q' I_b^-1 Q'^T h``).
        dt: the time step.
    Returns:
        ``t'`` ``[B, nb, dim]``, ``Q'`` ``[B, nb, dim, dim]``, ``w'`` ``[B, nb, 1 or 3]``.
    """
    t_new = t + dt * u
    if t.shape[-1] == 2:
        w = h * inv_inertia
        return t_new, rotation_2d(dt * w[..., 0]).to(Q.dtype) @ Q, w
    if inv_inertia.dim() == 2:
        w = h * inv_inertia
        return t_new, rodrigues(dt * w) @ Q, w
    Q_new = rodrigues(dt * world_angular_momentum(Q, inv_inertia, h)) @ Q  # w* = Q I_b^-1 Q^T h
    return t_new, Q_new, world_angular_momentum(Q_new, inv_inertia, h)
