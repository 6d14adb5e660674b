"""The collider shapes. Each class owns its facts: its kernel kind and packed fields (the kernels'
side is ``TORCHMPM_COLLIDER_KINDS`` / ``TORCHMPM_COLLIDER_FIELDS`` in
``csrc/include/torchmpm/colliders.h``, compared at extension load), its signed distance in plain
PyTorch (the reference's, :meth:`Collider.local_signed_distance`), and its export mesh in the
collider frame (:meth:`Collider.local_mesh`).

:class:`HalfSpace`, :class:`Sphere` (a disc in 2D), :class:`Box`, :class:`Capsule`,
:class:`HeightField` (terrain; builders in :mod:`torchmpm.colliders.terrain`), :class:`SDFGrid`
(a sampled signed distance) and :class:`MeshSDF` (an SDF grid around a triangle mesh, closed or a
scan with holes). Adding a shape: one class here and its SDF in the kernels.
"""
from __future__ import annotations

import math
from types import MappingProxyType
from typing import Dict, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from .base import _SHAPE_CLASSES, Collider, TensorLike


# --- shape parameters -------------------------------------------------------------------------------------------

def _positive(name: str, value, n: Optional[int]) -> Tuple[float, ...]:
    """A positive number (n None) or n positive numbers, as floats."""
    if isinstance(value, torch.Tensor):
        if value.requires_grad:
            raise TypeError(f"{name} is a shape parameter without gradients; pass a number, not a tensor that "
                            f"requires grad")
        value = value.tolist()
    vals = [value] if n is None or isinstance(value, (int, float)) else list(value)
    if n is not None and len(vals) == 1:
        vals = vals * n
    if n is not None and len(vals) != n:
        raise ValueError(f"{name} must be a number or {n} numbers, got {value!r}")
    out = tuple(float(v) for v in vals)
    if not all(math.isfinite(v) and v > 0 for v in out):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return out


def _samples_tensor(name: str, values, ndim: Tuple[int, ...]) -> torch.Tensor:
    if isinstance(values, torch.Tensor):
        if values.requires_grad:
            raise TypeError(f"{name} are samples without gradients; pass a tensor that does not require grad")
        t = values.detach().to(device="cpu", dtype=torch.float64)
    else:
        try:
            t = torch.as_tensor(values, dtype=torch.float64)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise TypeError(f"{name} must be an array of numbers, got {type(values).__name__}") from exc
    if t.dim() not in ndim:
        raise ValueError(f"{name} must have {' or '.join(str(n) for n in ndim)} dimensions, got shape {list(t.shape)}")
    if any(s < 2 for s in t.shape):
        raise ValueError(f"{name} needs at least 2 samples along every axis, got shape {list(t.shape)}")
    if not bool(torch.isfinite(t).all()):
        bad = int((~torch.isfinite(t)).sum())
        raise ValueError(f"{name} must be finite; {bad} of {t.numel()} samples are NaN or infinite")
    return t.contiguous()


def _dim_of(position) -> int:
    return len(position) if not isinstance(position, torch.Tensor) else position.shape[-1]


# --- sampled shapes in plain PyTorch ------------------------------------------------------------------------------

def _sample_cell(coord: torch.Tensor, origin: float, spacing: float, n: int) -> Tuple[torch.Tensor, ...]:
    """Cell ``i`` in ``[0, n-2]``, fraction ``f`` and ``inside`` (within the samples) along one axis.

    The coordinate is clamped to the sampled range, so beyond the outermost
    samples the interpolant is constant (and its derivative zero).
    """
    s_raw = (coord - origin) / spacing
    inside = (s_raw >= 0) & (s_raw <= n - 1)
    s = torch.clamp(s_raw, 0.0, float(n - 1))
    i = torch.clamp(torch.floor(s.detach()), max=n - 2).long()
    return i, s - i.to(s.dtype), inside


# --- export meshes ------------------------------------------------------------------------------------------------

