"""One MLS-MPM step in plain PyTorch: the oracle every backend is tested against.

Follows ``docs/physics.md`` line by line; autograd gives its gradient. :func:`mpm_step`
validates the call as the kernels do (:mod:`torchmpm.ops.validate`) and composes the
pieces, each in the module that mirrors its kernel header (docs/architecture.md, "The
map"): the stencil (:mod:`~torchmpm.reference.stencil`), the stress
(:mod:`~torchmpm.reference.particle_material`) and viscous stress
(:mod:`~torchmpm.reference.viscosity`), P2G, the grid update and G2P
(:mod:`~torchmpm.reference.step_math`), the colliders and walls
(:mod:`~torchmpm.reference.colliders`, :mod:`~torchmpm.reference.boundary`) and the
return map (:mod:`~torchmpm.reference.plasticity`).
"""
from __future__ import annotations

from typing import Optional, Sequence, Union

import torch

from ..colliders import check_colliders
from ..materials.values import split_viscosity
from ..ops import validate
from ..ops.viscosity_arg import normalize_viscosity
from .boundary import apply_boundary
from .colliders import apply_colliders_with_impulses, node_positions
from .multi_field import check_contact_distance, check_fields, contact_fields, field_stencil, mass_moments
from .particle_material import plastic_return, total_pk1
from .stencil import stencil
from .step_math import affine_momentum, g2p, grid_update, p2g


