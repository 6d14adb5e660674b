"""Contact of free bodies with the walls, the static colliders and each other (docs/physics.md,
"Free rigid bodies: contact").

After the grid's impulses and gravity have given each body its new velocity, and before
the pose moves, velocity-level contact impulses keep the bodies out of the walls, the
other colliders and each other:

- Contact points: a body's surface samples (a box's corners and edge points, points on a
  sphere or capsule, a mesh's vertices) tested against the other side's signed distance;
  against a half-space (a wall, a floor) a sphere or capsule uses its exact support point.
  Between two bodies both sets are tested, each against the other's shape.
- A contact ``j`` with gap ``phi_j`` and unit normal ``n_j`` (out of the other side) asks
  the relative normal velocity ``v_n`` to reach ``b_j = -phi_j / dt`` where ``phi_j > 0``
  (the gap may close within the step, no further) and ``b_j = -beta phi_j / dt`` where it is
  negative (a fraction ``beta`` of a penetration is removed per step). Contacts that stay
  farther than ``slop`` apart after a step at the current velocity are inactive.
- Impulses by projected Jacobi iterations with mass splitting (each of a body's ``n``
  active contacts sees ``M / n`` and ``I / n``), a fixed number of them, in a fixed order:
  the normal impulse accumulates clamped to ``>= 0``, the tangential one to
  ``|lambda_t| <= c lambda_n`` (Coulomb, ``c = inf`` sticky). Each contact's impulse acts
  on both bodies at the same world point, equal and opposite, so linear and angular
  momentum are conserved exactly between bodies.

Plain PyTorch: autograd differentiates it (the active set and the clamps are piecewise
constant / linear).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np
import torch

from ..colliders import Box, Capsule, Collider, HalfSpace, MeshSDF, Sphere
from .dynamics import angular_cross, apply_inverse_inertia, cross


@dataclass(frozen=True)
class ContactSettings:
    """How body contacts are solved.

    Attributes:
        iterations: projected Jacobi iterations per step.
        baumgarte: fraction of a penetration removed per step (0..1).
        slop: a contact counts when its gap after a step at the current velocity is at most
            this (world units); None: a hundredth of a grid cell.
        max_points: at most this many surface samples of a mesh body (its vertices, evenly
            thinned).
    """

    iterations: int = 12
    baumgarte: float = 0.2
    slop: Optional[float] = None
    max_points: int = 400

    def __post_init__(self):
        if int(self.iterations) < 1:
            raise ValueError(f"ContactSettings.iterations must be >= 1, got {self.iterations!r}")
        if not 0.0 <= float(self.baumgarte) <= 1.0:
            raise ValueError(f"ContactSettings.baumgarte must be in [0, 1], got {self.baumgarte!r}")
        if self.slop is not None and not float(self.slop) >= 0:
            raise ValueError(f"ContactSettings.slop must be >= 0, got {self.slop!r}")


def _circle(n: int) -> np.ndarray:
    a = 2 * math.pi * (np.arange(n) + 0.5) / n
    return np.stack((np.cos(a), np.sin(a)), 1)


def _fibonacci(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(1 - z * z)
    a = math.pi * (3 - math.sqrt(5)) * i
    return np.stack((r * np.cos(a), r * np.sin(a), z), 1)


def surface_samples(shape: Collider, max_points: int = 400) -> np.ndarray:
    """``[P, dim]`` contact sample points on the surface of a body's shape, in its frame."""
    d = shape.dim
    if isinstance(shape, Sphere):
        return shape.radius * (_circle(48) if d == 2 else _fibonacci(160))
    if isinstance(shape, Box):
        h = np.asarray(shape.half_extents, np.float64)
        corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * d, indexing="ij")).reshape(d, -1).T
        pts = [corners * h]
        f = np.array([-0.5, 0.0, 0.5])
        for axis in range(d):  # points along each edge (the edges run along `axis`)
            others = [k for k in range(d) if k != axis]
            for signs in np.array(np.meshgrid(*[[-1.0, 1.0]] * (d - 1), indexing="ij")).reshape(d - 1, -1).T:
                e = np.zeros((len(f), d))
                e[:, axis] = f * h[axis]
                for k, s in zip(others, signs):
                    e[:, k] = s * h[k]
                pts.append(e)
        return np.concatenate(pts)
    if isinstance(shape, Capsule):
        a = np.asarray(shape.half_axis, np.float64)
        r = shape.radius
        ball = r * (_circle(32) if d == 2 else _fibonacci(96))
        f = np.linspace(-1, 1, 7)[:, None]
        line = f * a
        side = (ball[:, None, :] + line[None, :, :]).reshape(-1, d)
        return np.concatenate((ball + a, ball - a, side))
    if isinstance(shape, MeshSDF):
        v = np.asarray(shape.mesh.vertices, np.float64)
        if len(v) > max_points:
            v = v[np.linspace(0, len(v) - 1, max_points).astype(np.int64)]
        return v
    raise ValueError(f"no contact samples for a {type(shape).__name__} body")


