"""The friction projection of docs/physics.md step 6 in plain PyTorch, and the walls that use it
(the colliders use it too, :mod:`torchmpm.reference.colliders`): the reference of
``csrc/include/torchmpm/boundary.h``."""
from __future__ import annotations

from typing import Sequence

import torch


def _eps(dtype: torch.dtype) -> float:
    return 1e-30 if dtype == torch.float64 else 1e-20


def friction_project(v: torch.Tensor, n: torch.Tensor, friction: float) -> torch.Tensor:
    """The friction projection (docs/physics.md step 6) of velocities ``v`` ``[..., dim]`` against unit
    normals ``n`` (``[dim]`` or broadcastable to ``v``): walls (axis normals) and colliders
    (relative velocity, the collider's normal) share it."""
    l_n = (v * n).sum(-1, keepdim=True)
    if friction == float("inf"):
        return torch.where(l_n < 0, torch.zeros_like(v), v)
    v_t = v - l_n * n
    l_t = torch.sqrt(v_t.square().sum(-1, keepdim=True) + _eps(v.dtype))
    l_t_star = torch.clamp(l_t + friction * torch.clamp(l_n, max=0.0), min=0.0)
    return l_t_star * v_t / l_t + torch.clamp(l_n, min=0.0) * n


def apply_boundary(v: torch.Tensor, grid_res: Sequence[int], bound: int, friction: float) -> torch.Tensor:
    """Wall projection of a grid velocity field ``v`` ``[B, *grid_res, dim]``."""
    dim = len(grid_res)
    for d in range(dim):
        idx = torch.arange(grid_res[d], device=v.device)
        shape = [1] * (dim + 2)
        shape[d + 1] = grid_res[d]
        for side, mask in ((+1.0, idx < bound), (-1.0, idx > grid_res[d] - 1 - bound)):
            if not bool(mask.any()):
                continue
            n = torch.zeros(dim, dtype=v.dtype, device=v.device)
            n[d] = side
            v = torch.where(mask.view(shape), friction_project(v, n, friction), v)
    return v
