"""Small-matrix algebra in plain PyTorch: the reference of ``csrc/include/torchmpm/linalg.h``.

The cofactor matrix, determinant and inverse of batches of 2x2 / 3x3 matrices
``[..., dim, dim]`` by explicit arithmetic (the kernels' ``cofactor``,
``determinant``, ``inverse_transpose``): differentiable everywhere and far cheaper
than a LAPACK call per matrix. The kernels' hand-written ``cofactor_vjp`` is, here,
autograd.
"""
from __future__ import annotations

import torch


def cofactor(F: torch.Tensor) -> torch.Tensor:
    """Cofactor matrix ``J F^{-T}`` without an inverse. ``F``: ``[..., dim, dim]``."""
    if F.shape[-1] == 2:
        a, b, c, d = F[..., 0, 0], F[..., 0, 1], F[..., 1, 0], F[..., 1, 1]
        return torch.stack((torch.stack((d, -c), -1), torch.stack((-b, a), -1)), -2)
    rows = []
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        row = []
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            row.append(F[..., i1, j1] * F[..., i2, j2] - F[..., i1, j2] * F[..., i2, j1])
        rows.append(torch.stack(row, -1))
    return torch.stack(rows, -2)


def determinant(F: torch.Tensor) -> torch.Tensor:
    """``det F`` ``[...]`` by cofactor expansion: plain arithmetic, differentiable everywhere and, for
    batches of 2x2 / 3x3 matrices, far cheaper than a LAPACK call per step. ``F``: ``[..., dim, dim]``."""
    return (F[..., 0, :] * cofactor(F)[..., 0, :]).sum(-1)


def inverse(F: torch.Tensor) -> torch.Tensor:
    """``F^{-1}`` ``[..., dim, dim]`` as ``cof(F)^T / det F``."""
    return cofactor(F).mT / determinant(F)[..., None, None]