def _support_centres(shape: Collider) -> Optional[Tuple[np.ndarray, float]]:
    """``(centres [k, dim], radius)`` of the balls whose hull a sphere / capsule is (exact half-space
    contact), else None."""
    if isinstance(shape, Sphere):
        return np.zeros((1, shape.dim)), shape.radius
    if isinstance(shape, Capsule):
        a = np.asarray(shape.half_axis, np.float64)
        return np.stack((a, -a)), shape.radius
    return None


@dataclass
class Plane:
    """A half-space obstacle ``(x - o) . n >= 0`` is outside: a wall or a static half-space collider."""

    origin: torch.Tensor  # [Bc, dim]
    normal: torch.Tensor  # [dim]
    friction: float
    velocity: Optional[Collider] = None  # the collider whose velocity the plane moves with (None: at rest)


def wall_planes(dx: float, grid_res: Sequence[int], bound: int, friction: float, dtype, device) -> List[Plane]:
    """The domain walls as half-spaces: ``x_d >= bound dx`` and ``x_d <= (R_d - 1 - bound) dx`` per axis."""
    out = []
    dim = len(grid_res)
    for d in range(dim):
        for sign, coord in ((1.0, bound * dx), (-1.0, (grid_res[d] - 1 - bound) * dx)):
            n = torch.zeros(dim, dtype=dtype, device=device)
            n[d] = sign
            o = torch.zeros(1, dim, dtype=dtype, device=device)
            o[0, d] = coord
            out.append(Plane(o, n, float(friction)))
    return out


def _velocity_at(c: Collider, p: torch.Tensor) -> torch.Tensor:
    t, _, u, w = c.pose_tensors(p.dtype, p.device)
    r = p - t.unsqueeze(1)
    w = w.view(-1, 1, 1) if c.dim == 2 else w.unsqueeze(1)
    return u.unsqueeze(1) + angular_cross(w, r)


def _pair_friction(a: float, b: float) -> float:
    return min(a, b)


class _Contacts:
    """The candidate contacts of one step, concatenated over groups: points, normals, gaps, the
    velocity of the static side, the two bodies' indices (``nb``: static) and the friction."""

    def __init__(self):
        self.p, self.n, self.phi, self.v_other = [], [], [], []
        self.first, self.second, self.mu = [], [], []

    def add(self, p, n, phi, v_other, first: int, second: int, mu: float) -> None:
        B = p.shape[0]
        P = p.shape[1]
        self.p.append(p)
        self.n.append(n.expand(B, P, -1) if n.dim() == 1 or n.shape[0] != B else n)
        self.phi.append(phi.expand(B, P))
        self.v_other.append(v_other.expand(B, P, -1))
        self.first += [first] * P
        self.second += [second] * P
        self.mu += [mu] * P


def _broadcast_batch(t: torch.Tensor, B: int) -> torch.Tensor:
    return t.expand(B, *t.shape[1:]) if t.shape[0] == 1 else t


