"""The elastic stresses in plain PyTorch: the reference of ``csrc/include/torchmpm/materials.h``.

First Piola-Kirchhoff stresses ``P(F; mu, lam)`` of neo-Hookean, fixed corotated and
linear elasticity, and the volumetric term that is the whole stress of the fluid
(the kernels' ``volumetric_pk1``). Every function is batched over leading dimensions:
``F`` is ``[..., dim, dim]``, ``mu`` and ``lam`` are ``[...]``; the result is
``[..., dim, dim]``. Autograd differentiates them, which is what makes them a
reference for the hand-written vector-Jacobian products of the kernels. The stress of
every model by name (snow, sand, von Mises included) is :func:`pk1`
(:mod:`torchmpm.reference.particle_material`); the Hencky stress is
:mod:`torchmpm.reference.hencky`.
"""
from __future__ import annotations

import torch

from .linalg import cofactor, determinant, inverse
from .polar import polar_rotation


def neo_hookean_pk1(F: torch.Tensor, mu: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """``P = mu (F - F^{-T}) + lam ln(J) F^{-T}``. F ``[..., d, d]``, mu, lam ``[...]``."""
    F_inv_T = inverse(F).mT
    J = determinant(F)
    mu, lam = mu[..., None, None], lam[..., None, None]
    return mu * (F - F_inv_T) + lam * torch.log(J)[..., None, None] * F_inv_T


def fixed_corotated_pk1(F: torch.Tensor, mu: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """``P = 2 mu (F - R) + lam (J - 1) J F^{-T}``. F ``[..., d, d]``, mu, lam ``[...]``."""
    R = polar_rotation(F)
    J = determinant(F)[..., None, None]
    mu, lam = mu[..., None, None], lam[..., None, None]
    return 2.0 * mu * (F - R) + lam * (J - 1.0) * cofactor(F)


def linear_pk1(F: torch.Tensor, mu: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """``P = mu (F + F^T - 2I) + lam tr(F - I) I``. F ``[..., d, d]``, mu, lam ``[...]``."""
    dim = F.shape[-1]
    eye = torch.eye(dim, dtype=F.dtype, device=F.device)
    tr = torch.diagonal(F, dim1=-2, dim2=-1).sum(-1) - dim
    mu, lam = mu[..., None, None], lam[..., None, None]
    return mu * (F + F.mT - 2.0 * eye) + lam * tr[..., None, None] * eye


def fluid_pk1(F: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """``P = lam (J - 1) J F^{-T}``: the weakly compressible fluid (``mu`` unused). F ``[..., d, d]``, lam ``[...]``."""
    J = determinant(F)[..., None, None]
    return lam[..., None, None] * (J - 1.0) * cofactor(F)