def mpm_step(
    x: torch.Tensor,
    v: torch.Tensor,
    C: torch.Tensor,
    F: torch.Tensor,
    *,
    mass: Union[torch.Tensor, float],
    volume: Union[torch.Tensor, float],
    mu: Union[torch.Tensor, float],
    lam: Union[torch.Tensor, float],
    actuation: Optional[torch.Tensor] = None,
    dx: float,
    dt: float,
    grid_res: Union[int, Sequence[int]],
    gravity: Sequence[float],
    bound: int = 3,
    friction: float = 0.0,
    material: Union[str, int, torch.Tensor] = "neo_hookean",
    colliders=None,
    yield_stress: Union[torch.Tensor, float, None] = None,
    friction_angle: Union[torch.Tensor, float, None] = None,
    theta_c: Union[torch.Tensor, float, None] = None,
    theta_s: Union[torch.Tensor, float, None] = None,
    xi: Union[torch.Tensor, float, None] = None,
    Jp: Optional[torch.Tensor] = None,
    viscosity: Union[torch.Tensor, float, None] = None,
    impulses: bool = False,
    field: Optional[torch.Tensor] = None,
    field_friction: Union[torch.Tensor, float, None] = None,
    field_contact_distance: Optional[float] = None,
):
    """Reference MLS-MPM step; same contract as :func:`torchmpm.mpm_step`.

    Args:
        x, v: ``[B, N, dim]`` positions and velocities.
        C, F: ``[B, N, dim, dim]`` affine velocities and deformation gradients.
        mass, volume, mu, lam: ``[N]`` or ``[B, N]``.
        actuation: ``[B, N, dim, dim]`` material-space actuation stress, or None.
        colliders: a :class:`torchmpm.colliders.Collider` or a list of them (applied in
            order after the grid update, before the walls), or None.
        material, yield_stress, friction_angle, theta_c, theta_s, xi, Jp: as
            :func:`torchmpm.mpm_step`.
        viscosity: ``[N]``, ``[B, N]``, a number or None: the Kelvin-Voigt viscosity
            ``eta_p >= 0`` (as :func:`torchmpm.mpm_step`).
        impulses: also return the impulse each collider receives from the grid, ``[B, K, 8]``
            (as ``PreparedStep(..., impulses=True)``; needs colliders). With fields, a collider's
            impulse sums over the nodes of every field.
        field: ``[N]`` or ``[B, N]`` integer field index per particle in ``[0, K)``
            (docs/physics.md, "Multi-field contact"): each field has a grid of its own and the
            fields meet through a Coulomb contact at the nodes they share. None (the default) is
            the single-field step, bitwise.
        field_friction: the pairs' friction coefficients: a number for every pair, a 0-dim tensor
            or a ``[K, K]`` symmetric tensor (``inf`` entries: sticky; the diagonal unused; tensor
            entries get gradients). None is frictionless. Needs ``field``.
        field_contact_distance: the gap criterion's distance ``h`` (a length, ``>= 0``): a pair of
            fields is in contact at a node only where their mass-weighted positions there are at
            most ``h`` apart along the contact normal. Default ``dx``; ``inf`` turns the criterion
            off (every shared node in contact). Needs ``field``.
    Returns:
        ``(x, v, C, F)`` after one step, same shapes; ``(x, v, C, F, Jp)`` when Jp is given;
        with ``impulses``, the impulses after those.
    """
    material, viscosity = split_viscosity(material, viscosity)  # a material value's own viscosity
    cfg, mass, volume, mu, lam, actuation, mats = validate.normalize_step(
        x, v, C, F, mass, volume, mu, lam, actuation, dx=dx, dt=dt, grid_res=grid_res, gravity=gravity,
        bound=bound, friction=friction, material=material, yield_stress=yield_stress,
        friction_angle=friction_angle, theta_c=theta_c, theta_s=theta_s, xi=xi, Jp=Jp)
    eta = normalize_viscosity(viscosity, x, validate.per_particle)
    collider_list = check_colliders(colliders, x)
    B, _, dim = x.shape
    res = cfg.grid_res
    K = 1
    if field is not None:
        field, K, pair_friction = check_fields(field, field_friction, x)
        h = check_contact_distance(field_contact_distance, cfg.dx)
    elif field_friction is not None or field_contact_distance is not None:
        raise ValueError("field_friction and field_contact_distance need field (a field index per particle)")

    # 1. stencil (stencil.h); with fields, each particle's nodes on its field's grid (multi_field.h)
    s = stencil(x, cfg.dx, res)
    if K > 1:
        s = field_stencil(s, field, K)

    # 2-3. stress and affine momentum (particle_material.h, viscosity.h, step_math.h)
    P = total_pk1(mats, F, mu, lam, actuation)
    G = affine_momentum(P, F, C, mass, volume, cfg.dx, cfg.dt, eta)

    # 4. P2G
    grid_m, grid_p = p2g(s, mass, v, G)

    # 5. grid update
    grid_v, has_mass = grid_update(grid_m, grid_p, cfg.dt, cfg.gravity)

    # contact between fields (after step 5, before the colliders; multi_field.h)
    n_nodes = s.n_nodes  # K grids per batch element
    if K > 1:
        M = n_nodes // K
        grid_a = mass_moments(s, mass)
        grid_v = contact_fields(grid_m.view(B, K, M), grid_v.view(B, K, M, dim), grid_a.view(B, K, M, dim),
                                pair_friction, h).reshape(B * n_nodes, dim)

    # colliders (between steps 5 and 6; colliders.h)
    impulse = None
    if impulses and not collider_list:
        raise ValueError("impulses=True needs colliders: the impulses are those the colliders receive")
    if collider_list:
        xi = node_positions(res, cfg.dx, x.dtype, x.device)
        if K > 1:
            xi = xi.repeat(K, 1)  # every field's grid, in the flat order
        grid_v, impulse = apply_colliders_with_impulses(
            grid_v.view(B, n_nodes, dim), has_mass.view(B, n_nodes), collider_list, xi,
            grid_m.view(B, n_nodes) if impulses else None)
        grid_v = grid_v.reshape(B * n_nodes, dim)

    # 6. boundary (boundary.h)
    grid_v = apply_boundary(grid_v.view(B * K, *res, dim), res, cfg.bound, cfg.friction).reshape(B * n_nodes, dim)

    # 7. G2P, then the return map (plasticity.h)
    x_new, v_new, C_new, F_trial = g2p(s, grid_v, x, F, cfg.dx, cfg.dt)
    F_new, Jp_new = plastic_return(mats, F_trial, mu, lam)
    out = (x_new, v_new, C_new, F_new) if mats.Jp is None else (x_new, v_new, C_new, F_new, Jp_new)
    return out + (impulse,) if impulses else out
