"""Newton-Euler integration of free bodies from the impulses of a step (docs/physics.md, "Free rigid bodies").

Semi-implicit Euler: the velocities first (the grid's impulse ``J``, ``L`` and gravity,
by :func:`torchmpm.ops.body_op.body_velocity_update`; then the contact impulses of
:mod:`torchmpm.bodies.contact`), the pose from the new velocities. In 3D the world angular momentum ``h = Q I_b Q^T w`` is what the impulses
change, so a spinning body keeps its angular momentum exactly whatever its inertia.
The velocity and pose updates are ops with hand-written backwards, or their references
(:mod:`torchmpm.ops.body_op`, :mod:`torchmpm.reference.rigid_body`); the helpers here are plain
PyTorch, differentiated by autograd.
"""
from __future__ import annotations

from typing import Optional

import torch

from ..ops.body_op import body_pose_update
from ..reference.rigid_body import world_angular_momentum
from .state import BodyState


def cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a x b`` over the last axis (broadcast): 2D the scalar ``a_x b_y - a_y b_x`` ``[..., 1]``, 3D ``[..., 3]``."""
    a, b = torch.broadcast_tensors(a, b)
    if a.shape[-1] == 2:
        return (a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]).unsqueeze(-1)
    return torch.cross(a, b, dim=-1)


def angular_cross(w: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    """``w x r``: 2D ``w (-r_y, r_x)`` for ``w`` ``[..., 1]``, 3D the cross product."""
    if r.shape[-1] == 2:
        return w * torch.stack((-r[..., 1], r[..., 0]), -1)
    return torch.cross(w.expand_as(r), r, dim=-1)


def inverse_inertia(I_b: torch.Tensor) -> torch.Tensor:
    """The body-frame ``I_b^-1``: 2D ``1 / I`` ``[nb, 1]``, 3D ``[nb, 3, 3]``."""
    return 1.0 / I_b if I_b.shape[-1] == 1 else torch.linalg.inv(I_b)


def world_inverse_inertia(Q: torch.Tensor, I_b_inv: torch.Tensor) -> torch.Tensor:
    """``Q I_b^-1 Q^T`` from the body-frame inverse (:func:`inverse_inertia`): 2D ``1 / I`` ``[..., 1]``; 3D
    ``[..., 3, 3]`` (``I_b_inv`` ``[nb, 3, 3]``, ``Q`` ``[B, nb, 3, 3]``)."""
    if Q.shape[-1] == 2:
        return I_b_inv
    return Q @ I_b_inv @ Q.transpose(-1, -2)


def apply_inverse_inertia(Iinv: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """``Iinv h`` (2D: a product of scalars)."""
    return Iinv * h if h.shape[-1] == 1 else (Iinv @ h.unsqueeze(-1)).squeeze(-1)


def angular_momentum(state: BodyState, I_b: torch.Tensor) -> torch.Tensor:
    """The world angular momentum about each centre of mass, ``h = Q I_b Q^T w`` (2D: ``I w``)."""
    if state.dim == 2:
        return I_b * state.w
    return world_angular_momentum(state.Q, I_b, state.w)


def position_update(state: BodyState, u: torch.Tensor, h: torch.Tensor, inv_inertia: torch.Tensor, dt: float,
                    contact: Optional[torch.Tensor] = None, native: bool = True) -> BodyState:
    """The new state from the new velocities: ``t' = t + dt u'``, ``Q' = rot(dt w*) Q`` with
    ``w* = Q I_b^-1 Q^T h'``, and ``w' = Q' I_b^-1 Q'^T h'`` (2D and 3D bodies of isotropic inertia:
    ``w' = w* = I^-1 h'``), by :func:`torchmpm.ops.body_op.body_pose_update` (the compiled op, or with
    ``native`` False the reference).

    Args:
        state: the bodies' state at the step's start; u, h: ``[B, nb, dim]``, ``[B, nb, 1 or 3]`` the
            new velocities and world angular momenta.
        inv_inertia: ``[nb, 1]`` (2D, or 3D isotropic: the inverse of that multiple of the identity) or
            ``[nb, 3, 3]`` body-frame inverse inertias (:func:`inverse_inertia`).
        contact: the step's contact impulses, kept as the next step's warm start.
    """
    t, Q, w = body_pose_update(state.t, state.Q, u, h, inv_inertia, dt, native=native)
    return BodyState(t, Q, u, w, contact)
