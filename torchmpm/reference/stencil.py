"""The quadratic B-spline stencil of MLS-MPM in plain PyTorch: the reference of
``csrc/include/torchmpm/stencil.h`` (docs/physics.md step 1).

Each particle's 3^dim nodes: their weights ``N_ip``, offsets ``x_i - x_p`` and flat
node indices, and the kernels' rule for a particle whose stencil leaves the grid.
"""
from __future__ import annotations

import itertools
import math
from typing import NamedTuple, Sequence

import torch

from ..domain import outside_box
from ..ops import validate


def bspline_weights(fx: torch.Tensor) -> torch.Tensor:
    """Quadratic B-spline weights of docs/physics.md step 1.

    Args:
        fx: ``[..., dim]``, ``x / dx - base``, each component in ``[0.5, 1.5)``.
    Returns:
        ``[..., 3, dim]``: entry ``[..., o, d]`` is the weight of stencil offset ``o`` on axis ``d``.
    """
    return torch.stack((0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2), -2)


class Stencil(NamedTuple):
    """Each particle's stencil nodes (K = 3^dim of them, in row-major offset order)."""

    weight: torch.Tensor  #: ``[B, N, K]`` B-spline weights N_ip
    dpos: torch.Tensor  #: ``[B, N, K, dim]`` node minus particle position, x_i - x_p
    index: torch.Tensor  #: ``[B, N, K]`` long: the node's row in the batch's flat grid ``[B * n_nodes]``
    n_nodes: int  #: nodes of one batch element's grid, prod(grid_res)


def stencil(x: torch.Tensor, dx: float, grid_res: Sequence[int]) -> Stencil:
    """The stencil of every particle (docs/physics.md step 1).

    Args:
        x: ``[B, N, dim]`` positions.
        dx: the cell size.
        grid_res: ``dim`` nodes per axis.
    Returns:
        a :class:`Stencil`; weights and offsets are differentiable in ``x``, the base node is not.
    Raises:
        ValueError: a particle's stencil leaves the grid or its position is not finite (the
            kernels' rule, :func:`torchmpm.domain.outside_box`), naming how many and the first.
    """
    B, N, dim = x.shape
    res = tuple(grid_res)
    inv_dx = 1.0 / dx
    bad = outside_box(x.detach(), dx, res)  # the kernels' rule (torchmpm.domain)
    if bool(bad.any()):
        flat = torch.nonzero(bad.reshape(-1))[0, 0].item()
        raise ValueError(validate.out_of_grid_message(int(bad.sum()), flat % N, flat // N, res))
    base = torch.floor(x.detach() * inv_dx - 0.5).long()
    fx = x * inv_dx - base.to(x.dtype)
    w = bspline_weights(fx)  # [B,N,3,dim]
    offsets = torch.tensor(list(itertools.product(range(3), repeat=dim)), device=x.device)  # [K, dim]
    K = offsets.shape[0]
    weight = torch.ones(B, N, K, dtype=x.dtype, device=x.device)
    for d in range(dim):
        weight = weight * w[:, :, offsets[:, d], d]
    dpos = (offsets.to(x.dtype) - fx.unsqueeze(2)) * dx  # [B,N,K,dim]
    node = base.unsqueeze(2) + offsets  # [B,N,K,dim]
    lin = torch.zeros(B, N, K, dtype=torch.long, device=x.device)
    for d in range(dim):
        lin = lin * res[d] + node[..., d]
    n_nodes = math.prod(res)
    lin = lin + (torch.arange(B, device=x.device) * n_nodes).view(B, 1, 1)
    return Stencil(weight, dpos, lin, n_nodes)
