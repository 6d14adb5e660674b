"""The free bodies of a scene and the coupled step: particles and bodies advanced together.

docs/physics.md, "Free rigid bodies". Per step: the bodies enter the step as colliders
at their current pose and velocity (after the scene's other colliders, in their order);
the step returns the impulse each received from the grid; the bodies' velocities take
that impulse and gravity, then the contact impulses against the walls, the static
colliders and each other; then their poses move.
"""
from __future__ import annotations

import copy
import math
import warnings
from typing import List, NamedTuple, Optional, Sequence, Tuple

import torch

from ..colliders import Box, Capsule, Collider, HalfSpace, PackedColliders, SDFGrid, Sphere, pack_colliders
from ..colliders.packing import packed_rows, row_constants
from .body import RigidBody
from ..ops.body_op import body_update
from .contact import (ContactSettings, Plane, PlaneSet, candidate_count, contact_slop, plane_speeds, solve_contacts,
                      wall_planes)
from .dynamics import inverse_inertia, position_update, world_inverse_inertia
from .state import BodyState

#: A body lighter than this many times the grid mass it touches in a step is warned about: the
#: exchange treats the body as kinematic within a step.
MASS_RATIO_WARNING = 10.0


class LightBodyWarning(UserWarning):
    """A free body is light against the grid mass it touches: the exchange may gain energy."""


def _is_multiple_of_identity(S: torch.Tensor) -> bool:
    return bool(torch.equal(S, S[0, 0] * torch.eye(S.shape[0], dtype=S.dtype)))


class BodyConstants(NamedTuple):
    """What the per-step body update reads of the bodies and does not change: made once per rollout
    (:meth:`RigidBodies.constants`).

    Attributes:
        M: ``[nb]`` masses.
        I_b: ``[nb, 1]`` (2D) or ``[nb, 3, 3]`` (3D) body-frame inertias; I_b_inv: their inverses.
        radius: ``[nb]`` each body's bounding radius (the largest distance of a contact sample from its
            centre of mass), for the contact cull.
    """

    M: torch.Tensor
    I_b: torch.Tensor
    I_b_inv: torch.Tensor
    radius: torch.Tensor
    #: 3D bodies whose inertia is a multiple of the identity (spheres, cubes): ``[nb, 1]`` those multiples and
    #: their inverses, with which ``h = I w`` whatever the rotation (no product with ``Q`` per step); else None.
    I_iso: Optional[torch.Tensor] = None
    I_iso_inv: Optional[torch.Tensor] = None

    @staticmethod
    def of(bodies: "RigidBodies", dtype: torch.dtype, device) -> "BodyConstants":
        I_b = bodies.inertias(dtype, device)
        radius = torch.tensor([b.bounding_radius(bodies.contact.max_points) for b in bodies.bodies], dtype=dtype,
                              device=device)
        iso = iso_inv = None
        if bodies.isotropic:
            iso = I_b[:, 0, :1]
            iso_inv = 1.0 / iso
        return BodyConstants(bodies.masses(dtype, device), I_b, inverse_inertia(I_b), radius, iso, iso_inv)