def gather_contacts(bodies, state, planes: Sequence[Plane], obstacles: Sequence[Collider],
                    settings: ContactSettings) -> _Contacts:
    """Every candidate contact of the bodies at ``state`` (see the module docstring)."""
    B, nb, dim = state.t.shape
    dtype, device = state.t.dtype, state.t.device
    cs = _Contacts()
    world = []
    for a, body in enumerate(bodies):
        local = torch.as_tensor(surface_samples(body.shape, settings.max_points), dtype=dtype, device=device)
        X = state.t[:, a].unsqueeze(1) + torch.einsum("bij,pj->bpi", state.Q[:, a], local)  # [B, P, dim]
        world.append(X)
        sup = _support_centres(body.shape)
        for pl in planes:
            n = pl.normal.to(dtype)
            if sup is None:
                pts = X
            else:
                cen = torch.as_tensor(sup[0], dtype=dtype, device=device)
                pts = state.t[:, a].unsqueeze(1) + torch.einsum("bij,pj->bpi", state.Q[:, a], cen) - sup[1] * n
            phi = ((pts - _broadcast_batch(pl.origin.to(dtype), B).unsqueeze(1)) * n).sum(-1)
            v_o = torch.zeros_like(pts) if pl.velocity is None else _velocity_at(pl.velocity, pts)
            cs.add(pts, n, phi, v_o, a, nb, _pair_friction(body.contact_friction, pl.friction))
        for c in obstacles:
            t, Q, _, _ = c.pose_tensors(dtype, device)
            t, Q = _broadcast_batch(t, B), _broadcast_batch(Q, B)
            phi, n = c.distance_and_normal(X - t.unsqueeze(1), Q)
            cs.add(X, n, phi, _velocity_at(c, X), a, nb, _pair_friction(body.contact_friction, c.friction))
    for a in range(nb):
        for b in range(nb):
            if a == b:
                continue
            # Points of a against b's shape: the normal points out of b, pushing a along it.
            sb = bodies[b].shape
            phi, n = sb.distance_and_normal(world[a] - state.t[:, b].unsqueeze(1), state.Q[:, b])
            cs.add(world[a], n, phi, torch.zeros_like(world[a]), a, b,
                   _pair_friction(bodies[a].contact_friction, bodies[b].contact_friction))
    return cs


