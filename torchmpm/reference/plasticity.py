"""Return maps after G2P in plain PyTorch: the reference of ``csrc/include/torchmpm/plasticity.h``.

docs/physics.md, "Plasticity: the return map after G2P". G2P's trial gradient
``F*`` becomes ``F' = Z(F*) = U diag(z(s)) V^T`` (SVD with ``det U = det V = 1``,
:mod:`torchmpm.reference.svd`), except for the fluid, ``F' = J*^(1/dim) I``. Every
function is batched over leading dimensions: ``F`` is ``[..., dim, dim]``,
per-particle parameters ``[...]``.

Where the map leaves a particle unchanged (inside the yield surface, inside the
snow clamp) ``F' = F*`` exactly; only the particles it changes go through
``torch.linalg.svd``, whose backward is not finite at repeated singular values
(the kernels' hand-derived backward is; gradcheck tests it there). Sand in
tension maps to ``U V^T``, the polar rotation, taken from :func:`polar_rotation`.
"""
from __future__ import annotations

import math
from typing import Optional, Tuple

import torch

from ..materials.table import MATERIALS, PLASTIC
from .linalg import determinant
from .polar import polar_rotation
from .svd import signed_singular_values, svd_rotations


def sand_alpha(friction_angle: torch.Tensor, dim: int) -> torch.Tensor:
    """Drucker-Prager cone coefficient of the friction angle (degrees), ``[...]``.

    3D: ``alpha = sqrt(2/3) 2 sin(phi) / (3 - sin(phi))``. 2D: ``alpha = sin(phi) / sqrt(2)``,
    which with the Hencky stress is plane-strain Mohr-Coulomb: the requested angle is the angle.
    """
    sp = torch.sin(friction_angle * (math.pi / 180.0))
    if dim == 2:
        return sp / math.sqrt(2.0)
    if dim == 3:
        return math.sqrt(2.0 / 3.0) * 2.0 * sp / (3.0 - sp)
    raise ValueError(f"sand_alpha: dim must be 2 or 3, got {dim}")


