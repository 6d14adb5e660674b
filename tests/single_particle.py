"""A one-particle scene whose step has closed-form outcomes, for the unit tests.

With a single particle the grid holds only its own momentum, so (docs/physics.md
steps 4-7, N the stencil weights, which sum to 1 with sum N dpos = 0 and
sum N dpos dpos^T = dx^2 / 4 I):

- away from the walls, v' = v + dt g and C' = G / m = C - 4 inv_dx^2 dt (V / m) P F^T;
  with the constants below (V = m, dt = dx^2 / 4) that is C' = C - P F^T;
- a particle whose whole stencil lies in a wall layer gets v' = the projected v.

At a node position (``fx = 1`` on every axis) the weights 1/8, 3/4, 1/8 are
exact in binary, so sums of dyadic velocities come out exactly.
"""
from __future__ import annotations

from typing import Optional, Sequence

import torch

import torchmpm

DX = 1.0 / 16
GRID = 16
DT = DX * DX / 4  # 4 inv_dx^2 dt = 1
MID = 8.0  # a node far from every wall, in cells
STEPS = {"kernel": torchmpm.mpm_step, "reference": torchmpm.reference.mpm_step}


def position(cells: Sequence[float]) -> torch.Tensor:
    """``[dim]`` float64 position at ``cells`` (in grid cells, so ``x / dx = cells``)."""
    return torch.tensor([c * DX for c in cells], dtype=torch.float64)


def step_one(step, x: torch.Tensor, v: Optional[torch.Tensor] = None, C: Optional[torch.Tensor] = None,
             F: Optional[torch.Tensor] = None, *, mu=3.0, lam=2.0, mass=1.0, volume=1.0,
             gravity: Optional[Sequence[float]] = None, bound: int = 3, friction: float = 0.0,
             material: str = "neo_hookean", dt: float = DT):
    """One step of one particle: ``x, v`` ``[dim]``, ``C, F`` ``[dim, dim]`` (defaults 0, 0, I).

    ``mu, lam, mass, volume``: numbers or ``[1]`` tensors (which may require grad).
    Returns ``(x', v', C', F')`` with the same shapes, differentiable.
    """
    dim = x.shape[-1]
    v = torch.zeros(dim, dtype=x.dtype) if v is None else v
    C = torch.zeros(dim, dim, dtype=x.dtype) if C is None else C
    F = torch.eye(dim, dtype=x.dtype) if F is None else F

    def per(p):
        return p if isinstance(p, torch.Tensor) else torch.tensor([float(p)], dtype=x.dtype)

    out = step(x[None, None], v[None, None], C[None, None], F[None, None], mass=per(mass), volume=per(volume),
               mu=per(mu), lam=per(lam), dx=DX, dt=dt, grid_res=GRID,
               gravity=tuple(gravity) if gravity is not None else (0.0,) * dim, bound=bound, friction=friction,
               material=material)
    return tuple(o[0, 0] for o in out)
