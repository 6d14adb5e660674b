"""St. Venant-Kirchhoff in Hencky strain in plain PyTorch: the reference of
``csrc/include/torchmpm/hencky.h``, the stress of sand and von Mises (docs/physics.md).

``F`` is ``[..., dim, dim]`` with ``det F > 0``, ``mu`` and ``lam`` ``[...]``. The strain
``ln V`` is taken without an SVD (Denman-Beavers square root, Gregory's log series), so
autograd through it stays finite at repeated singular values, as the kernels'
``hencky_pk1_vjp`` does.
"""
from __future__ import annotations

import torch

from .linalg import determinant, inverse
from .polar import polar_rotation


def _sqrtm_spd(A: torch.Tensor) -> torch.Tensor:
    # Denman-Beavers iteration: only inverses and sums, so autograd stays finite
    # at repeated eigenvalues (an eigh backward divides by their differences).
    eps = torch.finfo(A.dtype).eps
    Y, Z = A, torch.eye(A.shape[-1], dtype=A.dtype, device=A.device).expand_as(A)
    for _ in range(40):
        Yi, Zi = inverse(Y), inverse(Z)
        Y_next, Z = 0.5 * (Y + Zi), 0.5 * (Z + Yi)
        done = bool(((Y_next - Y).abs().amax((-1, -2)) <= 4 * eps * Y_next.abs().amax((-1, -2))).all())
        Y = Y_next
        if done:
            break
    return 0.5 * (Y + Y.mT)


def log_left_stretch(F: torch.Tensor) -> torch.Tensor:
    """Hencky strain tensor ``ln V`` of ``F = V R`` (``= U diag(ln s) U^T``), ``[..., d, d]``; needs det F > 0.

    ``V = F R^T`` from :func:`polar_rotation`, ``ln V = 2 ln V^(1/2)`` with the square
    root by Denman-Beavers and the log by Gregory's series
    ``ln W = 2 sum_k X^(2k+1) / (2k+1)``, ``X = (W - I)(W + I)^-1``: autograd through
    these stays finite at repeated singular values, where an SVD backward does not.
    """
    eye = torch.eye(F.shape[-1], dtype=F.dtype, device=F.device)
    V = F @ polar_rotation(F).mT
    W = _sqrtm_spd(0.5 * (V + V.mT))
    X = (W - eye) @ inverse(W + eye)
    X2, term, acc = X @ X, X, X
    eps = torch.finfo(F.dtype).eps
    for k in range(1, 400):
        term = term @ X2
        acc = acc + term / (2 * k + 1)
        if bool((term.abs().amax((-1, -2)) <= 1e-3 * eps).all()):
            break
    return 4.0 * acc


def hencky_pk1(F: torch.Tensor, mu: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """St. Venant-Kirchhoff in Hencky strain: ``P = U diag((2 mu e_i + lam sum e) / s_i) V^T``, ``e = ln s``.

    Computed as ``P = tau F^{-T}`` with Kirchhoff stress ``tau = 2 mu ln V + lam tr(ln V) I``.
    F ``[..., d, d]`` with det F > 0 (NaN otherwise), mu, lam ``[...]``.
    """
    J = determinant(F)
    ok = J > 0
    Fs = torch.where(ok[..., None, None], F, torch.eye(F.shape[-1], dtype=F.dtype, device=F.device))
    E = log_left_stretch(Fs)
    tr = torch.diagonal(E, dim1=-2, dim2=-1).sum(-1)
    eye = torch.eye(F.shape[-1], dtype=F.dtype, device=F.device)
    tau = 2.0 * mu[..., None, None] * E + (lam * tr)[..., None, None] * eye
    P = tau @ inverse(Fs).mT
    return torch.where(ok[..., None, None], P, torch.full_like(P, float("nan")))