class RigidBodies:
    """The free rigid bodies of a scene.

    Args:
        bodies: :class:`RigidBody` values (one dimension for all).
        contact: how contacts between bodies, walls and colliders are solved.
        warn_light: warn (:class:`LightBodyWarning`) when a body's mass is below
            ``MASS_RATIO_WARNING`` times the grid mass it touched in a step.
        grid_skin: how far (in grid cells) the bodies reach beyond their surface in the
            exchange with the grid: their outline as the grid sees it is the shape grown by
            ``grid_skin * dx`` (a sphere's or capsule's radius, a box's half extents, a sampled
            distance lowered). 0 (the default) is the scheme of docs/physics.md; the particles
            next to a body reach about a cell into its outline and the body carries the fluid
            mass they put on its nodes, so a floating body sits about a cell too deep; 0.5
            brings its depth within 5% of Archimedes' once it is 10 cells in radius
            (docs/benchmarks.md, "Free rigid bodies"). Mass, inertia and the contact with
            walls, colliders and bodies always use the true shape.
    """

    def __init__(self, bodies: Sequence[RigidBody], *, contact: ContactSettings = ContactSettings(),
                 warn_light: bool = True, grid_skin: float = 0.0) -> None:
        bodies = list(bodies)
        if not bodies:
            raise ValueError("RigidBodies needs at least one RigidBody")
        for b in bodies:
            if not isinstance(b, RigidBody):
                raise TypeError(f"RigidBodies takes RigidBody values, got {type(b).__name__}")
        dims = {b.dim for b in bodies}
        if len(dims) > 1:
            raise ValueError(f"RigidBodies: bodies of different dimensions {sorted(dims)}")
        self.bodies = bodies
        self.dim = dims.pop()
        self.contact = contact
        self.warn_light = warn_light
        if not (isinstance(grid_skin, (int, float)) and math.isfinite(grid_skin) and grid_skin >= 0):
            raise ValueError(f"RigidBodies: grid_skin must be a finite number of cells >= 0, got {grid_skin!r}")
        self.grid_skin = float(grid_skin)
        self._grown: dict = {}
        self._constants: dict = {}  # (dtype, device) -> (key, BodyConstants, the tensors of the key)
        self._walls: dict = {}  # per scene and dtype: the walls as planes, dt g, the warm start without contacts
        self._rows: dict = {}  # the bodies' packed-row constants, per dtype, device and dx
        # 3D, every body's inertia from its shape and a multiple of the identity (a sphere, a cube): a fact of the
        # shapes, decided once (not a read-back of the possibly learnable mass per step).
        self.isotropic = self.dim == 3 and all(b.inertia is None and _is_multiple_of_identity(b._unit_second_moment)
                                               for b in bodies)

    def __len__(self) -> int:
        return len(self.bodies)

    def masses(self, dtype: torch.dtype, device) -> torch.Tensor:
        """``[nb]`` masses."""
        return torch.stack([b.mass_tensor(dtype, device) for b in self.bodies])

    def inertias(self, dtype: torch.dtype, device) -> torch.Tensor:
        """``[nb, 1]`` (2D) or ``[nb, 3, 3]`` (3D) body-frame inertias."""
        return torch.stack([b.inertia_tensor(dtype, device) for b in self.bodies])

    def initial_state(self, batch_size: int = 1, dtype: torch.dtype = torch.float64, device=None) -> BodyState:
        """The bodies' state from their shapes' poses and velocities, repeated over ``batch_size``."""
        t, Q, u, w = [], [], [], []
        for b in self.bodies:
            bt, bQ, bu, bw = b.shape.pose_tensors(dtype, device or "cpu")
            t.append(bt[0])
            Q.append(bQ[0])
            u.append(bu[0])
            w.append(bw[0].reshape(-1))
        rep = lambda xs: torch.stack(xs).unsqueeze(0).expand(batch_size, *torch.stack(xs).shape)  # noqa: E731
        return BodyState(rep(t), rep(Q), rep(u), rep(w))

    def check_state(self, state: BodyState, like: Optional[torch.Tensor] = None, name: str = "body state") -> None:
        """A ValueError (TypeError for dtypes) unless ``state`` has these bodies' shapes, and with ``like``
        (the particles' ``x``, ``[B, N, dim]``) its batch size, dtype and device.

        Each message names the field (``name.t`` ...), the shape or value found and the one expected.
        """
        nb, d = len(self.bodies), self.dim
        W = 1 if d == 2 else 3
        want = {"t": (nb, d), "Q": (nb, d, d), "u": (nb, d), "w": (nb, W)}
        if not isinstance(state, BodyState):
            raise TypeError(f"{name} must be a torchmpm.bodies.BodyState, got {type(state).__name__}")
        B = state.t.shape[0] if isinstance(state.t, torch.Tensor) and state.t.dim() else None
        for field, tail in want.items():
            v = getattr(state, field)
            if not isinstance(v, torch.Tensor) or v.dim() != len(tail) + 1 or tuple(v.shape[1:]) != tail \
                    or v.shape[0] != B:
                raise ValueError(f"{name}.{field} must have shape [B, {', '.join(map(str, tail))}] ({nb} "
                                 f"{'body' if nb == 1 else 'bodies'} in {d}D, B the batch"
                                 f"{'' if B is None else f' = {B}'}), got "
                                 f"{list(v.shape) if isinstance(v, torch.Tensor) else type(v).__name__}")
        if state.contact is not None and (not isinstance(state.contact, torch.Tensor) or state.contact.dim() != 3
                                          or state.contact.shape[0] != B or state.contact.shape[2] != 1 + d):
            raise ValueError(f"{name}.contact must be None or have shape [{B}, Nc, {1 + d}], got "
                             f"{list(state.contact.shape) if isinstance(state.contact, torch.Tensor) else state.contact!r}")
        if like is None:
            return
        if B != like.shape[0]:
            raise ValueError(f"{name} has batch {B} but the particles have {like.shape[0]}: give the bodies one "
                             f"state per scene (RigidBodies.initial_state({like.shape[0]}))")
        for field in ("t", "Q", "u", "w", "contact"):
            v = getattr(state, field)
            if v is None:
                continue
            if v.dtype != like.dtype:
                raise TypeError(f"{name}.{field} has dtype {v.dtype} but the particles have {like.dtype}: give "
                                f"initial_state(..., dtype={like.dtype})")
            if v.device != like.device:
                raise ValueError(f"{name}.{field} is on {v.device} but the particles are on {like.device}")

    @property
    def packable(self) -> bool:
        """Whether :meth:`packed_rows` can build the bodies' rows (no body's shape has samples: a mesh's do)."""
        return all(b.shape.samples() is None for b in self.bodies)

    def packed_rows(self, state: BodyState, dx: float) -> torch.Tensor:
        """``[B, nb, PACKED_STRIDE]``: the bodies' collider rows at ``state`` (grown by ``grid_skin``), as
        :func:`torchmpm.colliders.pack_colliders` packs :meth:`colliders`; differentiable in the state."""
        dtype, device = state.t.dtype, state.t.device
        key = (dtype, str(device), float(dx) if self.grid_skin else None)
        if key not in self._rows:
            shapes = self.colliders(self.initial_state(1, dtype, device), dx)
            consts = [row_constants(c, 0, dtype, device) for c in shapes]
            self._rows[key] = (torch.stack([h for h, _ in consts]), torch.stack([t for _, t in consts]))
        head, tail = self._rows[key]
        return packed_rows(head, tail, state.t, state.Q, state.u, state.w)

    def colliders(self, state: BodyState, dx: Optional[float] = None) -> List[Collider]:
        """The bodies as colliders of one step, at the state's pose and velocity (batched); with ``dx``,
        grown by ``grid_skin`` cells (the outline the grid sees, :func:`coupled_step`)."""
        out = []
        for k, b in enumerate(self.bodies):
            w = state.w[:, k, 0] if self.dim == 2 else state.w[:, k]
            shape = b.shape if dx is None or self.grid_skin == 0 else self._grown_shape(k, self.grid_skin * dx)
            out.append(shape.with_pose(position=state.t[:, k], rotation=state.Q[:, k], velocity=state.u[:, k],
                                       angular_velocity=w, check_values=False))
        return out

    def _grown_shape(self, k: int, d: float) -> Collider:
        # The body's shape grown by d, made once per body and distance.
        key = (k, d)
        if key not in self._grown:
            shape = copy.copy(self.bodies[k].shape)
            shape.__dict__["_packed_constants"] = {}  # its own packed fields (copies share the cache)
            if isinstance(shape, (Sphere, Capsule)):
                shape.radius = shape.radius + d
            elif isinstance(shape, Box):
                shape.half_extents = tuple(h + d for h in shape.half_extents)
            elif isinstance(shape, SDFGrid):
                shape.values = shape.values - d
            else:
                raise ValueError(f"grid_skin: no grown outline for a {type(shape).__name__} body")
            self._grown[key] = shape
        return self._grown[key]

    def constants(self, dtype: torch.dtype, device) -> "BodyConstants":
        """The bodies' mass properties and contact radii in ``dtype`` on ``device``
        (:class:`BodyConstants`).

        Made once and kept while no mass or inertia is a tensor that needs a gradient (a learnable
        mass gets fresh ones, in the autograd graph, at each call), and while the bodies' masses and
        inertias are the same objects, unmodified.
        """
        values = [v for b in self.bodies for v in (b.mass, b.inertia) if isinstance(v, torch.Tensor)]
        if any(v.requires_grad for v in values) and torch.is_grad_enabled():
            return BodyConstants.of(self, dtype, device)
        key = (dtype, str(device), tuple((id(v), v._version) if isinstance(v, torch.Tensor) else v
                                         for b in self.bodies for v in (b.mass, b.inertia)))
        kept = self._constants.get(key[:2])
        if kept is None or kept[0] != key:
            # the tensors themselves are held with the key, so their ids stay theirs
            kept = self._constants[key[:2]] = (key, BodyConstants.of(self, dtype, device), values)
        return kept[1]

    def planes(self, dx: float, grid_res: Sequence[int], bound: int, friction: float, dtype, device) -> PlaneSet:
        """The domain walls as a :class:`~torchmpm.bodies.contact.PlaneSet`, made once per scene."""
        key = (float(dx), tuple(grid_res), int(bound), float(friction), dtype, str(device))
        if key not in self._walls:
            self._walls[key] = PlaneSet(wall_planes(dx, grid_res, bound, friction, dtype, device), dtype, device)
        return self._walls[key]

    def advance(self, state: BodyState, impulse: torch.Tensor, *, dt: float, gravity: Sequence[float], dx: float,
                grid_res: Sequence[int], bound: int, wall_friction: float,
                obstacles: Sequence[Collider] = (), native: bool = True) -> BodyState:
        """The bodies' state after a step whose grid gave them ``impulse`` ``[B, nb, 8]`` (the step's
        impulse rows of these bodies: J at ``[0, dim)``, L at 3 (2D) or ``[3, 6)``, touched mass at 6).

        ``obstacles``: the step's other colliders (static or scripted), which the bodies touch too.
        ``native``: the velocity and pose updates by the compiled ops where they run
        (:mod:`torchmpm.ops.body_op`; False: their pure-PyTorch reference, :mod:`torchmpm.reference.rigid_body`).
        """
        d = self.dim
        dtype, device = state.t.dtype, state.t.device
        k = self.constants(dtype, device)
        if self.warn_light:
            self._warn_if_light(k.M, impulse)
        planes = self.planes(dx, grid_res, bound, wall_friction, dtype, device)
        others, more = [], []
        for c in obstacles:
            if isinstance(c, HalfSpace):
                t = c.pose_tensors(dtype, device)[0]
                n = torch.as_tensor(c.normal, dtype=dtype, device=device)
                more.append(Plane(t, n / n.norm(), c.friction, c))
            else:
                others.append(c)
        planes = planes.extended(more, dtype, device)
        # 2D and 3D bodies of isotropic inertia: h = I w in any frame, one number per body.
        I, I_inv = (k.I_iso, k.I_iso_inv) if k.I_iso is not None else (k.I_b, k.I_b_inv)
        u, h, _, keep, t_free, Q_free, w_free = body_update(
            state.t, state.Q, state.u, state.w, impulse, k.M, I, I_inv, self._dt_gravity(dt, gravity, dtype, device),
            k.radius, planes.normals, planes.offsets, plane_speeds(planes, state.t), contact_slop(self.contact, dx),
            dt, native=native)
        B, nb = state.t.shape[:2]
        if not others and not bool(keep.any()):
            # No contact can be active: the pose the velocities give is the step's (no contact solve).
            return BodyState(t_free, Q_free, u, w_free, self._no_contact(B, len(planes), dtype, device))
        if I.dim() == 2 and d == 3:
            # the contact's world inverse inertia, only when it needs it
            Iinv = lambda: (k.I_iso_inv.unsqueeze(-1) * torch.eye(3, dtype=dtype, device=device)  # noqa: E731
                            ).expand(B, nb, 3, 3)
        elif d == 2:
            Iinv = k.I_b_inv.unsqueeze(0).expand(B, -1, -1)
        else:
            Iinv = lambda: world_inverse_inertia(state.Q, k.I_b_inv)  # noqa: E731
        u, h, lam = solve_contacts(self.bodies, state, u, h, k.M, Iinv, dt, planes, others, self.contact, dx,
                                   keep.tolist())
        return position_update(state, u, h, I_inv, dt, lam, native=native)

    def _no_contact(self, B: int, n_planes: int, dtype, device) -> torch.Tensor:
        # The warm start of a step without contacts: zeros over the full candidate list, made once per size (never
        # written to: a step's contact impulses are always a new tensor).
        key = ("no_contact", B, n_planes, dtype, str(device))
        if key not in self._walls:
            n_full = candidate_count(self.bodies, n_planes, 0, self.contact)
            self._walls[key] = torch.zeros(B, n_full, 1 + self.dim, dtype=dtype, device=device)
        return self._walls[key]

    def _dt_gravity(self, dt: float, gravity: Sequence[float], dtype, device) -> torch.Tensor:
        # dt g as a tensor, made once per time step, gravity, dtype and device.
        key = ("dt_g", float(dt), tuple(float(g) for g in gravity), dtype, str(device))
        if key not in self._walls:
            self._walls[key] = dt * torch.as_tensor(list(gravity), dtype=dtype, device=device)
        return self._walls[key]

    def _warn_if_light(self, M: torch.Tensor, impulse: torch.Tensor) -> None:
        with torch.no_grad():
            touched = impulse[..., 6].amax(0)  # [nb]
            light = (M.detach() < MASS_RATIO_WARNING * touched)
            if bool(light.any()):
                k = int(light.nonzero()[0, 0])
                warnings.warn(
                    f"free body {self.bodies[k].name!r} (mass {float(M[k]):.4g}) touched grid nodes of mass "
                    f"{float(touched[k]):.4g} in one step; below {MASS_RATIO_WARNING:g} times that, the "
                    f"exchange (the body kinematic within a step) may gain energy: make it heavier or the time "
                    f"step smaller", LightBodyWarning, stacklevel=4)


