"""Mass properties of a body's shape at unit density: measure, centroid and second moment.

Closed forms for the sphere (disc) and the box; a lattice integral of the shape's own
inside test for the capsule; the hole-tolerant inside test of ``Robot.from_mesh``
(:func:`torchmpm.geometry.inside.inside_indices`, generalised winding numbers for an
open scan) for a mesh.
"""
from __future__ import annotations

import math
from typing import Tuple

import numpy as np
import torch

from ..colliders import Box, Capsule, Collider, MeshSDF, Sphere
from ..geometry.inside import inside_indices

#: Lattice points along the longest side for the integrated shapes (capsule, mesh).
LATTICE = 96


def unit_mass_properties(shape: Collider, lattice: int = LATTICE) -> Tuple[float, np.ndarray, np.ndarray]:
    """``(measure, centroid [dim], S [dim, dim])`` of ``shape`` at density 1, in its own frame.

    ``measure`` is the area (2D) or volume (3D), ``S = int (y - c)(y - c)^T dV`` the second
    moment about the centroid ``c``.

    Raises:
        ValueError: an unbounded or unsupported shape (half-space, height field, a plain
        sampled SDF without its mesh), or an empty one.
    """
    d = shape.dim
    if isinstance(shape, Sphere):
        r = shape.radius
        vol = math.pi * r * r if d == 2 else 4.0 / 3.0 * math.pi * r ** 3
        k = r * r / 4.0 if d == 2 else r * r / 5.0  # int y_i^2 dV / V
        return vol, np.zeros(d), np.eye(d) * vol * k
    if isinstance(shape, Box):
        h = np.asarray(shape.half_extents, np.float64)
        vol = float(np.prod(2.0 * h))
        return vol, np.zeros(d), np.diag(vol * h * h / 3.0)
    if isinstance(shape, Capsule):
        half = np.abs(np.asarray(shape.half_axis, np.float64)) + shape.radius
        n = lattice
        h = 2.0 * half.max() / n
        axes = [(np.arange(int(math.ceil(2 * e / h))) + 0.5) * h - e for e in half]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, d)
        phi, _ = shape.local_signed_distance(torch.as_tensor(pts))
        inside = pts[(phi <= 0).numpy()]
        return _moments(inside, h ** d, symmetric=True)  # symmetric about its centre: c = 0 exactly
    if isinstance(shape, MeshSDF):
        tri = np.asarray(shape.mesh.triangles, np.float64)
        lo, hi = tri.reshape(-1, 3).min(0), tri.reshape(-1, 3).max(0)
        h = float((hi - lo).max()) / lattice
        counts = np.maximum(1, np.ceil((hi - lo) / h).astype(np.int64))
        lower = lo + 0.5 * h
        idx = inside_indices(tri, lower, h, counts, caps=shape.caps)
        ijk = np.stack(np.unravel_index(idx, tuple(counts)), 1)
        return _moments(lower + ijk * h, h ** 3)
    raise ValueError(f"a free rigid body needs a bounded shape with a volume (Sphere, Box, Capsule, MeshSDF); got "
                     f"{type(shape).__name__}")


def _moments(points: np.ndarray, cell: float, symmetric: bool = False) -> Tuple[float, np.ndarray, np.ndarray]:
    if len(points) == 0:
        raise ValueError("the body's shape holds no lattice point: it has no volume to give it a mass")
    vol = len(points) * cell
    c = np.zeros(points.shape[1]) if symmetric else points.mean(0)
    y = points - c
    return vol, c, (y.T @ y) * cell


def inertia_from_second_moment(S: torch.Tensor) -> torch.Tensor:
    """The inertia about the centroid from the second moment ``S`` ``[..., dim, dim]``: 2D the scalar
    ``tr S`` ``[..., 1]``, 3D ``tr(S) I - S`` ``[..., 3, 3]``."""
    tr = S.diagonal(dim1=-2, dim2=-1).sum(-1)
    if S.shape[-1] == 2:
        return tr.unsqueeze(-1)
    return tr[..., None, None] * torch.eye(3, dtype=S.dtype, device=S.device) - S
