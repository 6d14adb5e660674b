"""The step's Kelvin-Voigt viscosity argument, checked once for both backends.

docs/physics.md, "Viscous damping": a per-particle viscosity ``eta_p >= 0``
(Pa s) adds the viscous Kirchhoff stress ``2 eta_p J_p D_p`` to step 3. The
value check is cached per tensor version (as the plastic parameters' are,
:mod:`torchmpm.materials.step_args`), so a rollout over a fixed viscosity pays for
its device synchronisation once.
"""
from __future__ import annotations

from typing import Optional, Union

import torch

from ..materials.step_args import _checked, _key, _remember, raise_first_bad
from ..materials.table import VISCOSITY

_RULE = f"{VISCOSITY.expected} (a viscosity in Pa s)"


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
        if not bool(VISCOSITY.valid(torch.tensor(float(viscosity), dtype=torch.float64))):
            raise ValueError(f"viscosity must be {_RULE}, got {viscosity!r}")
        return per_particle("viscosity", viscosity, x)
    eta = per_particle("viscosity", viscosity, x)
    key = ("viscosity",) + _key(eta)
    if key in _checked:
        return eta
    with torch.no_grad():
        bad = ~VISCOSITY.valid(eta.detach())
        if bool(bad.any()):
            raise_first_bad(eta, bad, f"viscosity must be {_RULE}")
    _remember(key, (eta,), None)
    return eta
