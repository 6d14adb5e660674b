"""The signed singular value decomposition in plain PyTorch: the reference of
``csrc/include/torchmpm/svd.h``.

``F = U diag(s) V^T`` with ``det U = det V = +1``: the smallest singular value carries
the sign of ``det F``. From ``torch.linalg.svd`` (the kernels run one-sided Jacobi),
used by the return maps (:mod:`torchmpm.reference.plasticity`). The kernels'
divided-difference VJP of an isotropic function of F (``isotropic.h``) has no module
here: autograd through these is its reference.
"""
from __future__ import annotations

from typing import Tuple

import torch

from .linalg import determinant


def svd_rotations(F: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``F = U diag(s) V^T`` with ``det U = det V = +1``; ``[..., d, d], [..., d], [..., d, d]``.

    The singular direction of the smallest singular value carries the sign, so
    ``s[..., -1] < 0`` exactly when ``det F < 0`` (an inverted particle).
    """
    U, s, Vh = torch.linalg.svd(F)
    V = Vh.mT
    with torch.no_grad():
        cu = torch.ones_like(s)
        cv = torch.ones_like(s)
        cu[..., -1] = torch.where(determinant(U) < 0, -1.0, 1.0)
        cv[..., -1] = torch.where(determinant(V) < 0, -1.0, 1.0)
    return U * cu[..., None, :], s * cu * cv, V * cv[..., None, :]


def signed_singular_values(F: torch.Tensor) -> torch.Tensor:
    """The ``s`` of :func:`svd_rotations` without the vectors (no gradient), ``[..., d]``."""
    with torch.no_grad():
        s = torch.linalg.svdvals(F).clone()
        s[..., -1] = s[..., -1] * torch.where(determinant(F) < 0, -1.0, 1.0)
    return s