def coupled_step(step, x: torch.Tensor, v: torch.Tensor, C: torch.Tensor, F: torch.Tensor, bodies: RigidBodies,
                 body_state: BodyState, *, colliders: Optional[Sequence[Collider]] = None,
                 actuation: Optional[torch.Tensor] = None,
                 Jp: Optional[torch.Tensor] = None) -> Tuple[tuple, BodyState]:
    """One step of particles and free bodies together: the one home of the coupling (docs/physics.md,
    "Free rigid bodies"), used by :func:`coupled_rollout` and by :class:`torchmpm.Simulator`.

    Args:
        step: a :class:`torchmpm.step.PreparedStep` (or :class:`ReferenceStep`, or any callable
            ``step(x, v, C, F, actuation, colliders, impulses=True[, Jp=])`` with a ``config``
            (:class:`torchmpm.ops.validate.StepConfig`: dx, dt, the grid, gravity and the walls)).
        x, v, C, F: the particle state (``[B, N, dim]``, ``[B, N, dim, dim]``).
        bodies, body_state: the free bodies and their state (batch ``B``, the particles' dtype and device).
        colliders: the scene's other colliders for this step (static or scripted; applied first,
            in order, then the bodies).
        actuation, Jp: as the step takes them.
    Returns:
        ``((x, v, C, F[, Jp]), body_state)`` after the step.
    Raises:
        ValueError / TypeError: a body state of the wrong shapes, batch, dtype or device
        (:meth:`RigidBodies.check_state`).
    """
    bodies.check_state(body_state, like=x)
    others = list(colliders or [])
    cfg = step.config
    if getattr(step, "takes_packed_colliders", False) and bodies.packable:
        # The bodies' rows straight from their state (no Collider per body and step); the same
        # numbers as packing bodies.colliders(...) would give.
        params, data = pack_colliders(others, x)
        rows = bodies.packed_rows(body_state, cfg.dx)
        if params is not None:
            params = torch.cat((params.expand(rows.shape[0], -1, -1), rows), 1)
        cols = PackedColliders(rows if params is None else params, data)
    else:
        cols = others + bodies.colliders(body_state, cfg.dx)
    jp = {} if Jp is None else {"Jp": Jp}
    out = step(x, v, C, F, actuation, cols, impulses=True, **jp)
    particles, impulse = out[:-1], out[-1]
    new_bodies = bodies.advance(body_state, impulse[:, len(others):], dt=cfg.dt, gravity=cfg.gravity, dx=cfg.dx,
                                grid_res=cfg.grid_res, bound=cfg.bound, wall_friction=cfg.friction,
                                obstacles=others, native=not getattr(step, "is_reference", False))
    return particles, new_bodies


