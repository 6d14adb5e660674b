"""Multi-field contact in plain PyTorch (docs/physics.md, "Multi-field contact"): the reference of
a future ``csrc/include/torchmpm/multi_field.h``.

Each particle belongs to one of ``K`` fields (bodies); each field has a grid of its own. At a
node where two fields have mass, their velocities go through a Coulomb contact projection
along a normal built from the fields' mass gradients, with a friction coefficient per pair of
fields, and the impulse is equal and opposite on the two fields. The grids are flat,
``[B * K * n_nodes]``: field ``k`` of batch element ``b`` occupies rows
``[(b K + k) n_nodes, (b K + k + 1) n_nodes)``, so with ``K = 1`` the layout (and every
scatter and gather) is the single-field one. Autograd gives the gradients (through the
velocities, the masses, the normals and the pair coefficients; the contact set is piecewise
constant).
"""
from __future__ import annotations

from typing import Optional, Tuple, Union

import torch

from ..ops.validate import _shape
from .boundary import _eps
from .stencil import Stencil


def check_fields(field: torch.Tensor, field_friction: Union[torch.Tensor, float, None],
                 x: torch.Tensor) -> Tuple[torch.Tensor, int, torch.Tensor]:
    """Validate the step's ``field`` and ``field_friction``.

    Args:
        field: ``[N]`` or ``[B, N]`` integer field index per particle, each in ``[0, K)``.
        field_friction: a number ``>= 0`` (``inf`` allowed: sticky) for every pair, a 0-dim
            tensor (differentiable), a ``[K, K]`` symmetric tensor of pair coefficients of x's
            dtype and device (entries ``>= 0``, ``inf`` allowed; the diagonal is unused), or
            None (frictionless, 0).
        x: ``[B, N, dim]`` positions (fix ``B``, ``N``, dtype and device).
    Returns:
        ``(field [B, N] int64, K, friction [K, K])``; ``K`` is the matrix's size when a matrix is
        given, else ``max(field) + 1``.
    Raises:
        TypeError, ValueError: naming the argument, its shape and what is expected.
    """
    B, N, _ = x.shape
    if not isinstance(field, torch.Tensor):
        raise TypeError(f"field must be an integer tensor of shape [N] or [B, N], got {type(field).__name__}")
    if field.dtype.is_floating_point or field.dtype.is_complex or field.dtype == torch.bool:
        raise TypeError(f"field must be an integer tensor (int64 or int32) of field indices, got {field.dtype}")
    if field.device != x.device:
        raise ValueError(f"field is on {field.device} but x is on {x.device}; all tensors must share one device")
    if field.dim() == 1 and field.shape[0] == N:
        field = field.unsqueeze(0).expand(B, N)
    elif field.dim() == 2 and field.shape[1] == N and field.shape[0] in (1, B):
        field = field.expand(B, N)
    else:
        raise ValueError(f"field must have shape [{N}] or [{B}, {N}] (N particles, B batch), got {_shape(field)}")
    field = field.long()
    lo, hi = int(field.min()), int(field.max())
    if lo < 0:
        raise ValueError(f"field must hold field indices >= 0, got {lo}")
    if isinstance(field_friction, torch.Tensor) and field_friction.dim() == 2:
        K = field_friction.shape[0]
        if tuple(field_friction.shape) != (K, K):
            raise ValueError(f"field_friction must be a number or a [K, K] tensor, got {_shape(field_friction)}")
        if hi >= K:
            raise ValueError(f"field holds index {hi} but field_friction is [{K}, {K}]: indices must be < {K}")
    else:
        K = hi + 1
    if field_friction is None:
        field_friction = 0.0
    if isinstance(field_friction, bool) or not isinstance(field_friction, (int, float, torch.Tensor)):
        raise TypeError(f"field_friction must be a number, a 0-dim or [K, K] tensor or None, "
                        f"got {type(field_friction).__name__}")
    if isinstance(field_friction, torch.Tensor):
        if field_friction.dtype != x.dtype:
            raise TypeError(f"field_friction has dtype {field_friction.dtype} but x has {x.dtype}; "
                            "all tensors must share one dtype")
        if field_friction.device != x.device:
            raise ValueError(f"field_friction is on {field_friction.device} but x is on {x.device}; "
                             "all tensors must share one device")
        if field_friction.dim() == 0:
            mat = field_friction.expand(K, K)
        elif field_friction.dim() == 2:
            mat = field_friction
        else:
            raise ValueError(f"field_friction must be a number or a 0-dim or [K, K] tensor, got {_shape(field_friction)}")
    else:
        mat = torch.full((K, K), float(field_friction), dtype=x.dtype, device=x.device)
    with torch.no_grad():
        m = mat.detach()
        if bool(torch.isnan(m).any()) or bool((m < 0).any()):
            raise ValueError("field_friction must hold coefficients >= 0 (inf allowed: sticky), got "
                             f"{m.min().item() if not bool(torch.isnan(m).any()) else float('nan')}")
        if not bool((m == m.T).all()):
            raise ValueError("field_friction must be a symmetric [K, K] matrix (entry [k, l] is the pair's coefficient)")
    return field, K, mat


def check_contact_distance(distance: Optional[float], dx: float) -> Optional[float]:
    """Validate ``field_contact_distance``: None gives the default ``dx``; ``inf`` gives None (no gap criterion).

    Raises:
        TypeError, ValueError: not a number, NaN or negative.
    """
    if distance is None:
        return float(dx)
    if isinstance(distance, bool) or not isinstance(distance, (int, float)):
        raise TypeError(f"field_contact_distance must be a number (a length >= 0) or None, got {type(distance).__name__}")
    distance = float(distance)
    if not distance >= 0:
        raise ValueError(f"field_contact_distance must be a length >= 0 (inf: no gap criterion), got {distance}")
    return None if distance == float("inf") else distance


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
