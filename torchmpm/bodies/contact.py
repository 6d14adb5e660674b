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

from ..colliders import Box, Capsule, Collider, MeshSDF, Sphere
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

    iterations: int = 8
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
    """The candidate contacts of one step, concatenated over the groups gathered: points, normals, gaps,
    the velocity of the static side, the two bodies' indices (``nb``: static), the friction, and each
    contact's slot in the step's full candidate list (the warm start's layout)."""

    def __init__(self):
        self.p, self.n, self.phi, self.v_other = [], [], [], []
        self.first, self.second, self.mu, self.slot = [], [], [], []

    def add(self, p, n, phi, v_other, first: int, second: int, mu: float, offset: int) -> None:
        B = p.shape[0]
        P = p.shape[1]
        self.p.append(p)
        self.n.append(n.expand(B, P, -1) if n.dim() == 1 or n.shape[0] != B else n)
        self.phi.append(phi.expand(B, P))
        self.v_other.append(v_other.expand(B, P, -1))
        self.first += [first] * P
        self.second += [second] * P
        self.mu += [mu] * P
        self.slot += list(range(offset, offset + P))


def _broadcast_batch(t: torch.Tensor, B: int) -> torch.Tensor:
    return t.expand(B, *t.shape[1:]) if t.shape[0] == 1 else t


def _n_support(shape: Collider) -> int:
    sup = _support_centres(shape)
    return 0 if sup is None else len(sup[0])


class PlaneSet:
    """The half-spaces of a step stacked for the cull: the walls (made once per scene, :func:`wall_planes`) and the
    step's half-space colliders.

    Attributes:
        planes: the :class:`Plane` values, in order (the candidate list's layout).
        normals: ``[P, dim]`` unit normals; offsets: ``[Bc, P]`` ``o . n`` per plane (``Bc`` 1 or the batch).
        moving: indices of the planes that move with a collider's velocity.
    """

    def __init__(self, planes: Sequence[Plane], dtype, device) -> None:
        self.planes = list(planes)
        if self.planes:
            self.normals = torch.stack([pl.normal.to(dtype) for pl in self.planes])
            Bs = {pl.origin.shape[0] for pl in self.planes}
            B = max(Bs)
            origins = torch.stack([pl.origin.to(dtype).expand(B, -1) for pl in self.planes], 1)  # [Bc, P, dim]
            self.offsets = (origins * self.normals).sum(-1)
        else:
            self.normals = self.offsets = torch.zeros(0, 0, dtype=dtype, device=device)
        self.moving = [i for i, pl in enumerate(self.planes) if pl.velocity is not None]

    def __len__(self) -> int:
        return len(self.planes)

    def extended(self, more: Sequence[Plane], dtype, device) -> "PlaneSet":
        """These planes followed by ``more`` (the same object when there are none)."""
        return self if not more else PlaneSet(self.planes + list(more), dtype, device)


def contact_slop(settings: ContactSettings, dx: float) -> float:
    """The gap within which a contact counts (world units): the settings' slop, or a hundredth of a cell."""
    return 0.01 * dx if settings.slop is None else float(settings.slop)


def plane_speeds(planes: PlaneSet, t: torch.Tensor) -> Optional[torch.Tensor]:
    """``[B, nb, P]`` the speed of each plane at each body's centre ``t`` ``[B, nb, dim]`` (the cull's), or None
    when every plane is at rest."""
    if not planes.moving:
        return None
    B, nb, _ = t.shape
    speed = torch.zeros(B, nb, len(planes), dtype=t.dtype, device=t.device)
    with torch.no_grad():
        for i in planes.moving:
            v_pl = torch.stack([_velocity_at(planes.planes[i].velocity, t[:, a].unsqueeze(1))[:, 0]
                                for a in range(nb)], 1)  # [B, nb, dim]
            speed[..., i] = v_pl.norm(dim=-1)
    return speed


