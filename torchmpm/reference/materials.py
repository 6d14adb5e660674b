"""Material models in plain PyTorch: the oracle for ``csrc/include/torchmpm/materials.h``.

Every function is batched over leading dimensions: ``F`` is ``[..., dim, dim]``,
``mu`` and ``lam`` are ``[...]``; the result is ``[..., dim, dim]``. Autograd
differentiates them, which is what makes them a reference for the hand-written
vector-Jacobian products of the kernels.
"""
from __future__ import annotations

import torch

from ..materials import HENCKY, MATERIALS

# Scaled Newton iterations for the 3D polar decomposition. Scaling makes far-from-
# orthogonal F converge in a handful of steps; the unscaled tail then converges
# quadratically to rounding. 3x3 inverses are cheap, so a fixed count is used to keep
# the autograd graph data independent.
_NEWTON_SCALED = 8
_NEWTON_UNSCALED = 6


def _polar_rotation_2d(F: torch.Tensor) -> torch.Tensor:
    # The rotation maximising tr(R^T F) has angle atan2(F10 - F01, F00 + F11); this
    # is also the closest proper rotation when det F < 0, as docs/physics.md asks.
    c = F[..., 0, 0] + F[..., 1, 1]
    s = F[..., 1, 0] - F[..., 0, 1]
    r = torch.sqrt(c * c + s * s)
    c, s = c / r, s / r
    return torch.stack((torch.stack((c, -s), -1), torch.stack((s, c), -1)), -2)


def _polar_rotation_3d(F: torch.Tensor) -> torch.Tensor:
    X = F
    for k in range(_NEWTON_SCALED + _NEWTON_UNSCALED):
        Xinv_T = inverse(X).mT
        if k < _NEWTON_SCALED:
            g = torch.sqrt(Xinv_T.square().sum((-1, -2)) / X.square().sum((-1, -2)))
            g = g[..., None, None]
            X = 0.5 * (g * X + Xinv_T / g)
        else:
            X = 0.5 * (X + Xinv_T)
    # X is now the orthogonal polar factor; for det F < 0 it is a reflection. The
    # closest proper rotation flips the singular direction of the smallest singular
    # value: R = Q (I - 2 v v^T), v the eigenvector of S = Q^T F with smallest
    # eigenvalue. Only the inverted particles go through eigh, whose backward is not
    # finite at repeated eigenvalues.
    neg = determinant(F) < 0
    if bool(neg.any()):
        Q = X[neg]
        S = Q.mT @ F[neg]
        S = 0.5 * (S + S.mT)
        _, vecs = torch.linalg.eigh(S)
        v = vecs[..., :, 0:1]
        eye = torch.eye(3, dtype=F.dtype, device=F.device)
        X = X.clone()
        X[neg] = Q @ (eye - 2.0 * v @ v.mT)
    return X


def polar_rotation(F: torch.Tensor) -> torch.Tensor:
    """Rotation ``R`` of the polar decomposition ``F = R S`` with ``det R = +1``.

    Args:
        F: ``[..., dim, dim]`` deformation gradients, dim 2 or 3.
    Returns:
        ``[..., dim, dim]`` proper rotations (closest rotation to F).
    """
    if F.shape[-1] == 2:
        return _polar_rotation_2d(F)
    return _polar_rotation_3d(F)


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


def snow_hardening(Jp: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
    """``h = exp(xi (1 - Jp))``, the factor snow scales ``mu`` and ``lam`` by. Jp, xi ``[...]``."""
    return torch.exp(xi * (1.0 - Jp))


def snow_pk1(F: torch.Tensor, mu: torch.Tensor, lam: torch.Tensor, Jp: torch.Tensor,
             xi: torch.Tensor) -> torch.Tensor:
    """Fixed corotated with ``mu h``, ``lam h`` (Stomakhin et al. 2013); Jp from the start of the step."""
    h = snow_hardening(Jp, xi)
    return fixed_corotated_pk1(F, mu * h, lam * h)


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


def pk1(material: str, F: torch.Tensor, mu: torch.Tensor, lam: torch.Tensor, *, Jp: torch.Tensor = None,
        xi: torch.Tensor = None) -> torch.Tensor:
    """First Piola-Kirchhoff stress of the named material model (see docs/physics.md).

    Snow also needs its plastic volume ratio ``Jp`` and hardening ``xi`` (``[...]``).
    """
    if material == "neo_hookean":
        return neo_hookean_pk1(F, mu, lam)
    if material == "fixed_corotated":
        return fixed_corotated_pk1(F, mu, lam)
    if material == "linear":
        return linear_pk1(F, mu, lam)
    if material == "fluid":
        return fluid_pk1(F, lam)
    if material == "snow":
        return snow_pk1(F, mu, lam, Jp, xi)
    if material in HENCKY:
        return hencky_pk1(F, mu, lam)
    raise ValueError(f"material must be one of {MATERIALS}, got {material!r}")
