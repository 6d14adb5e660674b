"""Newton-Euler integration of free bodies from the impulses of a step (docs/physics.md, "Free rigid bodies").

Semi-implicit Euler: the velocities first (the grid's impulse ``J``, ``L`` and gravity,
then the contact impulses of :mod:`torchmpm.bodies.contact`), the pose from the new
velocities. In 3D the world angular momentum ``h = Q I_b Q^T w`` is what the impulses
change, so a spinning body keeps its angular momentum exactly whatever its inertia.
Plain PyTorch on ``[B, nb, ...]`` tensors: autograd differentiates it.
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import torch

from ..colliders.rotations import rodrigues, rotation_2d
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
    return (state.Q @ I_b @ state.Q.transpose(-1, -2) @ state.w.unsqueeze(-1)).squeeze(-1)


def velocity_update(state: BodyState, J: torch.Tensor, L: torch.Tensor, M: torch.Tensor, I_b: torch.Tensor,
                    dt: float, gravity: Sequence[float],
                    I_iso: Optional[torch.Tensor] = None) -> Tuple[torch.Tensor, torch.Tensor]:
    """``(u*, h*)`` after the grid's impulses: ``u* = u + J / M + dt g``, ``h* = h + L``.

    Args:
        state: the bodies' state at the start of the step.
        J: ``[B, nb, dim]``; L: ``[B, nb, 1 or 3]`` (about each centre of mass).
        M: ``[nb]`` masses; I_b: ``[nb, 1]`` (2D) or ``[nb, 3, 3]`` body-frame inertias.
        gravity: ``dim`` numbers, or the tensor ``dt g`` ``[dim]`` itself (made once per rollout).
        I_iso: 3D, ``[nb, 1]`` when every ``I_b`` is that multiple of the identity: then ``h = I w``.
    """
    if isinstance(gravity, torch.Tensor):
        dt_g = gravity  # dt g, made by the caller once
    else:
        dt_g = dt * torch.as_tensor(list(gravity), dtype=state.u.dtype, device=state.u.device)
    u = state.u + J / M.view(1, -1, 1) + dt_g
    h = (I_iso * state.w if I_iso is not None else angular_momentum(state, I_b)) + L
    return u, h




def position_update(state: BodyState, u: torch.Tensor, h: torch.Tensor, I_b_inv: torch.Tensor, dt: float,
                    contact: Optional[torch.Tensor] = None, Iinv: Optional[torch.Tensor] = None,
                    I_iso_inv: Optional[torch.Tensor] = None) -> BodyState:
    """The new state from the new velocities: ``t' = t + dt u'``, ``Q' = rot(dt w*) Q`` with
    ``w* = Q I_b^-1 Q^T h'``, and ``w' = Q' I_b^-1 Q'^T h'`` (2D: ``w' = h' / I``); ``I_b_inv`` from
    :func:`inverse_inertia`; ``Iinv``: ``Q I_b^-1 Q^T`` at the state's ``Q`` when the caller has it (3D);
    ``I_iso_inv``: ``[nb, 1]``, 3D bodies of isotropic inertia, for which ``w' = w* = h' / I``."""
    t = state.t + dt * u
    if state.dim == 2:
        w = h * I_b_inv
        Q = rotation_2d(dt * w[..., 0]).to(state.Q.dtype) @ state.Q
        return BodyState(t, Q, u, w, contact)
    if I_iso_inv is not None:
        w = h * I_iso_inv
        return BodyState(t, rodrigues(dt * w) @ state.Q, u, w, contact)
    if Iinv is None:
        Iinv = world_inverse_inertia(state.Q, I_b_inv)
    w_star = apply_inverse_inertia(Iinv, h)
    Q = rodrigues(dt * w_star) @ state.Q
    w = apply_inverse_inertia(world_inverse_inertia(Q, I_b_inv), h)
    return BodyState(t, Q, u, w, contact)