def _deviator(e: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    tr = e.sum(-1)
    dev = e - (tr / e.shape[-1])[..., None]
    return tr, dev, dev.norm(dim=-1)


def von_mises_log_strain(e: torch.Tensor, mu: torch.Tensor, yield_stress: torch.Tensor) -> Tuple[torch.Tensor,
                                                                                                   torch.Tensor]:
    """Von Mises return map on the Hencky strain ``e = ln s`` ``[..., d]``; returns ``(e', yielded)``.

    ``dg = |dev e| - tau_Y / (2 mu)``; where ``dg > 0``, ``e' = e - dg dev e / |dev e|``.
    """
    _, dev, norm = _deviator(e)
    dg = norm - yield_stress / (2.0 * mu)
    yielded = dg > 0
    safe = torch.where(yielded, norm, torch.ones_like(norm))
    e_new = e - (torch.where(yielded, dg, torch.zeros_like(dg)) / safe)[..., None] * dev
    return e_new, yielded


def sand_log_strain(e: torch.Tensor, mu: torch.Tensor, lam: torch.Tensor,
                    friction_angle: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Drucker-Prager return map on ``e = ln s`` ``[..., d]``: ``(e', tension, yielded)``.

    ``tension`` (``tr e >= 0``): the grains separate, ``e' = 0``. Else
    ``dg = |dev e| + (d lam + 2 mu) / (2 mu) tr(e) alpha``; where ``dg > 0``,
    ``e' = e - dg dev e / |dev e|``.
    """
    d = e.shape[-1]
    tr, dev, norm = _deviator(e)
    tension = tr >= 0
    dg = norm + (d * lam + 2.0 * mu) / (2.0 * mu) * tr * sand_alpha(friction_angle, d)
    yielded = ~tension & (dg > 0)
    safe = torch.where(yielded, norm, torch.ones_like(norm))
    e_new = e - (torch.where(yielded, dg, torch.zeros_like(dg)) / safe)[..., None] * dev
    e_new = torch.where(tension[..., None], torch.zeros_like(e_new), e_new)
    return e_new, tension, yielded


def snow_singular_values(s: torch.Tensor, theta_c: torch.Tensor, theta_s: torch.Tensor) -> torch.Tensor:
    """``z = clamp(s, 1 - theta_c, 1 + theta_s)``, ``[..., d]``."""
    return torch.minimum(torch.maximum(s, (1.0 - theta_c)[..., None]), (1.0 + theta_s)[..., None])


def fluid_return_map(F: torch.Tensor) -> torch.Tensor:
    """``F' = J^(1/d) I``: the fluid forgets shear and keeps its volume change (NaN for ``J <= 0``)."""
    d = F.shape[-1]
    J = determinant(F)
    root = torch.where(J > 0, J, torch.full_like(J, float("nan"))).pow(1.0 / d)
    return root[..., None, None] * torch.eye(d, dtype=F.dtype, device=F.device)


def _changed(material: str, s: torch.Tensor, mu, lam, yield_stress, friction_angle, theta_c, theta_s):
    # Which particles the map moves off F* (no gradient: the branch is piecewise constant).
    with torch.no_grad():
        e = torch.log(s)
        if material == "snow":
            z = snow_singular_values(s, theta_c, theta_s)
            return (z != s).any(-1)
        if material == "von_mises":
            return von_mises_log_strain(e, mu, yield_stress)[1]
        if material == "sand":
            _, tension, yielded = sand_log_strain(e, mu, lam, friction_angle)
            return tension | yielded
    raise ValueError(f"no return map for material {material!r}")


def return_map(material: str, F: torch.Tensor, *, mu: torch.Tensor, lam: torch.Tensor,
               yield_stress: Optional[torch.Tensor] = None, friction_angle: Optional[torch.Tensor] = None,
               theta_c: Optional[torch.Tensor] = None, theta_s: Optional[torch.Tensor] = None,
               Jp: Optional[torch.Tensor] = None) -> Tuple[torch.Tensor, Optional[torch.Tensor]]:
    """``(F', Jp')`` from the trial gradient ``F`` ``[..., d, d]`` for one material.

    Elastic models return ``F`` itself. Snow needs ``theta_c``, ``theta_s`` and
    ``Jp`` and returns ``Jp' = Jp prod(s) / prod(z)``; von Mises ``yield_stress``;
    sand ``friction_angle`` (degrees). Other models return ``Jp`` unchanged.
    """
    if material == "fluid":
        return fluid_return_map(F), Jp
    if material not in PLASTIC:
        if material not in MATERIALS:
            raise ValueError(f"material must be one of {MATERIALS}, got {material!r}")
        return F, Jp  # elastic: F' = F*
    changed = _changed(material, signed_singular_values(F), mu, lam, yield_stress, friction_angle, theta_c,
                       theta_s)
    if not bool(changed.any()):
        return F, Jp
    pick = lambda t: None if t is None else t[changed]  # noqa: E731
    Fc = F[changed]
    if material == "sand":
        # Changed sand is either in tension (z = 1: F' = U V^T) or yielding.
        with torch.no_grad():
            s = signed_singular_values(Fc)
            tension = sand_log_strain(torch.log(s), pick(mu), pick(lam), pick(friction_angle))[1]
        Zc = polar_rotation(Fc)
        if bool((~tension).any()):
            y = ~tension
            U, s, V = svd_rotations(Fc[y])
            e_new = sand_log_strain(torch.log(s), pick(mu)[y], pick(lam)[y], pick(friction_angle)[y])[0]
            Zc = Zc.index_put((y,), (U * torch.exp(e_new)[..., None, :]) @ V.mT)
        return F.index_put((changed,), Zc), Jp
    U, s, V = svd_rotations(Fc)
    if material == "von_mises":
        z = torch.exp(von_mises_log_strain(torch.log(s), pick(mu), pick(yield_stress))[0])
        Jp_new = Jp
    else:
        z = snow_singular_values(s, pick(theta_c), pick(theta_s))
        Jp_new = Jp.index_put((changed,), pick(Jp) * s.prod(-1) / z.prod(-1))
    return F.index_put((changed,), (U * z[..., None, :]) @ V.mT), Jp_new