def _group_sizes(body, settings: ContactSettings) -> Tuple[int, int]:
    """``(P, P_plane)``: a body's contact points against an obstacle or another body (its surface samples)
    and against a plane (those, or a sphere's / capsule's support points)."""
    P = len(body.contact_samples(settings.max_points, torch.float64, "cpu"))
    sup = _support_centres(body.shape)
    return P, P if sup is None else len(sup[0])


def candidate_count(bodies, n_planes: int, n_obstacles: int, settings: ContactSettings) -> int:
    """The length of a step's full candidate list (:func:`gather_contacts`'s layout: per body, each plane,
    each obstacle, each other body), the warm start's."""
    total = 0
    for body in bodies:
        P, P_plane = _group_sizes(body, settings)
        total += n_planes * P_plane + (n_obstacles + len(bodies) - 1) * P
    return total


def gather_contacts(bodies, state, planes: PlaneSet, obstacles: Sequence[Collider], settings: ContactSettings,
                    keep: List[List[bool]]) -> Tuple[_Contacts, int]:
    """The candidate contacts of the bodies at ``state`` that may touch within the step, and the length of
    the full candidate list.

    The full list has a fixed layout (per body: each plane, each obstacle, each other body), so a step's
    impulses warm-start the next. A group is gathered only where ``keep[a][g]`` (the cull,
    :func:`torchmpm.reference.rigid_body.contact_cull`: each plane, then each other body) says the body
    may touch it within the step; other obstacles are always gathered.
    """
    B, nb, dim = state.t.shape
    dtype, device = state.t.dtype, state.t.device
    P_n = len(planes)
    cs = _Contacts()
    offset = 0
    world = {}

    def points(a):
        if a not in world:
            world[a] = state.t[:, a].unsqueeze(1) + torch.einsum(
                "bij,pj->bpi", state.Q[:, a], bodies[a].contact_samples(settings.max_points, dtype, device))
        return world[a]

    for a, body in enumerate(bodies):
        P, P_plane = _group_sizes(body, settings)
        sup = _support_centres(body.shape)
        for i, pl in enumerate(planes.planes):
            if keep[a][i]:
                n = pl.normal.to(dtype)
                if sup is None:
                    pts = points(a)
                else:
                    cen = torch.as_tensor(sup[0], dtype=dtype, device=device)
                    pts = state.t[:, a].unsqueeze(1) + torch.einsum("bij,pj->bpi", state.Q[:, a], cen) - sup[1] * n
                phi = ((pts - _broadcast_batch(pl.origin.to(dtype), B).unsqueeze(1)) * n).sum(-1)
                v_o = torch.zeros_like(pts) if pl.velocity is None else _velocity_at(pl.velocity, pts)
                cs.add(pts, n, phi, v_o, a, nb, _pair_friction(body.contact_friction, pl.friction), offset)
            offset += P_plane
        for c in obstacles:
            X = points(a)
            t, Q, _, _ = c.pose_tensors(dtype, device)
            t, Q = _broadcast_batch(t, B), _broadcast_batch(Q, B)
            phi, n = c.distance_and_normal(X - t.unsqueeze(1), Q)
            cs.add(X, n, phi, _velocity_at(c, X), a, nb, _pair_friction(body.contact_friction, c.friction), offset)
            offset += P
        for b in range(nb):
            if b == a:
                continue
            if keep[a][P_n + b]:
                # Points of a against b's shape: the normal points out of b, pushing a along it.
                X = points(a)
                phi, n = bodies[b].shape.distance_and_normal(X - state.t[:, b].unsqueeze(1), state.Q[:, b])
                cs.add(X, n, phi, torch.zeros_like(X), a, b,
                       _pair_friction(body.contact_friction, bodies[b].contact_friction), offset)
            offset += P
    return cs, offset