def solve_contacts(bodies, state, u: torch.Tensor, h: torch.Tensor, M: torch.Tensor, Iinv: torch.Tensor, dt: float,
                   planes: Sequence[Plane], obstacles: Sequence[Collider], settings: ContactSettings,
                   dx: float) -> Tuple[torch.Tensor, torch.Tensor]:
    """The velocities ``(u, h)`` after the contact impulses.

    Args:
        bodies: the :class:`~torchmpm.bodies.RigidBody` list; state: their state at the step's start
            (contact geometry); u: ``[B, nb, dim]`` and h: ``[B, nb, 1 or 3]`` the velocities and
            world angular momenta after the grid's impulses and gravity.
        M: ``[nb]``; Iinv: ``[B, nb, 1]`` (2D) or ``[B, nb, 3, 3]`` world inverse inertias.
        planes, obstacles: walls / half-spaces, and the other static or scripted colliders.
    """
    B, nb, dim = state.t.shape
    cs = gather_contacts(bodies, state, planes, obstacles, settings)
    if not cs.p:
        return u, h
    dtype, device = u.dtype, u.device
    p = torch.cat(cs.p, 1)
    n = torch.cat(cs.n, 1)
    phi = torch.cat(cs.phi, 1)
    v_other = torch.cat(cs.v_other, 1)
    first = torch.tensor(cs.first, device=device)
    second = torch.tensor(cs.second, device=device)
    mu = torch.tensor(cs.mu, dtype=dtype, device=device)
    sticky = torch.isinf(mu)
    E_f = torch.nn.functional.one_hot(first, nb + 1).to(dtype)[:, :nb]  # [Nc, nb]
    E_s = torch.nn.functional.one_hot(second, nb + 1).to(dtype)[:, :nb]
    is_body = second < nb
    zero_t = torch.zeros(B, 1, dim, dtype=dtype, device=device)
    t_ext = torch.cat((state.t, zero_t), 1)
    r_f = p - t_ext[:, first]
    r_s = torch.where(is_body.view(1, -1, 1), p - t_ext[:, second], torch.zeros_like(p))
    inv_m = torch.cat((1.0 / M, M.new_zeros(1)))
    Iinv_ext = torch.cat((Iinv, torch.zeros_like(Iinv[:, :1])), 1)
    If, Is = Iinv_ext[:, first], Iinv_ext[:, second]

    def velocities(u, h):
        w = apply_inverse_inertia(Iinv, h)
        u_e = torch.cat((u, torch.zeros_like(u[:, :1])), 1)
        w_e = torch.cat((w, torch.zeros_like(w[:, :1])), 1)
        vf = u_e[:, first] + angular_cross(w_e[:, first], r_f)
        vs = u_e[:, second] + angular_cross(w_e[:, second], r_s) + v_other
        return vf - vs

    def eff(d, split_f, split_s):
        # k(d) = n_f (1/M_f + (r_f x d) . I_f^-1 (r_f x d)) + n_s (...) (zero for a static side).
        cf, cq = cross(r_f, d), cross(r_s, d)
        kf = inv_m[first] + (cf * apply_inverse_inertia(If, cf)).sum(-1)
        ks = inv_m[second] + (cq * apply_inverse_inertia(Is, cq)).sum(-1)
        return split_f * kf + split_s * ks

    slop = 0.01 * dx if settings.slop is None else float(settings.slop)
    with torch.no_grad():
        vn0 = (velocities(u, h) * n).sum(-1)
        active = (phi + dt * torch.clamp(vn0, max=0.0)) <= slop
        act = active.to(dtype)
        count = torch.einsum("bc,cn->bn", act, E_f) + torch.einsum("bc,cn->bn", act, E_s)  # [B, nb]
        count_e = torch.cat((count, torch.ones_like(count[:, :1])), 1).clamp(min=1.0)
    if not bool(active.any()):
        return u, h
    split_f, split_s = count_e[:, first], torch.where(is_body.view(1, -1), count_e[:, second],
                                                      torch.zeros_like(count_e[:, second]))
    beta = float(settings.baumgarte)
    bias = torch.where(phi > 0, -phi / dt, -beta * phi / dt)
    k_n = eff(n, split_f, split_s)
    lam_n = torch.zeros_like(phi)
    lam_t = torch.zeros_like(p)
    tiny = 1e-30 if dtype == torch.float64 else 1e-20
    for _ in range(int(settings.iterations)):
        vrel = velocities(u, h)
        vn = (vrel * n).sum(-1)
        ln_new = torch.clamp(lam_n + (bias - vn) / k_n, min=0.0) * act
        d_ln = ln_new - lam_n
        lam_n = ln_new
        vt = vrel - vn.unsqueeze(-1) * n
        vt_norm = torch.sqrt((vt * vt).sum(-1) + tiny)
        k_t = eff(vt / vt_norm.unsqueeze(-1), split_f, split_s)
        lt_try = lam_t - vt / k_t.unsqueeze(-1)
        lt_norm = torch.sqrt((lt_try * lt_try).sum(-1) + tiny)
        cap = torch.where(sticky, lt_norm, mu.clamp(max=1e300) * ln_new)
        lt_new = lt_try * (torch.clamp(cap / lt_norm, max=1.0) * act).unsqueeze(-1)
        d_lt = lt_new - lam_t
        lam_t = lt_new
        P = d_ln.unsqueeze(-1) * n + d_lt  # [B, Nc, dim], on the first body; minus on the second
        dL_f, dL_s = cross(r_f, P), cross(r_s, P)
        u = u + (torch.einsum("bcd,cn->bnd", P, E_f) - torch.einsum("bcd,cn->bnd", P, E_s)) * (1.0 / M).view(1, -1, 1)
        h = h + torch.einsum("bcd,cn->bnd", dL_f, E_f) - torch.einsum("bcd,cn->bnd", dL_s, E_s)
    return u, h
