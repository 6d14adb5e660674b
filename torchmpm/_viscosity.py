"""The step's Kelvin-Voigt viscosity argument, checked once for both backends.

docs/physics.md, "Viscous damping": a per-particle viscosity ``eta_p >= 0``
(Pa s) adds the viscous Kirchhoff stress ``2 eta_p J_p D_p`` to step 3. The
value check is cached per tensor version (as the plastic parameters' are,
:mod:`torchmpm.materials.step_args`), so a rollout over a fixed viscosity pays for
its device synchronisation once.
"""
from __future__ import annotations

import math
from typing import Optional, Union

import torch

from .materials.step_args import _checked, _key, _remember

_RULE = "finite and >= 0 (a viscosity in Pa s)"


def normalize_viscosity(viscosity: Union[torch.Tensor, float, None], x: torch.Tensor,
                        per_particle) -> Optional[torch.Tensor]:
    """Validates a step's ``viscosity``; returns it ``[B, N]`` (possibly an expanded view), or None.

    Args:
        viscosity: None (no viscous stress), a number, or a tensor ``[N]`` or ``[B, N]``
            of x's dtype and device.
        x: ``[B, N, dim]`` positions (fix ``B``, ``N``, dtype and device).
        per_particle: ``per_particle(name, value, x)`` broadcasts a parameter to ``[B, N]``.
    Raises:
        ValueError: a value that is not finite or is negative (naming how many and the first),
            or a bad shape; TypeError: a bad type or dtype.
    """
    if viscosity is None:
        return None
    if isinstance(viscosity, bool):
        raise TypeError("viscosity must be a tensor of shape [N] or [B, N], a number or None, got bool")
    if isinstance(viscosity, (int, float)):
        if not (math.isfinite(viscosity) and viscosity >= 0):
            raise ValueError(f"viscosity must be {_RULE}, got {viscosity!r}")
        return per_particle("viscosity", viscosity, x)
    eta = per_particle("viscosity", viscosity, x)
    key = ("viscosity",) + _key(eta)
    if key in _checked:
        return eta
    with torch.no_grad():
        bad = ~(torch.isfinite(eta) & (eta >= 0))
        if bool(bad.any()):
            N = eta.shape[-1]
            shared = eta.stride(0) == 0  # one value per particle for the whole batch
            if shared:
                bad = bad.any(0, keepdim=True)
            flat = int(torch.nonzero(bad.reshape(-1))[0, 0])
            where = f"particle {flat % N}" + ("" if shared else f" of batch {flat // N}")
            raise ValueError(f"viscosity must be {_RULE}; {int(bad.sum())} particle(s) are not (first: "
                             f"{float(eta.reshape(-1)[flat])!r} at {where})")
    _remember(key, (eta,), None)
    return eta