def _disc(n: int = 48) -> Tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    v = np.concatenate([[[0.0, 0.0]], np.stack((np.cos(a), np.sin(a)), -1)])
    f = np.stack((np.zeros(n, np.int64), 1 + np.arange(n), 1 + (np.arange(n) + 1) % n), -1)
    return v, f


_SQUARE_FACES = np.array([[0, 1, 2], [0, 2, 3]])


# --- the shapes ---------------------------------------------------------------------------------------------------

class HalfSpace(Collider):
    """Everything below the plane (a line in 2D) through ``position`` with world unit normal ``normal``.

    ``phi = (x - t) . n0``. The normal is a world vector: a half-space has no rotation
    (an angular velocity still moves material along it, about ``t``).
    """

    name = "half_space"
    kind = "half_space"
    kind_id = 0
    fields = (("normal", 3),)
    uses_rotation = False
    #: Half size of the square drawn for the (boundless) half-space around its point t.
    mesh_extent = 1.0

    def __init__(self, normal: Sequence[float], *, position: TensorLike, velocity: Optional[TensorLike] = None,
                 angular_velocity: Optional[TensorLike] = None, friction: float = 0.0):
        if isinstance(normal, torch.Tensor):
            if normal.requires_grad:
                raise TypeError("HalfSpace.normal is a shape parameter without gradients; pass numbers")
            normal = normal.tolist()
        n = [float(v) for v in normal]
        norm = math.sqrt(sum(v * v for v in n))
        if len(n) not in (2, 3) or not all(math.isfinite(v) for v in n):
            raise ValueError(f"HalfSpace.normal must be 2 or 3 finite numbers, got {normal!r}")
        if norm == 0:
            raise ValueError(f"HalfSpace.normal must be non-zero, got {normal!r}")
        self.normal = tuple(v / norm for v in n)
        super().__init__(len(n), position=position, velocity=velocity, angular_velocity=angular_velocity,
                         friction=friction)

    def field_values(self, data_offset: int) -> Dict[str, Sequence[float]]:
        return {"normal": self.normal}

    def local_signed_distance(self, y: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        n0 = torch.tensor(self.normal, dtype=y.dtype, device=y.device)
        return (y * n0).sum(-1), n0.expand_as(y)

    def distance_and_normal(self, r: torch.Tensor, Q: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        # No frame: the normal is the world unit normal itself (not renormalised).
        return self.local_signed_distance(r)

    def local_mesh(self) -> Tuple[np.ndarray, np.ndarray]:
        n = np.asarray(self.normal)
        e = self.mesh_extent
        if self.dim == 2:
            tan = np.array([-n[1], n[0]])
            return np.array([e * tan, -e * tan, -e * tan - e * n, e * tan - e * n]), _SQUARE_FACES
        a = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
        return np.array([e * (sa * a + sb * b) for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))]), _SQUARE_FACES


