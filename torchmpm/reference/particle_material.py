"""A particle's material in plain PyTorch: the reference of
``csrc/include/torchmpm/particle_material.h`` and ``material_step.h``.

The stress of every model by name (:func:`pk1`, the kernels' ``material_pk1``: the
elastic stresses of :mod:`torchmpm.reference.materials`, snow's hardening, the Hencky
stress of sand and von Mises), and a step's material passes over a scene with one
model or a model per particle: the stress before P2G (:func:`stress`, with actuation
:func:`total_pk1`) and the return map after G2P (:func:`plastic_return`, through
:func:`torchmpm.reference.plasticity.return_map`).
"""
from __future__ import annotations

from typing import Optional

import torch

from ..materials import HENCKY, MATERIALS, PLASTIC
from ..materials.step_args import MaterialArgs
from .hencky import hencky_pk1
from .materials import fixed_corotated_pk1, fluid_pk1, linear_pk1, neo_hookean_pk1
from .plasticity import return_map


def snow_hardening(Jp: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
    """``h = exp(xi (1 - Jp))``, the factor snow scales ``mu`` and ``lam`` by. Jp, xi ``[...]``."""
    return torch.exp(xi * (1.0 - Jp))


def snow_pk1(F: torch.Tensor, mu: torch.Tensor, lam: torch.Tensor, Jp: torch.Tensor,
             xi: torch.Tensor) -> torch.Tensor:
    """Fixed corotated with ``mu h``, ``lam h`` (Stomakhin et al. 2013); Jp from the start of the step."""
    h = snow_hardening(Jp, xi)
    return fixed_corotated_pk1(F, mu * h, lam * h)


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


def _sel(t: Optional[torch.Tensor], mask: Optional[torch.Tensor]) -> Optional[torch.Tensor]:
    return t if t is None or mask is None else t[mask]


def _masks(mats: MaterialArgs, names) -> list:
    # (name, [B, N] bool mask or None for all) for the models of the scene among `names`.
    if mats.ids is None:
        return [(mats.name, None)] if mats.name in names else []
    return [(n, mats.ids == MATERIALS.index(n)) for n in mats.present if n in names]


def stress(mats: MaterialArgs, F: torch.Tensor, mu: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """Each particle's material stress P(F) ``[B, N, d, d]`` (docs/physics.md step 2, without actuation)."""
    P = torch.zeros_like(F)
    for name, m in _masks(mats, MATERIALS):
        Pm = pk1(name, _sel(F, m), _sel(mu, m), _sel(lam, m), Jp=_sel(mats.Jp, m), xi=_sel(mats.xi, m))
        P = Pm if m is None else P.index_put((m,), Pm)
    return P


def total_pk1(mats: MaterialArgs, F: torch.Tensor, mu: torch.Tensor, lam: torch.Tensor,
              actuation: Optional[torch.Tensor] = None) -> torch.Tensor:
    """``P = P_mat(F) + F S`` ``[B, N, d, d]``: each particle's stress with the actuation stress ``S``
    (``[B, N, d, d]`` or None; docs/physics.md step 2, the kernels' ``total_pk1``).

    Args:
        mats: the step's validated material arguments.
        F: ``[B, N, d, d]``; mu, lam: ``[B, N]``.
        actuation: ``[B, N, d, d]`` material-space actuation stress, or None.
    """
    P = stress(mats, F, mu, lam)
    if actuation is not None:
        P = P + F @ actuation
    return P


def plastic_return(mats: MaterialArgs, F: torch.Tensor, mu: torch.Tensor, lam: torch.Tensor) -> tuple:
    """``(F', Jp')`` after G2P: each plastic particle's return map of the trial ``F`` ``[B, N, d, d]``."""
    Jp = mats.Jp
    for name, m in _masks(mats, PLASTIC):
        Fm, Jpm = return_map(name, _sel(F, m), mu=_sel(mu, m), lam=_sel(lam, m),
                             yield_stress=_sel(mats.yield_stress, m), friction_angle=_sel(mats.friction_angle, m),
                             theta_c=_sel(mats.theta_c, m), theta_s=_sel(mats.theta_s, m), Jp=_sel(Jp, m))
        F = Fm if m is None else F.index_put((m,), Fm)
        if name == "snow":
            Jp = Jpm if m is None else Jp.index_put((m,), Jpm)
    return F, Jp
