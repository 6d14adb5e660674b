"""Kelvin-Voigt viscous damping in plain PyTorch: the reference of
``csrc/include/torchmpm/viscosity.h`` (docs/physics.md, "Viscous damping").

The step's viscosity argument is checked by :mod:`torchmpm.ops.viscosity_arg`; the
viscous stress joins the elastic one in step 3 (:func:`torchmpm.reference.step_math.affine_momentum`).
"""
from __future__ import annotations

import torch


def viscous_kirchhoff(eta: torch.Tensor, F: torch.Tensor, C: torch.Tensor) -> torch.Tensor:
    """The viscous Kirchhoff stress ``tau_v = 2 eta J D``, ``D = (C + C^T) / 2``, ``J = det F``.

    Args:
        eta: ``[B, N]`` viscosities ``>= 0`` (Pa s).
        F: ``[B, N, d, d]`` deformation gradients.
        C: ``[B, N, d, d]`` the step's input affine velocities (the velocity gradient of the previous step).
    Returns:
        ``[B, N, d, d]``.
    """
    D_rate = 0.5 * (C + C.mT)
    return (2.0 * eta * torch.linalg.det(F))[..., None, None] * D_rate