class Sphere(Collider):
    """A ball (a disc in 2D) of ``radius`` centred at ``position``: ``phi = |y| - r``."""

    name = "sphere"
    kind = "sphere"
    kind_id = 1
    fields = (("radius", 1),)

    def __init__(self, radius: float, *, position: TensorLike, **pose):
        self.radius = _positive("Sphere.radius", radius, None)[0]
        super().__init__(_dim_of(position), position=position, **pose)

    def field_values(self, data_offset: int) -> Dict[str, Sequence[float]]:
        return {"radius": (self.radius,)}

    def local_signed_distance(self, y: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        return y.norm(dim=-1) - self.radius, y

    def local_mesh(self) -> Tuple[np.ndarray, np.ndarray]:
        if self.dim == 2:
            v, f = _disc()
            return v * self.radius, f
        import trimesh

        m = trimesh.creation.icosphere(subdivisions=3, radius=self.radius)
        return m.vertices, m.faces


class Box(Collider):
    """A box of ``half_extents`` ``h`` (dim numbers, or one for a cube) centred at ``position``.

    ``q = |y| - h``, ``phi = |max(q, 0)| + min(max_d q_d, 0)``.
    """

    name = "box"
    kind = "box"
    kind_id = 2
    fields = (("half_extents", 3),)

    def __init__(self, half_extents: Union[float, Sequence[float]], *, position: TensorLike, **pose):
        dim = _dim_of(position)
        self.half_extents = _positive("Box.half_extents", half_extents, dim)
        super().__init__(dim, position=position, **pose)

    def field_values(self, data_offset: int) -> Dict[str, Sequence[float]]:
        return {"half_extents": self.half_extents}

    def local_signed_distance(self, y: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        h = torch.tensor(self.half_extents, dtype=y.dtype, device=y.device)
        q = y.abs() - h
        qmax, k = q.max(-1)  # ties: the first (lowest) axis
        phi = torch.clamp(q, min=0.0).norm(dim=-1) + torch.clamp(qmax, max=0.0)
        onehot = torch.nn.functional.one_hot(k, y.shape[-1]).to(y.dtype)
        return phi, onehot * torch.sign(y)

    def local_mesh(self) -> Tuple[np.ndarray, np.ndarray]:
        if self.dim == 2:
            h = np.asarray(self.half_extents)
            return np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * h, _SQUARE_FACES
        import trimesh

        m = trimesh.creation.box(extents=2 * np.asarray(self.half_extents))
        return m.vertices, m.faces


class Capsule(Collider):
    """The points within ``radius`` of the segment from ``-half_axis`` to ``half_axis`` (collider frame).

    ``phi = |y - clamp(y.a / a.a, -1, 1) a| - r`` with ``a = half_axis``.
    """

    name = "capsule"
    kind = "capsule"
    kind_id = 3
    fields = (("half_axis", 3), ("radius", 1))

    def __init__(self, half_axis: Sequence[float], radius: float, *, position: TensorLike, **pose):
        if isinstance(half_axis, torch.Tensor):
            half_axis = half_axis.tolist()
        a = tuple(float(v) for v in half_axis)
        if len(a) not in (2, 3) or not all(math.isfinite(v) for v in a):
            raise ValueError(f"Capsule.half_axis must be 2 or 3 finite numbers, got {half_axis!r}")
        if sum(v * v for v in a) == 0:
            raise ValueError("Capsule.half_axis must be non-zero (use a Sphere for a zero-length capsule)")
        self.half_axis = a
        self.radius = _positive("Capsule.radius", radius, None)[0]
        super().__init__(len(a), position=position, **pose)

    def field_values(self, data_offset: int) -> Dict[str, Sequence[float]]:
        return {"half_axis": self.half_axis, "radius": (self.radius,)}

    def local_signed_distance(self, y: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        a = torch.tensor(self.half_axis, dtype=y.dtype, device=y.device)
        s = torch.clamp((y * a).sum(-1, keepdim=True) / (a * a).sum(), -1.0, 1.0)
        d = y - s * a
        return d.norm(dim=-1) - self.radius, d

    def local_mesh(self) -> Tuple[np.ndarray, np.ndarray]:
        a = np.asarray(self.half_axis, np.float64)
        L = float(np.linalg.norm(a))
        r = self.radius
        if self.dim == 2:
            # The segment's end discs joined by a rectangle, built along +x then turned onto a.
            dv, df = _disc()
            parts_v = [dv * r + [-L, 0.0], dv * r + [L, 0.0], np.array([[-L, -r], [L, -r], [L, r], [-L, r]])]
            parts_f = [df, df + len(dv), _SQUARE_FACES + 2 * len(dv)]
            v, f = np.concatenate(parts_v), np.concatenate(parts_f)
            ang = math.atan2(a[1], a[0])
            Rm = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
            return v @ Rm.T, f
        import trimesh

        m = trimesh.creation.capsule(height=2 * L, radius=r)  # along z, centred
        m.apply_transform(trimesh.geometry.align_vectors(np.array([0.0, 0.0, 1.0]), a / L))
        return m.vertices, m.faces


class HeightField(Collider):
    """Terrain: ``phi = y_up - H(y_horizontal)`` in the collider frame, up being its axis 1.

    Args:
        heights: 2D scenes: ``[n0]`` heights at ``origin + i * spacing`` along frame axis 0;
            3D scenes: ``[n0, n2]`` heights, ``heights[i, j]`` at
            ``(origin[0] + i * spacing[0], origin[1] + j * spacing[1])`` on frame axes (0, 2).
            At least 2 samples per axis, all finite.
        spacing: sample spacing (a number, or 2 numbers in 3D), > 0.
        origin: frame coordinate of sample 0 (a number, or 2 in 3D).
        position, rotation, velocity, ...: the pose (see :class:`Collider`); ``position`` defaults to 0.

    Linear (2D) / bilinear (3D) between samples, held constant beyond the
    outermost samples. The normal is ``(-grad H, 1)`` normalised; ``phi`` is a
    vertical offset, not a distance (only its sign is used). Builders:
    :mod:`torchmpm.colliders.terrain`.
    """

    name = "height_field"
    kind = "height_field"
    kind_id = 4
    fields = (("origin", 2), ("spacing", 2), ("count", 2), ("sample_offset", 1))

    def __init__(self, heights, spacing: Union[float, Sequence[float]], *,
                 origin: Union[float, Sequence[float]] = 0.0, position: Optional[TensorLike] = None, **pose):
        self.heights = _samples_tensor("HeightField.heights", heights, (1, 2))
        dim = self.heights.dim() + 1
        nh = dim - 1
        self.spacing = _positive("HeightField.spacing", spacing, nh)
        o = [origin] if isinstance(origin, (int, float)) else list(origin)
        if len(o) == 1:
            o = o * nh
        if len(o) != nh or not all(math.isfinite(float(v)) for v in o):
            raise ValueError(f"HeightField.origin must be {nh} finite number(s), got {origin!r}")
        self.origin = tuple(float(v) for v in o)
        super().__init__(dim, position=[0.0] * dim if position is None else position, **pose)

    def field_values(self, data_offset: int) -> Dict[str, Sequence[float]]:
        return {"origin": self.origin, "spacing": self.spacing, "count": [float(s) for s in self.heights.shape],
                "sample_offset": (float(data_offset),)}

    def samples(self) -> torch.Tensor:
        return self.heights.reshape(-1)

    def local_signed_distance(self, y: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        H = self.heights.to(dtype=y.dtype, device=y.device)
        if self.dim == 2:
            n, = H.shape
            i, f, inside = _sample_cell(y[..., 0], self.origin[0], self.spacing[0], n)
            h0, h1 = H[i], H[i + 1]
            height = (1 - f) * h0 + f * h1
            slope = torch.where(inside, (h1 - h0) / self.spacing[0], torch.zeros_like(f))
            return y[..., 1] - height, torch.stack((-slope, torch.ones_like(slope)), -1)
        n0, n2 = H.shape
        i, fi, in_i = _sample_cell(y[..., 0], self.origin[0], self.spacing[0], n0)
        j, fj, in_j = _sample_cell(y[..., 2], self.origin[1], self.spacing[1], n2)
        h00, h10, h01, h11 = H[i, j], H[i + 1, j], H[i, j + 1], H[i + 1, j + 1]
        height = (1 - fi) * ((1 - fj) * h00 + fj * h01) + fi * ((1 - fj) * h10 + fj * h11)
        zero = torch.zeros_like(fi)
        du = torch.where(in_i, ((1 - fj) * (h10 - h00) + fj * (h11 - h01)) / self.spacing[0], zero)
        dw = torch.where(in_j, ((1 - fi) * (h01 - h00) + fi * (h11 - h10)) / self.spacing[1], zero)
        return y[..., 1] - height, torch.stack((-du, torch.ones_like(du), -dw), -1)

    def local_mesh(self) -> Tuple[np.ndarray, np.ndarray]:
        H = self.heights.numpy()
        if self.dim == 2:
            xs = self.origin[0] + self.spacing[0] * np.arange(H.shape[0])
            lo = H.min() - 0.05
            v = np.concatenate([np.stack((xs, H), -1), np.stack((xs, np.full_like(xs, lo)), -1)])
            n = len(xs)
            k = np.arange(n - 1)
            f = np.concatenate([np.stack((k, k + n, k + 1), -1), np.stack((k + 1, k + n, k + 1 + n), -1)])
            return v, f
        n0, n2 = H.shape
        u = self.origin[0] + self.spacing[0] * np.arange(n0)
        w = self.origin[1] + self.spacing[1] * np.arange(n2)
        U, W = np.meshgrid(u, w, indexing="ij")
        v = np.stack((U, H, W), -1).reshape(-1, 3)
        i, j = np.meshgrid(np.arange(n0 - 1), np.arange(n2 - 1), indexing="ij")
        a0 = (i * n2 + j).ravel()
        f = np.concatenate([np.stack((a0, a0 + 1, a0 + n2), -1), np.stack((a0 + 1, a0 + n2 + 1, a0 + n2), -1)])
        return v, f


class SDFGrid(Collider):
    """A signed distance sampled on a regular grid in the collider frame (negative inside).

    Args:
        values: ``[n0, n1]`` (2D) or ``[n0, n1, n2]`` (3D) samples, ``values[i]`` at
            ``origin + i * spacing``; at least 2 per axis, finite.
        spacing: a number or dim numbers, > 0.
        origin: dim numbers, frame coordinates of sample 0.

    Bi/trilinear between samples, normal from the interpolant's gradient; no
    contact outside the sampled box. Its export mesh is the samples' zero surface
    (:class:`MeshSDF` exports the mesh it was sampled from instead).
    """

    name = "sdf_grid"
    kind = "sdf_grid"
    kind_id = 5
    fields = (("origin", 3), ("spacing", 3), ("count", 3), ("sample_offset", 1))

    def __init__(self, values, spacing: Union[float, Sequence[float]], *, origin: Sequence[float],
                 position: Optional[TensorLike] = None, **pose):
        self.values = _samples_tensor(f"{type(self).__name__}.values", values, (2, 3))
        dim = self.values.dim()
        self.spacing = _positive(f"{type(self).__name__}.spacing", spacing, dim)
        o = list(origin) if not isinstance(origin, (int, float)) else [origin] * dim
        if len(o) != dim or not all(math.isfinite(float(v)) for v in o):
            raise ValueError(f"{type(self).__name__}.origin must be {dim} finite numbers, got {origin!r}")
        self.origin = tuple(float(v) for v in o)
        super().__init__(dim, position=[0.0] * dim if position is None else position, **pose)

    def field_values(self, data_offset: int) -> Dict[str, Sequence[float]]:
        return {"origin": self.origin, "spacing": self.spacing, "count": [float(s) for s in self.values.shape],
                "sample_offset": (float(data_offset),)}

    def samples(self) -> torch.Tensor:
        return self.values.reshape(-1)

    def local_signed_distance(self, y: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        V = self.values.to(dtype=y.dtype, device=y.device)
        dim = y.shape[-1]
        cells = [_sample_cell(y[..., d], self.origin[d], self.spacing[d], V.shape[d]) for d in range(dim)]
        inside = cells[0][2]
        for d in range(1, dim):
            inside = inside & cells[d][2]

        def sample(corner):  # corner: bit d set = the upper sample on axis d
            return V[tuple(cells[d][0] + ((corner >> d) & 1) for d in range(dim))]

        def weight(corner, skip=()):
            w = torch.ones_like(y[..., 0])
            for d in range(dim):
                if d not in skip:
                    w = w * (cells[d][1] if (corner >> d) & 1 else 1 - cells[d][1])
            return w

        phi = torch.zeros_like(y[..., 0])
        for corner in range(1 << dim):
            phi = phi + weight(corner) * sample(corner)
        # Weighted differences of samples: a cell of equal samples has exactly zero gradient.
        grad = []
        for k in range(dim):
            gk = torch.zeros_like(phi)
            for corner in range(1 << dim):
                if not (corner >> k) & 1:
                    gk = gk + weight(corner, (k,)) * (sample(corner | (1 << k)) - sample(corner))
            grad.append(gk / self.spacing[k])
        phi = torch.where(inside, phi.detach(), torch.full_like(phi, float("inf")))  # no contact outside the box
        return phi, torch.stack(grad, -1)

    def local_mesh(self) -> Tuple[np.ndarray, np.ndarray]:
        """The zero surface of the samples (3D) or their area ``phi <= 0`` (2D), within about a
        sample spacing of the interpolant's (:mod:`torchmpm.colliders.level_set`)."""
        from .level_set import inside_area, zero_surface

        build = zero_surface if self.dim == 3 else inside_area
        return build(self.values.numpy(), self.origin, self.spacing)


class MeshSDF(SDFGrid):
    """The signed distance of a triangle mesh, sampled on a grid around it (3D).

    Args:
        mesh: a ``trimesh.Trimesh`` (vertices in the collider frame), or a path trimesh can
            load. A surface with holes (a scan) is repaired where it can be
            (``merge_vertices``, ``trimesh.repair.fill_holes``); one still open gets its
            inside from the generalised winding number, with an
            :class:`~torchmpm.geometry.solid.OpenMeshWarning` saying how open it is, as
            ``Robot.from_mesh`` does.
        resolution: samples along the longest side of the sampled box (when ``spacing`` is None).
        spacing: sample spacing instead of ``resolution`` (in world units after ``fit``).
        padding: how far the sampled box extends beyond the mesh's bounds (default: 3 samples).
        fit: ``(lower, upper)``, a box in world units: scale the mesh uniformly (aspect
            ratio kept) to the largest size that fits in it, its bounding-box lower corner at
            ``lower`` (as ``Robot.from_mesh``'s ``fit``). The collider frame is then centred
            on the fitted mesh's bounding box (so a rotation or angular velocity turns it
            about its centre) and ``position`` is set by the fit; replaces ``position`` and
            a rotation.
        strict: refuse a surface that is still open after repair instead (ValueError).
        position, rotation, ...: the pose (see :class:`Collider`).

    Raises:
        ValueError: an unreadable file, a mesh without faces or of zero extent, an open
        surface with ``strict``, ``fit`` together with ``position`` or a rotation.
    Warns:
        OpenMeshWarning: the surface is open (and ``strict`` is false).
    """

    name = "mesh"
    dims = (3,)

    def __init__(self, mesh, *, resolution: int = 32, spacing: Optional[float] = None,
                 padding: Optional[float] = None, fit: Optional[Tuple[Sequence[float], Sequence[float]]] = None,
                 strict: bool = False, position: Optional[TensorLike] = None, **pose):
        from ..geometry.solid import solid
        from .mesh_sdf import fitted_mesh, load_mesh, mesh_sdf_grid

        surface, label = load_mesh(mesh)
        if fit is not None:
            given = [k for k in ("position", "rotation", "angle", "axis_angle", "quaternion")
                     if (position if k == "position" else pose.get(k)) is not None]
            if given:
                raise ValueError(f"MeshSDF: fit places the mesh (it sets the position and keeps the rotation the "
                                 f"identity); give either fit or {', '.join(given)}, got fit={fit!r}")
            surface, position = fitted_mesh(surface, fit)
        # Called here, so that its OpenMeshWarning points at the caller of MeshSDF.
        self.mesh, caps, _ = solid(surface, label, strict)
        self.caps = caps  # the cone closing an open surface (None: closed), for inside tests (a free body's mass)
        values, origin, h = mesh_sdf_grid(self.mesh, resolution=resolution, spacing=spacing, padding=padding,
                                          caps=caps)
        super().__init__(values, h, origin=origin, position=position, **pose)

    def local_mesh(self) -> Tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.mesh.vertices), np.asarray(self.mesh.faces)


#: Every shape by name (:attr:`Collider.name`), derived from the shape classes as they are defined.
SHAPES: Mapping[str, type] = MappingProxyType(_SHAPE_CLASSES)

__all__ = ["HalfSpace", "Sphere", "Box", "Capsule", "HeightField", "SDFGrid", "MeshSDF", "SHAPES"]