class ReferenceStep:
    """The pure-PyTorch reference step (:func:`torchmpm.reference.mpm_step`) called like a
    :class:`torchmpm.step.PreparedStep`, for :func:`coupled_step`: the oracle of the coupled kernels.

    Args:
        dim, batch, n_particles: the scene's sizes.
        **kwargs: :func:`torchmpm.reference.mpm_step`'s keyword arguments except the state,
            ``actuation``, ``colliders`` and ``Jp`` (mass, volume, mu, lam, dx, dt, grid_res, gravity,
            bound, friction, material, ...).
    """

    #: :func:`coupled_step` advances the bodies by the reference formulas too.
    is_reference = True

    def __init__(self, dim: int, batch: int, n_particles: int, **kwargs) -> None:
        from ..ops import validate

        self.kwargs = kwargs
        self.config = validate.check_config(
            dim, batch, n_particles, dx=kwargs["dx"], dt=kwargs["dt"], grid_res=kwargs["grid_res"],
            gravity=kwargs["gravity"], bound=kwargs.get("bound", 3), friction=kwargs.get("friction", 0.0),
            material="neo_hookean")

    def __call__(self, x, v, C, F, actuation=None, colliders=None, Jp=None, impulses: bool = False):
        from ..reference import mpm_step

        jp = {} if Jp is None else {"Jp": Jp}
        return mpm_step(x, v, C, F, actuation=actuation, colliders=colliders, impulses=impulses, **self.kwargs,
                        **jp)


