"""Observations for closed-loop controllers.

The ChainQueen paper feeds its controller the target and, for every actuator
group, the group's centre of mass and mean velocity. :func:`group_observation`
builds exactly that vector from a particle state, differentiably, so that a
loss can be back-propagated through the controller's inputs as well as through
the physics.

Layout of the observation (``obs_dim = 2 * dim * n_groups + (dim if target)``)::

    [com_0 (dim), vel_0 (dim), com_1, vel_1, ..., com_{G-1}, vel_{G-1}, target (dim)]

A scene with free rigid bodies adds each body's pose and velocity before the target
(:func:`body_observation`, ``body_observation_dim(dim)`` numbers per body)::

    [groups..., t_0 (dim), axes_0 (2 or 6), u_0 (dim), w_0 (1 or 3), t_1, ..., target]
"""
from __future__ import annotations

from typing import Optional

import torch

__all__ = ["group_observation", "observation_dim", "group_weights", "body_observation", "body_observation_dim",
           "body_observation_bounds"]


def observation_dim(dim: int, n_groups: int, with_target: bool) -> int:
    """Length of the vector :func:`group_observation` returns."""
    return 2 * dim * n_groups + (dim if with_target else 0)


def group_weights(group: torch.Tensor, n_groups: int, mass: Optional[torch.Tensor] = None,
                  dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Averaging weights ``[N, n_groups]``: column ``g`` sums to 1 over the particles of group ``g``.

    Args:
        group: ``[N]`` long, group index per particle, ``-1`` for passive particles.
        n_groups: number of groups ``G``; every group needs at least one particle.
        mass: optional ``[N]`` masses; when given the average is mass-weighted
            (a true centre of mass), otherwise every particle counts the same.
    Returns:
        ``[N, G]`` weights, differentiable in ``mass``.
    """
    if group.dim() != 1:
        raise ValueError(f"group must have shape [N], got {list(group.shape)}")
    if group.dtype not in (torch.int64, torch.int32):
        raise TypeError(f"group must be an integer tensor, got {group.dtype}")
    if n_groups < 0:
        raise ValueError(f"n_groups must be >= 0, got {n_groups}")
    if group.numel() and (int(group.max()) >= n_groups or int(group.min()) < -1):
        raise ValueError(f"group indices must lie in [-1, {n_groups - 1}] (n_groups={n_groups}), "
                         f"got range [{int(group.min())}, {int(group.max())}]")
    ids = torch.arange(n_groups, device=group.device)
    onehot = (group.long().unsqueeze(1) == ids).to(dtype if mass is None else mass.dtype)  # [N, G]
    if mass is not None:
        onehot = onehot * mass.unsqueeze(1)
    total = onehot.sum(0)
    if n_groups and bool((total <= 0).any()):
        empty = torch.nonzero(total <= 0).flatten().tolist()
        raise ValueError(f"actuator group(s) {empty} have no particles (or zero mass); "
                         "their centre of mass is undefined")
    return onehot / total


def group_observation(x: torch.Tensor, v: torch.Tensor, group: torch.Tensor, n_groups: int,
                      target: Optional[torch.Tensor] = None, *, mass: Optional[torch.Tensor] = None,
                      weights: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Centre of mass and mean velocity of each actuator group, then the target.

    Args:
        x: ``[B, N, dim]`` particle positions.
        v: ``[B, N, dim]`` particle velocities.
        group: ``[N]`` long group index per particle (``-1`` passive, ignored).
        n_groups: number of groups ``G``.
        target: ``[B, dim]`` or ``[dim]`` target position, or None for no target.
        mass: optional ``[N]`` particle masses for a mass-weighted centre of mass.
        weights: optional precomputed :func:`group_weights` ``[N, G]`` (then
            ``group``/``mass`` are only used for shape checks); lets a rollout
            build the averaging matrix once instead of every step.
    Returns:
        ``[B, obs_dim]`` with ``obs_dim = 2 * dim * G + (dim if target is not None else 0)``,
        laid out ``[com_0, vel_0, ..., com_{G-1}, vel_{G-1}, target]``.
        Differentiable in ``x``, ``v``, ``target`` and ``mass``.
    """
    if x.dim() != 3:
        raise ValueError(f"x must have shape [B, N, dim], got {list(x.shape)}")
    B, N, dim = x.shape
    if tuple(v.shape) != (B, N, dim):
        raise ValueError(f"v must have shape [{B}, {N}, {dim}] like x, got {list(v.shape)}")
    if group.shape != (N,):
        raise ValueError(f"group must have shape [{N}] (one entry per particle), got {list(group.shape)}")
    if weights is None:
        weights = group_weights(group, n_groups, mass, dtype=x.dtype)
    elif tuple(weights.shape) != (N, n_groups):
        raise ValueError(f"weights must have shape [{N}, {n_groups}], got {list(weights.shape)}")
    weights = weights.to(x.dtype)
    com = torch.einsum("bnd,ng->bgd", x, weights)
    vel = torch.einsum("bnd,ng->bgd", v, weights)
    obs = torch.cat((com, vel), dim=-1).reshape(B, 2 * dim * n_groups)
    if target is not None:
        if target.dim() == 1:
            target = target.unsqueeze(0).expand(B, -1)
        if tuple(target.shape) != (B, dim):
            raise ValueError(f"target must have shape [{B}, {dim}] or [{dim}], got {list(target.shape)}")
        obs = torch.cat((obs, target.to(x.dtype)), dim=-1)
    return obs


def body_observation_dim(dim: int) -> int:
    """Numbers per free body in :func:`body_observation`: 7 in 2D, 15 in 3D."""
    return 7 if dim == 2 else 15


def body_observation(t: torch.Tensor, Q: torch.Tensor, u: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Each free body's pose and velocity as controller input, ``[B, nb * body_observation_dim(dim)]``.

    Per body: its centre of mass ``t`` (dim), its orientation as the first column of ``Q``
    (2D: ``(cos, sin)`` of its angle) or its first two columns (3D, 6 numbers: continuous,
    unlike an angle or a rotation vector), its velocity ``u`` (dim) and angular velocity
    ``w`` (1 or 3).

    Args:
        t, u: ``[B, nb, dim]``; Q: ``[B, nb, dim, dim]``; w: ``[B, nb, 1 or 3]`` (a
            :class:`torchmpm.bodies.BodyState`'s fields).
    Returns:
        ``[B, nb * (7 or 15)]``, differentiable in the state.
    """
    B, nb, dim = t.shape
    axes = Q[..., :, :1] if dim == 2 else Q[..., :, :2]  # columns: the body's axes in world coordinates
    return torch.cat((t, axes.transpose(-1, -2).reshape(B, nb, -1), u, w), -1).reshape(B, -1)


def body_observation_bounds(dim: int, n_bodies: int, extent) -> tuple:
    """``(low, high)`` lists of :func:`body_observation`'s entries: centres inside ``[0, extent]`` per axis,
    orientation entries in ``[-1, 1]``, velocities unbounded."""
    inf = float("inf")
    n_axes = 2 if dim == 2 else 6
    lo = ([0.0] * dim + [-1.0] * n_axes + [-inf] * dim + [-inf] * (1 if dim == 2 else 3)) * n_bodies
    hi = (list(extent) + [1.0] * n_axes + [inf] * dim + [inf] * (1 if dim == 2 else 3)) * n_bodies
    return lo, hi
