"""Multi-field contact in plain PyTorch (docs/physics.md, "Multi-field contact"): the reference of
``csrc/include/torchmpm/multi_field.h``.

Each particle belongs to one of ``K`` fields (bodies); each field has a grid of its own. At a
node where two fields have mass, their velocities go through a Coulomb contact projection
along a normal built from the fields' mass gradients, with a friction coefficient per pair of
fields, and the impulse is equal and opposite on the two fields. The grids are flat,
``[B * K * n_nodes]``: field ``k`` of batch element ``b`` occupies rows
``[(b K + k) n_nodes, (b K + k + 1) n_nodes)``, so with ``K = 1`` the layout (and every
scatter and gather) is the single-field one. Autograd gives the gradients (through the
velocities, the masses, the normals and the pair coefficients; the contact set is piecewise
constant). The argument checks are :mod:`torchmpm.ops.field_args`' (shared with the kernels).
"""
from __future__ import annotations

from typing import Optional

import torch

from ..ops.field_args import check_contact_distance, check_fields  # noqa: F401 (the reference's checks)
from .boundary import _eps
from .stencil import Stencil


def field_stencil(s: Stencil, field: torch.Tensor, K: int) -> Stencil:
    """The stencil of each particle on its own field's grid.

    Args:
        s: the particles' single-grid stencil (:func:`torchmpm.reference.stencil.stencil`).
        field: ``[B, N]`` int64 field indices in ``[0, K)``.
        K: number of fields.
    Returns:
        a :class:`Stencil` whose ``index`` rows address the flat ``[B * K * n_nodes]`` grid and
        whose ``n_nodes`` is ``K * n_nodes``; with ``K = 1`` it is ``s``.
    """
    if K == 1:
        return s
    n = s.n_nodes
    b = s.index // n
    local = s.index - b * n
    index = (b * K + field.unsqueeze(-1)) * n + local
    return Stencil(s.weight, s.dpos, index, K * n)


def mass_moments(s: Stencil, mass: torch.Tensor) -> torch.Tensor:
    """The mass-gradient moment of each field at each node, ``a_i^k = sum_p m_p N_ip (x_i - x_p)``
    over the particles of field ``k`` (``4 inv_dx^2 a_i^k`` is the APIC-consistent mass gradient,
    pointing out of the body; ``x_i - a_i^k / m_i^k`` is the field's mass-weighted position there).

    Args:
        s: the particles' field stencil (:func:`field_stencil`); mass: ``[B, N]``.
    Returns:
        ``[B * K * n_nodes, dim]``.
    """
    B, N, S, dim = s.dpos.shape
    contrib = (s.weight * mass.unsqueeze(-1)).unsqueeze(-1) * s.dpos
    return torch.zeros(B * s.n_nodes, dim, dtype=s.dpos.dtype, device=s.dpos.device).index_add(
        0, s.index.reshape(-1), contrib.reshape(-1, dim))


def pair_project(v_rel: torch.Tensor, n: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """The friction projection (docs/physics.md, "Friction projection") of relative velocities
    against unit normals with a tensor coefficient (``inf`` allowed, differentiable elsewhere).

    Args:
        v_rel: ``[..., dim]``; n: ``[..., dim]`` unit normals out of the obstacle;
        c: a tensor broadcastable to ``v_rel[..., :1]``, entries ``>= 0`` or ``inf`` (sticky).
    Returns:
        ``[..., dim]``: ``(l_t* / l_t) v_t + max(l_n, 0) n``; where ``c = inf``, 0 if ``l_n < 0``,
        ``v_rel`` otherwise.
    """
    l_n = (v_rel * n).sum(-1, keepdim=True)
    v_t = v_rel - l_n * n
    l_t = torch.sqrt(v_t.square().sum(-1, keepdim=True) + _eps(v_rel.dtype))
    sticky = torch.isinf(c)
    c_finite = torch.where(sticky, torch.zeros_like(c), c)
    l_t_star = torch.clamp(l_t + c_finite * torch.clamp(l_n, max=0.0), min=0.0)
    slip = l_t_star * v_t / l_t + torch.clamp(l_n, min=0.0) * n
    stick = torch.where(l_n < 0, torch.zeros_like(v_rel), v_rel)
    return torch.where(sticky, stick, slip)


def pair_normal(a_k: torch.Tensor) -> torch.Tensor:
    """The contact normal of a pair ``k < l``: the unit mass gradient of the lower field,
    ``n = a^k / sqrt(|a^k|^2 + eps)`` (out of field ``k``, toward field ``l``; ``eps`` as the friction
    projection's). Both fields use it, so the normals are equal and opposite.

    Args:
        a_k: ``[..., dim]`` mass moments of field ``k`` (:func:`mass_moments`).
    Returns:
        ``[..., dim]``.
    """
    return a_k / torch.sqrt(a_k.square().sum(-1, keepdim=True) + _eps(a_k.dtype))


def contact_fields(grid_m: torch.Tensor, grid_v: torch.Tensor, grid_a: torch.Tensor, friction: torch.Tensor,
                   contact_distance: Optional[float] = None) -> torch.Tensor:
    """The contact pass between fields (after the grid update, before the colliders and walls).

    For each pair ``k < l`` in lexicographic order, at each node where both fields have mass,
    with ``n`` the lower field's unit mass gradient (:func:`pair_normal`, from ``k`` toward ``l``):
    ``v_rel = v^k - v^l``, ``dv = project(v_rel, -n, c_kl) - v_rel``,
    ``v^k += m^l / (m^k + m^l) dv``, ``v^l -= m^k / (m^k + m^l) dv`` (equal and opposite momenta).
    With ``contact_distance = h`` a pair only touches where the mass-weighted positions are
    within ``h`` along the normal, ``(a^k / m^k - a^l / m^l) . n <= h``.

    Args:
        grid_m: ``[B, K, M]`` node masses per field; grid_v: ``[B, K, M, dim]`` node velocities
            after the grid update; grid_a: ``[B, K, M, dim]`` mass moments (:func:`mass_moments`);
        friction: ``[K, K]`` symmetric pair coefficients (entries ``[k, l]``, ``k < l``, are read);
        contact_distance: the gap criterion's ``h``, or None (every node both fields share is in contact).
    Returns:
        ``[B, K, M, dim]`` node velocities after contact.
    """
    K = grid_m.shape[1]
    vs = list(grid_v.unbind(1))
    for k in range(K):
        for l in range(k + 1, K):
            mk, ml = grid_m[:, k], grid_m[:, l]
            both = (mk > 0) & (ml > 0)
            if not bool(both.any()):
                continue
            n = pair_normal(grid_a[:, k])
            safe_k = torch.where(both, mk, torch.ones_like(mk)).unsqueeze(-1)
            safe_l = torch.where(both, ml, torch.ones_like(ml)).unsqueeze(-1)
            touch = both
            if contact_distance is not None:
                gap = ((grid_a[:, k] / safe_k - grid_a[:, l] / safe_l) * n).sum(-1)
                touch = touch & (gap.detach() <= contact_distance)
            v_rel = vs[k] - vs[l]
            dv = pair_project(v_rel, -n, friction[k, l]) - v_rel
            total = safe_k + safe_l
            touch = touch.unsqueeze(-1)
            vs[k] = torch.where(touch, vs[k] + (safe_l / total) * dv, vs[k])
            vs[l] = torch.where(touch, vs[l] - (safe_k / total) * dv, vs[l])
    return torch.stack(vs, 1)