def coupled_rollout(step, state: tuple, bodies: RigidBodies, body_state: BodyState, steps: int, *,
                    colliders=None, actuation=None, checkpoint_every: int = 0) -> Tuple[tuple, BodyState]:
    """``steps`` coupled steps of particles and free bodies from ``(state, body_state)``.

    Args:
        step: as :func:`coupled_step`.
        state: ``(x, v, C, F)`` (or with ``Jp``) of the particles.
        bodies, body_state: the free bodies and their initial state.
        steps: the number of steps.
        colliders: the scene's other colliders: None, a list for every step, or a callable
            ``t -> list`` (e.g. ``ColliderGroup.at`` after ``prepare``).
        actuation: None, or a callable ``t -> [B, N, dim, dim]`` actuation stress.
        checkpoint_every: with ``k > 0``, the rollout runs in segments of ``k`` steps under
            ``torch.utils.checkpoint``: the backward recomputes each segment instead of keeping its
            activations; the gradients are bitwise those of the plain rollout.
    Returns:
        ``(state, body_state)`` after the last step.
    """
    if steps < 0 or checkpoint_every < 0:
        raise ValueError(f"steps and checkpoint_every must be >= 0, got {steps} and {checkpoint_every}")
    cols = colliders if callable(colliders) else (lambda t: colliders)
    act = actuation if callable(actuation) or actuation is None else (lambda t: actuation)
    n_state = len(state)

    def run(t0: int, t1: int, *flat):
        s, b = tuple(flat[:n_state]), BodyState(*flat[n_state:n_state + 4], flat[n_state + 4])
        for t in range(t0, t1):
            jp = s[4] if len(s) > 4 else None
            out, b = coupled_step(step, *s[:4], bodies, b, colliders=cols(t), actuation=None if act is None else act(t),
                                  Jp=jp)
            s = tuple(out)
        return (*s, *b[:4], b.contact)

    flat = (*state, *body_state[:4], body_state.contact)
    t = 0
    while t < steps:
        t1 = steps if checkpoint_every == 0 else min(steps, t + checkpoint_every)
        if checkpoint_every and torch.is_grad_enabled():
            from torch.utils.checkpoint import checkpoint

            flat = checkpoint(run, t, t1, *flat, use_reentrant=False)
        else:
            flat = run(t, t1, *flat)
        t = t1
    return tuple(flat[:n_state]), BodyState(*flat[n_state:n_state + 4], flat[n_state + 4])
