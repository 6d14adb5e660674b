"""One MLS-MPM step in plain PyTorch: the oracle every backend is tested against.

Follows ``docs/physics.md`` line by line; autograd gives its gradient.
"""
from __future__ import annotations

import itertools
from typing import Optional, Sequence, Union

import torch

from ..ops import validate
from ..materials.step_args import MaterialArgs
from ..materials.values import split_viscosity
from ..ops.viscosity_arg import normalize_viscosity
from ..colliders import check_colliders
from ..domain import outside_box
from ..materials import MATERIALS, PLASTIC
from .boundary import apply_boundary
from .colliders import apply_colliders, node_positions
from .materials import pk1
from .plasticity import return_map


def bspline_weights(fx: torch.Tensor) -> torch.Tensor:
    """Quadratic B-spline weights of docs/physics.md step 1.

    Args:
        fx: ``[..., dim]``, ``x / dx - base``, each component in ``[0.5, 1.5)``.
    Returns:
        ``[..., 3, dim]``: entry ``[..., o, d]`` is the weight of stencil offset ``o`` on axis ``d``.
    """
    return torch.stack((0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2), -2)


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
    Returns:
        ``(x, v, C, F)`` after one step, same shapes; ``(x, v, C, F, Jp)`` when Jp is given.
    """
    material, viscosity = split_viscosity(material, viscosity)  # a material value's own viscosity
    cfg, mass, volume, mu, lam, actuation, mats = validate.normalize_step(
        x, v, C, F, mass, volume, mu, lam, actuation, dx=dx, dt=dt, grid_res=grid_res, gravity=gravity,
        bound=bound, friction=friction, material=material, yield_stress=yield_stress,
        friction_angle=friction_angle, theta_c=theta_c, theta_s=theta_s, xi=xi, Jp=Jp)
    eta = normalize_viscosity(viscosity, x, validate.per_particle)
    collider_list = check_colliders(colliders, x)
    B, N, dim = x.shape
    res = cfg.grid_res
    inv_dx = 1.0 / cfg.dx
    dt = cfg.dt

    # 1. stencil
    bad = outside_box(x.detach(), cfg.dx, res)  # the kernels' rule (torchmpm.domain)
    if bool(bad.any()):
        flat = torch.nonzero(bad.reshape(-1))[0, 0].item()
        raise ValueError(validate.out_of_grid_message(int(bad.sum()), flat % N, flat // N, res))
    base = torch.floor(x.detach() * inv_dx - 0.5).long()
    fx = x * inv_dx - base.to(x.dtype)
    w = bspline_weights(fx)  # [B,N,3,dim]
    offsets = torch.tensor(list(itertools.product(range(3), repeat=dim)), device=x.device)  # [K, dim]
    K = offsets.shape[0]
    weight = torch.ones(B, N, K, dtype=x.dtype, device=x.device)
    for d in range(dim):
        weight = weight * w[:, :, offsets[:, d], d]
    dpos = (offsets.to(x.dtype) - fx.unsqueeze(2)) * cfg.dx  # [B,N,K,dim]
    node = base.unsqueeze(2) + offsets  # [B,N,K,dim]
    lin = torch.zeros(B, N, K, dtype=torch.long, device=x.device)
    for d in range(dim):
        lin = lin * res[d] + node[..., d]
    n_nodes = 1
    for r in res:
        n_nodes *= r
    lin = lin + (torch.arange(B, device=x.device) * n_nodes).view(B, 1, 1)

    # 2-3. stress and affine momentum
    P = stress(mats, F, mu, lam)
    if actuation is not None:
        P = P + F @ actuation
    kirchhoff = P @ F.mT
    if eta is not None:
        # Kelvin-Voigt (docs/physics.md): 2 eta J D, D = (C + C^T) / 2 from the step's input C.
        D_rate = 0.5 * (C + C.mT)
        kirchhoff = kirchhoff + (2.0 * eta * torch.linalg.det(F))[..., None, None] * D_rate
    G = (-4.0 * inv_dx * inv_dx * dt) * volume[..., None, None] * kirchhoff + mass[..., None, None] * C

    # 4. P2G
    mv = mass.unsqueeze(-1) * v
    mom = weight.unsqueeze(-1) * (mv.unsqueeze(2) + (G.unsqueeze(2) @ dpos.unsqueeze(-1)).squeeze(-1))
    grid_m = torch.zeros(B * n_nodes, dtype=x.dtype, device=x.device).index_add(
        0, lin.reshape(-1), (weight * mass.unsqueeze(-1)).reshape(-1))
    grid_p = torch.zeros(B * n_nodes, dim, dtype=x.dtype, device=x.device).index_add(
        0, lin.reshape(-1), mom.reshape(-1, dim))

    # 5. grid update
    g = torch.tensor(cfg.gravity, dtype=x.dtype, device=x.device)
    has_mass = grid_m > 0
    safe_m = torch.where(has_mass, grid_m, torch.ones_like(grid_m))
    grid_v = torch.where(has_mass.unsqueeze(-1), grid_p / safe_m.unsqueeze(-1) + dt * g, torch.zeros_like(grid_p))

    # colliders (between steps 5 and 6)
    if collider_list:
        xi = node_positions(res, cfg.dx, x.dtype, x.device)
        grid_v = apply_colliders(grid_v.view(B, n_nodes, dim), has_mass.view(B, n_nodes), collider_list,
                                 xi).reshape(B * n_nodes, dim)

    # 6. boundary
    grid_v = apply_boundary(grid_v.view(B, *res, dim), res, cfg.bound, cfg.friction).reshape(B * n_nodes, dim)

    # 7. G2P
    vi = grid_v[lin]  # [B,N,K,dim]
    v_new = (weight.unsqueeze(-1) * vi).sum(2)
    C_new = (4.0 * inv_dx * inv_dx) * (weight[..., None, None] * (vi.unsqueeze(-1) @ dpos.unsqueeze(-2))).sum(2)
    eye = torch.eye(dim, dtype=x.dtype, device=x.device)
    F_new, Jp_new = plastic_return(mats, (eye + dt * C_new) @ F, mu, lam)
    x_new = x + dt * v_new
    if mats.Jp is None:
        return x_new, v_new, C_new, F_new
    return x_new, v_new, C_new, F_new, Jp_new
