"""The rotation of the polar decomposition in plain PyTorch: the reference of
``csrc/include/torchmpm/polar.h``.

``F = R S`` with ``det R = +1`` (the closest proper rotation, also for ``det F < 0``),
used by the fixed-corotated stress (:mod:`torchmpm.reference.materials`), the Hencky
strain (:mod:`torchmpm.reference.hencky`) and sand in tension
(:mod:`torchmpm.reference.plasticity`). The kernels find it from a quaternion
eigenproblem; this reference by a closed form in 2D and scaled Newton iterations in
3D, and autograd gives its gradient (the kernels' ``polar_rotation_vjp``).
"""
from __future__ import annotations

import torch

from .linalg import determinant, inverse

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
