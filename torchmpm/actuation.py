"""The actuation model (docs/physics.md "Actuation"): activations to material-space stress ``S_p``.

One home for the per-kind basis matrices, shared by :class:`torchmpm.robot.Robot`
(per-group activations) and :class:`torchmpm.Simulator` (a per-particle basis):

- ``"uniaxial"``: one channel, ``S = s a d d^T`` with ``d`` the unit fibre;
- ``"three_axis"``: ``dim`` channels, ``S = s diag(a_0, ..., a_{dim-1})``;
- ``"pneumatic"``: one channel, ``S = s a I``.

The step adds ``F S`` to the elastic stress, so ``a > 0`` acts like tension and
the material contracts (a fibre shortens, a pneumatic chamber shrinks):
inflating a pneumatic chamber is a negative activation.

The per-particle form: particle ``p`` has ``m`` slots, each a channel index
``channel[p, k]`` (``-1`` unused) and a matrix ``basis[p, k]``;
``S_p = s sum_k a[channel[p, k]] basis[p, k]``. Any linear model fits it.

This module is the model only: the stress of the per-particle form is
:func:`torchmpm.reference.actuation.actuation_stress` (ATen operations, the
reference) and :func:`torchmpm.ops.actuation_op.actuation_stress` (the compiled
CPU op where it applies, else the reference), which import this layer, never
the reverse.
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import torch

__all__ = ["KINDS", "n_channels", "fiber_basis", "kind_basis", "uniaxial_actuation", "particle_actuation",
           "pad_channels", "particle_activation", "check_activation", "probe_actuation"]

KINDS = ("uniaxial", "three_axis", "pneumatic")
"""Actuator kinds: ``S = s a d d^T``, ``S = s diag(a_x, a_y[, a_z])``, ``S = s a I``."""


def n_channels(kind: str, dim: int) -> int:
    """Activation channels of one actuator of ``kind``: ``dim`` for three_axis, else 1."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    return dim if kind == "three_axis" else 1


def fiber_basis(fibers: torch.Tensor) -> torch.Tensor:
    """Uniaxial basis ``d d^T`` of each fibre, ``d = fiber / |fiber|``.

    Args:
        fibers: ``[G, dim]`` fibre directions (any non-zero length).
    Returns:
        ``[G, dim, dim]``.
    """
    norm = fibers.norm(dim=-1, keepdim=True)
    if bool((norm <= 0).any()) or not bool(torch.isfinite(norm).all()):
        raise ValueError(f"every fibre direction must be finite and non-zero, got {fibers.tolist()}")
    d = fibers / norm
    return d.unsqueeze(-1) * d.unsqueeze(-2)


