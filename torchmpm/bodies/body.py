"""A free rigid body: a bounded collider shape with a mass, an inertia and a state the step advances.

docs/physics.md, "Free rigid bodies". The body's shape is any bounded collider shape
(:class:`~torchmpm.colliders.Sphere`, :class:`~torchmpm.colliders.Box`,
:class:`~torchmpm.colliders.Capsule`, :class:`~torchmpm.colliders.MeshSDF`); its pose and
velocity when built are the body's initial state, its ``friction`` is the friction of the
grid against it (as for any collider). The frame origin is the centre of mass: a mesh whose
centroid is elsewhere is re-centred (its samples shifted, its position moved there).
"""
from __future__ import annotations

import copy
from typing import Optional, Union

import numpy as np
import torch

from ..colliders import Collider, MeshSDF
from .mass import inertia_from_second_moment, unit_mass_properties

Number = Union[float, torch.Tensor]


class RigidBody:
    """A free rigid body, two-way coupled to the particles through the grid.

    Args:
        shape: a bounded collider shape; its pose (``position`` = the centre of mass, the
            rotation) and velocity (``velocity``, ``angular_velocity``) are the initial state,
            its ``friction`` the grid's friction against it. Unbatched pose fields only (the
            body state carries the batch).
        mass: ``M > 0`` (a number or a scalar tensor, learnable), or None with ``density``.
        density: mass per unit area (2D) / volume (3D), instead of ``mass``.
        inertia: the body-frame inertia about the centre of mass (2D: a number; 3D: ``[3, 3]``
            symmetric positive definite); None: from the shape at uniform density (so it
            scales with a learnable ``mass``).
        contact_friction: Coulomb coefficient of this body against the walls, static colliders
            and other bodies (``inf``: sticky); a pair uses the smaller of the two bodies'
            (against a wall or collider, the smaller of the body's and the wall's or
            collider's). None: the shape's ``friction``.
        name: a label for messages.

    Raises:
        ValueError: an unbounded shape, a batched pose, neither or both of ``mass`` and
        ``density``, a non-positive mass or density, an inertia of the wrong shape or not
        positive definite.
    """

    def __init__(self, shape: Collider, *, mass: Optional[Number] = None, density: Optional[float] = None,
                 inertia: Optional[Union[float, torch.Tensor]] = None, contact_friction: Optional[float] = None,
                 name: Optional[str] = None) -> None:
        if not isinstance(shape, Collider):
            raise TypeError(f"RigidBody: shape must be a torchmpm.colliders shape, got {type(shape).__name__}")
        if shape.batch is not None:
            raise ValueError(f"RigidBody: the shape's pose must be unbatched (the body state carries the batch); "
                             f"got batch {shape.batch}")
        self.name = name or type(shape).__name__.lower()
        self.dim = shape.dim
        vol, centroid, S = unit_mass_properties(shape)
        shape = self._centred(shape, centroid)
        self.shape = shape
        self.measure = vol
        self._unit_second_moment = torch.as_tensor(S, dtype=torch.float64)
        if (mass is None) == (density is None):
            raise ValueError(f"RigidBody {self.name!r}: give exactly one of mass and density")
        if mass is None:
            if not (float(density) > 0):
                raise ValueError(f"RigidBody {self.name!r}: density must be > 0, got {density!r}")
            mass = float(density) * vol
        if isinstance(mass, torch.Tensor):
            if mass.numel() != 1:
                raise ValueError(f"RigidBody {self.name!r}: mass must be a scalar, got shape {list(mass.shape)}")
            if not bool(mass.detach() > 0):
                raise ValueError(f"RigidBody {self.name!r}: mass must be > 0, got {float(mass)}")
        elif not (float(mass) > 0):
            raise ValueError(f"RigidBody {self.name!r}: mass must be > 0, got {mass!r}")
        self.mass = mass
        self.inertia = None if inertia is None else self._check_inertia(inertia)
        f = shape.friction if contact_friction is None else float(contact_friction)
        if not f >= 0:
            raise ValueError(f"RigidBody {self.name!r}: contact_friction must be >= 0 (inf: sticky), got {f!r}")
        self.contact_friction = f

    @staticmethod
    def _centred(shape: Collider, centroid: np.ndarray) -> Collider:
        # A mesh's frame moves to its centroid: the samples shift by -c, the position by Q c.
        if np.abs(centroid).max() == 0:
            return shape
        if not isinstance(shape, MeshSDF):  # the symmetric primitives have c = 0 exactly
            raise AssertionError(f"unexpected centroid {centroid} of a {type(shape).__name__}")
        out = copy.copy(shape)
        out.origin = tuple(float(o - c) for o, c in zip(shape.origin, centroid))
        out.mesh = shape.mesh.copy()
        out.mesh.apply_translation(-centroid)
        if shape.caps is not None:
            out.caps = shape.caps - centroid
        Q = shape.Q.detach().to(torch.float64)
        t = shape.t + (Q @ torch.as_tensor(centroid)).to(shape.t.dtype)
        return out.with_pose(position=t if isinstance(shape.t, torch.Tensor) and shape.t.requires_grad
                             else t.tolist())

    def _check_inertia(self, inertia) -> torch.Tensor:
        I = torch.as_tensor(inertia, dtype=torch.float64) if not isinstance(inertia, torch.Tensor) else inertia
        want = (1,) if self.dim == 2 else (3, 3)
        if self.dim == 2 and I.dim() == 0:
            I = I.reshape(1)
        if tuple(I.shape) != want:
            raise ValueError(f"RigidBody {self.name!r}: inertia must be {'a number' if self.dim == 2 else '[3, 3]'}, "
                             f"got shape {list(I.shape)}")
        with torch.no_grad():
            Id = I.detach().to(torch.float64)
            if self.dim == 3 and not torch.allclose(Id, Id.T, rtol=1e-10, atol=1e-14):
                raise ValueError(f"RigidBody {self.name!r}: inertia must be symmetric")
            ok = bool((Id > 0).all()) if self.dim == 2 else bool((torch.linalg.eigvalsh(Id) > 0).all())
        if not ok:
            raise ValueError(f"RigidBody {self.name!r}: inertia must be positive definite")
        return I

    def contact_samples(self, max_points: int, dtype: torch.dtype, device) -> torch.Tensor:
        """``[P, dim]`` the shape's contact sample points in its frame (:func:`~torchmpm.bodies.contact.surface_samples`),
        made once per ``max_points``, dtype and device."""
        key = (max_points, dtype, str(device))
        cache = self.__dict__.setdefault("_samples", {})
        if key not in cache:
            from .contact import surface_samples

            cache[key] = torch.as_tensor(surface_samples(self.shape, max_points), dtype=dtype, device=device)
        return cache[key]

    def bounding_radius(self, max_points: int) -> float:
        """The largest distance of a contact sample from the centre of mass."""
        return float(self.contact_samples(max_points, torch.float64, "cpu").norm(dim=-1).max())

    def mass_tensor(self, dtype: torch.dtype, device) -> torch.Tensor:
        """``M`` as a 0-d tensor of ``dtype`` on ``device`` (differentiable when ``mass`` is a tensor)."""
        m = self.mass
        return m.reshape(()).to(dtype=dtype, device=device) if isinstance(m, torch.Tensor) else \
            torch.tensor(float(m), dtype=dtype, device=device)

    def inertia_tensor(self, dtype: torch.dtype, device) -> torch.Tensor:
        """The body-frame inertia about the centre of mass: ``[1]`` (2D) or ``[3, 3]`` (3D); from the shape at
        uniform density ``M / measure`` unless given."""
        if self.inertia is not None:
            return self.inertia.to(dtype=dtype, device=device)
        S = self._unit_second_moment.to(dtype=dtype, device=device) * (self.mass_tensor(dtype, device) / self.measure)
        return inertia_from_second_moment(S)

    def __repr__(self) -> str:
        m = float(self.mass) if not isinstance(self.mass, torch.Tensor) else float(self.mass.detach())
        return f"RigidBody({self.name!r}, {type(self.shape).__name__}, mass={m:.4g})"