def solve_contacts(bodies, state, u: torch.Tensor, h: torch.Tensor, M: torch.Tensor, Iinv, dt: float,
                   planes: PlaneSet, obstacles: Sequence[Collider], settings: ContactSettings, dx: float,
                   keep: List[List[bool]]) -> Tuple[torch.Tensor, torch.Tensor, Optional[torch.Tensor]]:
    """The velocities ``(u, h)`` after the contact impulses, and those impulses ``[B, Nc, 1 + dim]``
    (normal, tangential; None without candidates), the next step's warm start.

    Args:
        bodies: the :class:`~torchmpm.bodies.RigidBody` list; state: their state at the step's start
            (contact geometry); u: ``[B, nb, dim]`` and h: ``[B, nb, 1 or 3]`` the velocities and
            world angular momenta after the grid's impulses and gravity.
        M: ``[nb]``; Iinv: ``[B, nb, 1]`` (2D) or ``[B, nb, 3, 3]`` world inverse inertias, or a function
            giving them (called only when some contact is a candidate).
        planes, obstacles: walls / half-spaces (a :class:`PlaneSet`), and the other static or scripted colliders.
        keep: the contact cull's result (``keep[a][g]``, :func:`gather_contacts`;
            :func:`torchmpm.ops.body_op.body_update` gives it).
    """
    B, nb, dim = state.t.shape
    dtype, device = u.dtype, u.device
    slop = contact_slop(settings, dx)
    cs, n_full = gather_contacts(bodies, state, planes, obstacles, settings, keep)
    lam_full = torch.zeros(B, n_full, 1 + dim, dtype=dtype, device=device)
    if not cs.p:
        return u, h, lam_full
    if callable(Iinv):
        Iinv = Iinv()
    p = torch.cat(cs.p, 1)
    n = torch.cat(cs.n, 1)
    phi = torch.cat(cs.phi, 1)
    v_other = torch.cat(cs.v_other, 1)
    first = torch.tensor(cs.first, device=device)
    second = torch.tensor(cs.second, device=device)
    mu = torch.tensor(cs.mu, dtype=dtype, device=device)
    slot = torch.tensor(cs.slot, device=device)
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

    def response(r, Iinv_k, inv_mass):
        # K with dv = K P at a contact point r from a body's centre of mass, for an impulse P there:
        # K = I / M - [r]x Iinv [r]x (2D: I / M + (1 / I) (r_y, -r_x)(r_y, -r_x)^T).
        eye = torch.eye(dim, dtype=dtype, device=device)
        if dim == 2:
            q = torch.stack((r[..., 1], -r[..., 0]), -1)
            return inv_mass.view(1, -1, 1, 1) * eye + Iinv_k.unsqueeze(-1) * q.unsqueeze(-1) * q.unsqueeze(-2)
        z = torch.zeros_like(r[..., 0])
        X = torch.stack((torch.stack((z, -r[..., 2], r[..., 1]), -1), torch.stack((r[..., 2], z, -r[..., 0]), -1),
                         torch.stack((-r[..., 1], r[..., 0], z), -1)), -2)
        return inv_mass.view(1, -1, 1, 1) * eye - X @ Iinv_k @ X

    with torch.no_grad():
        vn0 = (velocities(u, h) * n).sum(-1)
        active = (phi + dt * torch.clamp(vn0, max=0.0)) <= slop
    # Only the contacts active somewhere in the batch take part (one host synchronisation).
    live = active.any(0).nonzero()[:, 0]
    if live.numel() == 0:
        return u, h, lam_full
    p, n, phi, v_other, active = p[:, live], n[:, live], phi[:, live], v_other[:, live], active[:, live]
    first, second, mu, slot = first[live], second[live], mu[live], slot[live]
    sticky, is_body, r_f, r_s = sticky[live], is_body[live], r_f[:, live], r_s[:, live]
    E_f, E_s, If, Is = E_f[live], E_s[live], If[:, live], Is[:, live]
    E_fs, E_ang = E_f - E_s, torch.cat((E_f, -E_s), 0)
    with torch.no_grad():
        act = active.to(dtype)
        count = torch.einsum("bc,cn->bn", act, E_f) + torch.einsum("bc,cn->bn", act, E_s)  # [B, nb]
        count_e = torch.cat((count, torch.ones_like(count[:, :1])), 1).clamp(min=1.0)
    split_f, split_s = count_e[:, first], torch.where(is_body.view(1, -1), count_e[:, second],
                                                      torch.zeros_like(count_e[:, second]))
    beta = float(settings.baumgarte)
    bias = torch.where(phi > 0, -phi / dt, -beta * phi / dt)
    # The contact's response to its own impulse, each body's share split over its n contacts: 1 / k(d)
    # is the effective mass along a unit direction d, k(d) = d^T K d.
    K = (split_f[..., None, None] * response(r_f, If, inv_m[first])
         + split_s[..., None, None] * response(r_s, Is, inv_m[second]))
    k_n = (n.unsqueeze(-2) @ K @ n.unsqueeze(-1))[..., 0, 0]
    tiny = 1e-30 if dtype == torch.float64 else 1e-20
    big = torch.finfo(dtype).max  # a sticky pair's cap, finite in float32 too (never used: sticky takes lt_norm)

    def apply(P, u, h):
        # +P on each contact's first body at p, -P on its second.
        u = u + torch.einsum("bcd,cn->bnd", P, E_fs) * (1.0 / M).view(1, -1, 1)
        h = h + torch.einsum("bcd,cn->bnd", torch.cat((cross(r_f, P), cross(r_s, P)), 1), E_ang)
        return u, h

    lam_n = torch.zeros_like(phi)
    lam_t = torch.zeros_like(p)
    warm = state.contact
    if warm is not None and tuple(warm.shape) == (B, n_full, 1 + dim):
        warm = warm[:, slot]
        # The last step's impulses of the contacts still active, inside the friction cone of the
        # present normals, applied first (a warm start; the candidate list is the same each step
        # while the scene's bodies and colliders are).
        lam_n = torch.clamp(warm[..., 0], min=0.0) * act
        lt = warm[..., 1:] - (warm[..., 1:] * n).sum(-1, keepdim=True) * n
        lt_norm = torch.sqrt((lt * lt).sum(-1) + tiny)
        cap = torch.where(sticky, lt_norm, mu.clamp(max=big) * lam_n)
        lam_t = lt * (torch.clamp(cap / lt_norm, max=1.0) * act).unsqueeze(-1)
        u, h = apply(lam_n.unsqueeze(-1) * n + lam_t, u, h)
    for _ in range(int(settings.iterations)):
        vrel = velocities(u, h)
        vn = (vrel * n).sum(-1)
        ln_new = torch.clamp(lam_n + (bias - vn) / k_n, min=0.0) * act
        d_ln = ln_new - lam_n
        lam_n = ln_new
        vt = vrel - vn.unsqueeze(-1) * n
        vt_norm = torch.sqrt((vt * vt).sum(-1) + tiny)
        t_hat = vt / vt_norm.unsqueeze(-1)
        k_t = (t_hat.unsqueeze(-2) @ K @ t_hat.unsqueeze(-1))[..., 0, 0]
        # No slip (|t_hat| ~ 0, so k_t ~ 0): any positive k does, and never 0 / 0.
        k_t = torch.where((t_hat * t_hat).sum(-1) > 0.25, k_t, k_n)
        lt_try = lam_t - vt / k_t.unsqueeze(-1)
        lt_norm = torch.sqrt((lt_try * lt_try).sum(-1) + tiny)
        cap = torch.where(sticky, lt_norm, mu.clamp(max=big) * ln_new)
        lt_new = lt_try * (torch.clamp(cap / lt_norm, max=1.0) * act).unsqueeze(-1)
        d_lt = lt_new - lam_t
        lam_t = lt_new
        u, h = apply(d_ln.unsqueeze(-1) * n + d_lt, u, h)
    return u, h, lam_full.index_copy(1, slot, torch.cat((lam_n.unsqueeze(-1), lam_t), -1))
