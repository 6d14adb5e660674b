"""The per-particle and grid pieces of one MLS-MPM step in plain PyTorch: the reference of
``csrc/include/torchmpm/step_math.h`` (docs/physics.md steps 3, 4, 5 and 7).

:func:`affine_momentum` (step 3), :func:`p2g` (step 4), :func:`grid_update` (step 5) and
:func:`g2p` (step 7), each over a batch ``[B, N]`` of particles and their
:class:`~torchmpm.reference.stencil.Stencil`; the grid is flat, ``[B * n_nodes]``
(row-major per batch element). :func:`torchmpm.reference.mpm_step` composes them with
the stress, the colliders, the walls and the return map.
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import torch

from .stencil import Stencil
from .viscosity import viscous_kirchhoff


def affine_momentum(P: torch.Tensor, F: torch.Tensor, C: torch.Tensor, mass: torch.Tensor, volume: torch.Tensor,
                    dx: float, dt: float, eta: Optional[torch.Tensor] = None) -> torch.Tensor:
    """``G_p = -4 inv_dx^2 dt V_p (P_p F_p^T + tau_v) + m_p C_p`` (step 3; the kernels' ``affine_momentum``
    and ``add_viscous_momentum``).

    Args:
        P: ``[B, N, d, d]`` first Piola-Kirchhoff stresses (actuation included).
        F, C: ``[B, N, d, d]`` deformation gradients and affine velocities (the step's inputs).
        mass, volume: ``[B, N]``.
        dx, dt: cell size and time step.
        eta: ``[B, N]`` Kelvin-Voigt viscosities, or None (no viscous stress ``tau_v``,
            :func:`torchmpm.reference.viscosity.viscous_kirchhoff`).
    Returns:
        ``[B, N, d, d]``.
    """
    inv_dx = 1.0 / dx
    kirchhoff = P @ F.mT
    if eta is not None:
        kirchhoff = kirchhoff + viscous_kirchhoff(eta, F, C)
    return (-4.0 * inv_dx * inv_dx * dt) * volume[..., None, None] * kirchhoff + mass[..., None, None] * C


def p2g(s: Stencil, mass: torch.Tensor, v: torch.Tensor, G: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    """Scatter mass and momentum to the grid (step 4): ``m_i = sum_p N_ip m_p``,
    ``p_i = sum_p N_ip (m_p v_p + G_p (x_i - x_p))``.

    Args:
        s: the particles' stencil; mass: ``[B, N]``; v: ``[B, N, d]``; G: ``[B, N, d, d]`` (:func:`affine_momentum`).
    Returns:
        ``(grid_m [B * n_nodes], grid_p [B * n_nodes, d])``.
    """
    B, _, dim = v.shape
    mv = mass.unsqueeze(-1) * v
    mom = s.weight.unsqueeze(-1) * (mv.unsqueeze(2) + (G.unsqueeze(2) @ s.dpos.unsqueeze(-1)).squeeze(-1))
    grid_m = torch.zeros(B * s.n_nodes, dtype=v.dtype, device=v.device).index_add(
        0, s.index.reshape(-1), (s.weight * mass.unsqueeze(-1)).reshape(-1))
    grid_p = torch.zeros(B * s.n_nodes, dim, dtype=v.dtype, device=v.device).index_add(
        0, s.index.reshape(-1), mom.reshape(-1, dim))
    return grid_m, grid_p


def grid_update(grid_m: torch.Tensor, grid_p: torch.Tensor, dt: float,
                gravity: Sequence[float]) -> Tuple[torch.Tensor, torch.Tensor]:
    """Node velocities ``v_i = p_i / m_i + dt g`` where ``m_i > 0``, 0 elsewhere (step 5).

    Args:
        grid_m: ``[M]`` node masses; grid_p: ``[M, d]`` node momenta; dt: the time step;
        gravity: ``d`` floats.
    Returns:
        ``(grid_v [M, d], has_mass [M] bool)``.
    """
    g = torch.tensor(gravity, dtype=grid_p.dtype, device=grid_p.device)
    has_mass = grid_m > 0
    safe_m = torch.where(has_mass, grid_m, torch.ones_like(grid_m))
    grid_v = torch.where(has_mass.unsqueeze(-1), grid_p / safe_m.unsqueeze(-1) + dt * g, torch.zeros_like(grid_p))
    return grid_v, has_mass


def g2p(s: Stencil, grid_v: torch.Tensor, x: torch.Tensor, F: torch.Tensor, dx: float,
        dt: float) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Gather the particles' new state from the grid (step 7): ``v' = sum_i N_ip v_i``,
    ``C' = 4 inv_dx^2 sum_i N_ip v_i (x_i - x_p)^T``, ``F* = (I + dt C') F``, ``x' = x + dt v'``.

    Args:
        s: the particles' stencil; grid_v: ``[B * n_nodes, d]`` node velocities after the
            colliders and walls; x: ``[B, N, d]``; F: ``[B, N, d, d]``; dx, dt: cell size and time step.
    Returns:
        ``(x', v', C', F*)``: ``[B, N, d]``, ``[B, N, d]``, ``[B, N, d, d]``, ``[B, N, d, d]``;
        ``F*`` is the trial gradient, before the return map.
    """
    dim = x.shape[-1]
    inv_dx = 1.0 / dx
    vi = grid_v[s.index]  # [B,N,K,dim]
    v_new = (s.weight.unsqueeze(-1) * vi).sum(2)
    C_new = (4.0 * inv_dx * inv_dx) * (s.weight[..., None, None] * (vi.unsqueeze(-1) @ s.dpos.unsqueeze(-2))).sum(2)
    eye = torch.eye(dim, dtype=x.dtype, device=x.device)
    F_trial = (eye + dt * C_new) @ F
    x_new = x + dt * v_new
    return x_new, v_new, C_new, F_trial