def kind_basis(kind: str, fiber: Sequence[float], dim: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """The basis matrices of one actuator's channels.

    Args:
        kind: one of :data:`KINDS`. fiber: ``dim`` numbers (used by uniaxial only).
    Returns:
        ``[n_channels(kind, dim), dim, dim]``: ``d d^T``; ``e_k e_k^T`` for each axis ``k``; ``I``.
    """
    n_channels(kind, dim)
    if kind == "uniaxial":
        return fiber_basis(torch.as_tensor(fiber, dtype=dtype).reshape(1, dim))
    eye = torch.eye(dim, dtype=dtype)
    if kind == "pneumatic":
        return eye.unsqueeze(0)
    return torch.diag_embed(eye)  # three_axis: e_k e_k^T


def uniaxial_actuation(group: torch.Tensor, fibers: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, int]:
    """Per-particle basis for uniaxial fibre groups (one activation channel per group).

    Args:
        group: ``[N]`` long, actuator group per particle (``-1`` passive).
        fibers: ``[G, dim]`` fibre direction per group (normalised here), or ``[dim]``
            for one direction shared by all groups.
    Returns:
        ``(channel [N, 1] long, basis [N, 1, dim, dim], n_actuators=G)``: particle ``p``
        gets stress ``strength * a[channel[p, 0]] * d d^T``; passive particles point at
        channel ``-1`` with a zero basis.
    """
    if group.dim() != 1:
        raise ValueError(f"group must have shape [N], got {list(group.shape)}")
    G = int(group.max()) + 1 if group.numel() else 0
    if fibers.dim() == 1:
        fibers = fibers.unsqueeze(0).expand(max(G, 1), -1)
    if fibers.dim() != 2 or fibers.shape[0] < G:
        raise ValueError(f"fibers must have shape [n_groups={G}, dim] or [dim], got {list(fibers.shape)}")
    dd = fiber_basis(fibers)  # [G, dim, dim]
    active = group >= 0
    idx = group.clamp(min=0)
    basis = torch.where(active[:, None, None], dd[idx], torch.zeros_like(dd[idx])).unsqueeze(1)
    channel = torch.where(active, group, torch.full_like(group, -1)).unsqueeze(1).long()
    return channel, basis, fibers.shape[0]


def particle_actuation(n_particles: int, dim: int, group: torch.Tensor, *, fibers=None, basis=None, channel=None,
                       n_actuators: Optional[int] = None, dtype: torch.dtype = torch.float64,
                       device=None) -> Tuple[torch.Tensor, torch.Tensor, int]:
    """The per-particle model from one of the ways :class:`torchmpm.Simulator` takes it.

    Args:
        n_particles, dim: ``N`` and the dimension.
        group: ``[N]`` long actuator group per particle (``-1`` passive).
        fibers: ``[G, dim]`` or ``[dim]``: uniaxial groups (see :func:`uniaxial_actuation`); or
        basis, channel, n_actuators: the general form ``[N, m, dim, dim]``, ``[N, m]``; or
            neither: no actuation (``n_actuators`` channels that do nothing, default 0).
    Returns:
        ``(channel [N, m] long with -1 for unused slots, basis [N, m, dim, dim], n_actuators)``.
    """
    N = n_particles
    if fibers is not None and basis is not None:
        raise ValueError("give either fibers or actuation_basis/actuation_channel, not both")
    if fibers is not None:
        ch, b, n_act = uniaxial_actuation(group, torch.as_tensor(fibers, dtype=dtype, device=device))
        if n_actuators is not None and n_actuators != n_act:
            raise ValueError(f"n_actuators={n_actuators} but fibers define {n_act} uniaxial channels")
        return ch, b, n_act
    if basis is not None:
        if channel is None or n_actuators is None:
            raise ValueError("actuation_basis needs actuation_channel [N, m] and n_actuators")
        b = torch.as_tensor(basis, dtype=dtype, device=device)
        ch = torch.as_tensor(channel, device=device).long()
        if b.dim() != 4 or b.shape[0] != N or b.shape[2:] != (dim, dim):
            raise ValueError(f"actuation_basis must have shape [{N}, m, {dim}, {dim}], got {list(b.shape)}")
        if tuple(ch.shape) != tuple(b.shape[:2]):
            raise ValueError(f"actuation_channel must have shape {list(b.shape[:2])} like actuation_basis, "
                             f"got {list(ch.shape)}")
        if ch.numel() and (int(ch.max()) >= n_actuators or int(ch.min()) < -1):
            raise ValueError(f"actuation_channel entries must lie in [-1, {n_actuators - 1}]")
        return ch, b, int(n_actuators)
    return (torch.full((N, 1), -1, dtype=torch.long, device=device),
            torch.zeros(N, 1, dim, dim, dtype=dtype, device=device), int(n_actuators or 0))


def pad_channels(channel: torch.Tensor, n_actuators: int) -> torch.Tensor:
    """``channel`` with unused slots (``-1``) pointing at an extra always-zero column ``n_actuators``.

    The gathers of :func:`torchmpm.reference.actuation.actuation_stress` then need no masking.
    """
    return torch.where(channel < 0, torch.full_like(channel, n_actuators), channel)


def particle_activation(activation: torch.Tensor, channel: torch.Tensor, n_actuators: int) -> torch.Tensor:
    """Per-particle scalar activation: the mean over its used slots, 0 for a passive particle (for rendering).

    Args:
        activation: ``[B, n_actuators]`` or ``[n_actuators]``.
        channel: ``[N, m]`` padded by :func:`pad_channels`.
    Returns:
        ``[B, N]`` (``[N]`` for a 1-d ``activation``).
    """
    squeeze = activation.dim() == 1
    a = activation.unsqueeze(0) if squeeze else activation
    a_pad = torch.cat((a, a.new_zeros(a.shape[0], 1)), dim=1)
    used = (channel < n_actuators).to(a.dtype)  # [N, m]
    out = (a_pad[:, channel] * used).sum(-1) / used.sum(-1).clamp(min=1)
    return out[0] if squeeze else out


def check_activation(a: object, batch_size: int, n_actuators: int, who: object) -> None:
    """Raise unless ``a`` is a floating tensor ``[batch_size, n_actuators]`` (``batch_size < 0``: any batch).

    ``who`` names the source in the message: a string, or the controller object.
    """
    name = who if isinstance(who, str) else f"controller {type(who).__name__}"
    expected = f"[{batch_size}, {n_actuators}] (batch, n_actuators)"
    if not isinstance(a, torch.Tensor):
        raise TypeError(f"{name} must return a tensor of shape {expected}, got {type(a).__name__}")
    if a.dim() != 2 or (batch_size >= 0 and a.shape[0] != batch_size) or a.shape[1] != n_actuators:
        raise ValueError(f"{name} output has shape {list(a.shape)}, expected {expected}")
    if not a.is_floating_point():
        raise TypeError(f"{name} output must be floating point, got {a.dtype}")


def probe_actuation(robot, dtype: torch.dtype = torch.float64) -> Tuple[torch.Tensor, torch.Tensor, int]:
    """The per-particle model of any robot whose ``actuation_stress(a, strength)`` is linear.

    Probes ``robot.actuation_stress`` with each unit activation (one channel at a
    time, so memory stays ``O(N)``), then checks the result on a random activation
    and strength: a non-linear model raises ValueError.

    Returns:
        ``(channel [N, m] long with -1 unused, basis [N, m, dim, dim], n_actuators)``.
    """
    n_act = int(robot.n_actuators)
    N, dim = robot.positions.shape
    if n_act == 0:
        return torch.full((N, 1), -1, dtype=torch.long), torch.zeros(N, 1, dim, dim, dtype=dtype), 0
    stresses, masks = [], []
    for c in range(n_act):
        a = torch.zeros(1, n_act, dtype=dtype)
        a[0, c] = 1.0
        s = torch.as_tensor(robot.actuation_stress(a, 1.0)).to(dtype).detach()
        if tuple(s.shape) != (1, N, dim, dim):
            raise ValueError(f"robot.actuation_stress returned shape {list(s.shape)}, expected [1, {N}, {dim}, {dim}]")
        stresses.append(s[0])
        masks.append(s[0].abs().amax((-1, -2)) > 0)
    mask = torch.stack(masks)  # [n_act, N]
    m = max(int(mask.sum(0).max()), 1)
    slot = torch.cumsum(mask.long(), 0) - 1
    channel = torch.full((N, m), -1, dtype=torch.long)
    basis = torch.zeros(N, m, dim, dim, dtype=dtype)
    for c in range(n_act):
        idx = torch.nonzero(mask[c]).flatten()
        channel[idx, slot[c, idx]] = c
        basis[idx, slot[c, idx]] = stresses[c][idx]
    # Linear means S(a, s) = s sum_c a_c S(e_c, 1): the probes themselves, so this layer needs no stress op.
    gen = torch.Generator().manual_seed(0)
    a = torch.rand(2, n_act, generator=gen, dtype=dtype) * 2 - 1
    want = torch.as_tensor(robot.actuation_stress(a, 2.5)).to(dtype).detach()
    got = 2.5 * torch.einsum("bc,cnij->bnij", a, torch.stack(stresses))
    if not torch.allclose(got, want, rtol=1e-9, atol=1e-12 * float(want.abs().max()) + 1e-300):
        raise ValueError("robot.actuation_stress is not linear in (activation, strength); "
                         "the simulator cannot represent it with a per-particle basis")
    return channel, basis, n_act
