"""Colliders in plain PyTorch (docs/physics.md, "Colliders"): the oracle of the kernels,
the reference of ``csrc/include/torchmpm/colliders.h``.

The contact geometry (each shape's signed distance and normal is its own method,
:meth:`torchmpm.colliders.Collider.distance_and_normal`), the collider velocity,
and the grid pass that projects the velocity relative to the collider with the
walls' friction projection. Autograd gives the gradients (through ``v_c`` and
``n``; the contact set is piecewise constant).
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import torch

from ..colliders import Collider
from .boundary import friction_project


def node_positions(grid_res: Sequence[int], dx: float, dtype, device) -> torch.Tensor:
    """``[prod(grid_res), dim]`` node positions ``i * dx`` in the grid's flat (row-major) order."""
    axes = [torch.arange(r, device=device).to(dtype) for r in grid_res]
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(grid_res)) * dx


def contact_geometry(c: Collider, x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Signed distance, unit normal and collider velocity at world points ``x`` ``[M, dim]``.

    Returns ``(phi [Bc, M], n [Bc, M, dim], v_c [Bc, M, dim])``, ``Bc`` the pose batch
    (1 when unbatched). ``phi`` is detached (only its sign is used).
    """
    t, Q, u, w = c.pose_tensors(x.dtype, x.device)
    r = x.unsqueeze(0) - t.unsqueeze(1)  # [Bc, M, dim]
    phi, n = c.distance_and_normal(r, Q)
    if c.dim == 2:
        vc = u.unsqueeze(1) + w.view(-1, 1, 1) * torch.stack((-r[..., 1], r[..., 0]), -1)
    else:
        vc = u.unsqueeze(1) + torch.cross(w.unsqueeze(1).expand_as(r), r, dim=-1)
    return phi.detach(), n, vc


def apply_colliders(v: torch.Tensor, has_mass: torch.Tensor, colliders: Sequence[Collider],
                    x: torch.Tensor) -> torch.Tensor:
    """The collider pass of the grid update (after step 5, before the walls).

    Args:
        v: ``[B, M, dim]`` node velocities; has_mass: ``[B, M]`` bool (``m_i > 0``);
        colliders: applied in order; x: ``[M, dim]`` node positions.
    Returns:
        ``[B, M, dim]``: at each node with mass inside or on a collider,
        ``v_c + project(v - v_c, n, friction)``; elsewhere unchanged.
    """
    return apply_colliders_with_impulses(v, has_mass, colliders, x, None)[0]


def apply_colliders_with_impulses(v: torch.Tensor, has_mass: torch.Tensor, colliders: Sequence[Collider],
                                  x: torch.Tensor, m: Optional[torch.Tensor]
                                  ) -> Tuple[torch.Tensor, Optional[torch.Tensor]]:
    """:func:`apply_colliders`, and with node masses ``m`` ``[B, M]`` the impulse each collider receives.

    A node in contact gains ``dp = m (v' - v)`` from a collider's projection; the collider
    receives ``J = -sum dp`` and ``L = -sum (x - t) x dp`` (docs/physics.md, "Free rigid bodies").

    Returns:
        ``(v [B, M, dim], impulse [B, K, 8] or None)``: per collider J at ``[0, dim)``, L at 3
        (2D) or ``[3, 6)`` (3D), the mass of the nodes it touched at 6 (no gradient), 0 at 7.
    """
    rows = []
    B, dim = v.shape[0], v.shape[-1]
    for c in colliders:
        phi, n, vc = contact_geometry(c, x)
        contact = has_mass & (phi <= 0)
        projected = vc + friction_project(v - vc, n, c.friction)
        v_new = torch.where(contact.unsqueeze(-1), projected, v)
        if m is not None:
            dp = m.unsqueeze(-1) * (v_new - v)  # zero off contact
            t = c.pose_tensors(x.dtype, x.device)[0]
            r = x.unsqueeze(0) - t.unsqueeze(1)  # [Bc, M, dim]
            J = -dp.sum(1)
            if dim == 2:
                L = -(r[..., 0] * dp[..., 1] - r[..., 1] * dp[..., 0]).sum(1, keepdim=True)
            else:
                L = -torch.cross(r.expand_as(dp), dp, dim=-1).sum(1)
            touched = torch.where(contact, m, torch.zeros_like(m)).sum(1, keepdim=True).detach()
            zeros = torch.zeros(B, 1, dtype=v.dtype, device=v.device)
            pad = lambda a, k: torch.cat([a] + [zeros] * (k - a.shape[1]), 1)  # noqa: E731
            rows.append(torch.cat((pad(J, 3), pad(L, 3), touched, zeros), 1))
        v = v_new
    return v, (torch.stack(rows, 1) if m is not None and rows else None)
