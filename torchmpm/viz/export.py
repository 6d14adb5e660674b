"""Export a rollout for Blender / ParaView: particles as PLY point clouds (with group colours)
and colliders as PLY triangle meshes, one file per frame.

2D scenes are written in the z = 0 plane (colliders as flat triangulated shapes).
"""
from __future__ import annotations

import math
import os
from typing import Callable, List, Optional, Sequence, Union

import numpy as np
import torch

from ..colliders import (Box, Capsule, Collider, HalfSpace, HeightField, MeshSDF, SDFGrid, Sphere,
                         as_collider_list)
from .colors import particle_colors

#: Half size of the square drawn for a (boundless) half-space, around its point t.
HALF_SPACE_EXTENT = 1.0


def _np(t) -> np.ndarray:
    return t.detach().cpu().numpy() if isinstance(t, torch.Tensor) else np.asarray(t)


def _to3(p: np.ndarray) -> np.ndarray:
    return p if p.shape[-1] == 3 else np.concatenate([p, np.zeros(p.shape[:-1] + (1,))], -1)


def write_points_ply(path: Union[str, os.PathLike], x, colors=None) -> str:
    """Binary PLY point cloud of ``x`` ``[N, dim]`` with ``colors`` ``[N, 3]`` (uint8 or floats in [0, 1])."""
    p = _to3(_np(x).astype(np.float64)).astype("<f4")
    N = p.shape[0]
    c = np.full((N, 3), 200, np.uint8) if colors is None else np.asarray(colors)
    if c.dtype != np.uint8:
        c = np.clip(np.round(c * 255), 0, 255).astype(np.uint8)
    if c.shape != (N, 3):
        raise ValueError(f"colors must have shape [{N}, 3], got {list(c.shape)}")
    rec = np.empty(N, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    rec["x"], rec["y"], rec["z"] = p[:, 0], p[:, 1], p[:, 2]
    rec["r"], rec["g"], rec["b"] = c[:, 0], c[:, 1], c[:, 2]
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {N}\nproperty float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())
    return os.fspath(path)


def write_mesh_ply(path: Union[str, os.PathLike], vertices, faces) -> str:
    """Binary PLY triangle mesh: ``vertices`` ``[V, 3]``, ``faces`` ``[F, 3]`` (indices)."""
    v = _to3(np.asarray(vertices, np.float64)).astype("<f4")
    f_ = np.asarray(faces, np.int64)
    rec = np.empty(len(f_), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rec["n"], rec["i"] = 3, f_
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
              f"element face {len(f_)}\nproperty list uchar int vertex_indices\nend_header\n")
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(v.tobytes())
        fh.write(rec.tobytes())
    return os.fspath(path)


def _disc(n: int = 48):
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    v = np.concatenate([[[0.0, 0.0]], np.stack((np.cos(a), np.sin(a)), -1)])
    f = np.stack((np.zeros(n, np.int64), 1 + np.arange(n), 1 + (np.arange(n) + 1) % n), -1)
    return v, f


def _local_mesh(c: Collider):
    """Vertices (collider frame) and faces of a collider's surface (3D) or area (2D)."""
    import trimesh

    d = c.dim
    if isinstance(c, Sphere):
        if d == 2:
            v, f = _disc()
            return v * c.radius, f
        m = trimesh.creation.icosphere(subdivisions=3, radius=c.radius)
        return m.vertices, m.faces
    if isinstance(c, Box):
        if d == 2:
            h = np.asarray(c.half_extents)
            return np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * h, np.array([[0, 1, 2], [0, 2, 3]])
        m = trimesh.creation.box(extents=2 * np.asarray(c.half_extents))
        return m.vertices, m.faces
    if isinstance(c, Capsule):
        a = np.asarray(c.half_axis, np.float64)
        L = float(np.linalg.norm(a))
        if d == 2:
            # The segment's end discs joined by a rectangle, built along +x then turned onto a.
            dv, df = _disc()
            parts_v = [dv * c.radius + [-L, 0.0], dv * c.radius + [L, 0.0],
                       np.array([[-L, -c.radius], [L, -c.radius], [L, c.radius], [-L, c.radius]])]
            parts_f = [df, df + len(dv), np.array([[0, 1, 2], [0, 2, 3]]) + 2 * len(dv)]
            v, f = np.concatenate(parts_v), np.concatenate(parts_f)
            ang = math.atan2(a[1], a[0])
            Rm = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
            return v @ Rm.T, f
        m = trimesh.creation.capsule(height=2 * L, radius=c.radius)  # along z, centred
        z = np.array([0.0, 0.0, 1.0])
        axis = a / L
        m.apply_transform(trimesh.geometry.align_vectors(z, axis))
        return m.vertices, m.faces
    if isinstance(c, HeightField):
        H = c.heights.numpy()
        if d == 2:
            xs = c.origin[0] + c.spacing[0] * np.arange(H.shape[0])
            lo = H.min() - 0.05
            v = np.concatenate([np.stack((xs, H), -1), np.stack((xs, np.full_like(xs, lo)), -1)])
            n = len(xs)
            k = np.arange(n - 1)
            f = np.concatenate([np.stack((k, k + n, k + 1), -1), np.stack((k + 1, k + n, k + 1 + n), -1)])
            return v, f
        n0, n2 = H.shape
        u = c.origin[0] + c.spacing[0] * np.arange(n0)
        w = c.origin[1] + c.spacing[1] * np.arange(n2)
        U, W = np.meshgrid(u, w, indexing="ij")
        v = np.stack((U, H, W), -1).reshape(-1, 3)
        i, j = np.meshgrid(np.arange(n0 - 1), np.arange(n2 - 1), indexing="ij")
        a0 = (i * n2 + j).ravel()
        f = np.concatenate([np.stack((a0, a0 + 1, a0 + n2), -1), np.stack((a0 + 1, a0 + n2 + 1, a0 + n2), -1)])
        return v, f
    if isinstance(c, MeshSDF):
        return c.mesh.vertices, c.mesh.faces
    if isinstance(c, SDFGrid):
        raise ValueError("export: a plain SDFGrid has no surface mesh to export (MeshSDF keeps its mesh)")
    raise TypeError(f"export: no mesh for {type(c).__name__}")


def collider_mesh(c: Collider, batch_index: int = 0):
    """``(vertices [V, 3], faces [F, 3])`` of a collider in world coordinates (2D: in z = 0)."""
    t = _np(c.t).reshape(-1, c.dim)
    t = t[batch_index if t.shape[0] > 1 else 0]
    if isinstance(c, HalfSpace):
        n = np.asarray(c.normal)
        e = HALF_SPACE_EXTENT
        if c.dim == 2:
            tan = np.array([-n[1], n[0]])
            v = np.array([t + e * tan, t - e * tan, t - e * tan - e * n, t + e * tan - e * n])
            return _to3(v), np.array([[0, 1, 2], [0, 2, 3]])
        a = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
        v = np.array([t + e * (sa * a + sb * b) for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
        return v, np.array([[0, 1, 2], [0, 2, 3]])
    Q = _np(c.Q).reshape(-1, c.dim, c.dim)
    Q = Q[batch_index if Q.shape[0] > 1 else 0]
    v, f = _local_mesh(c)
    return _to3(np.asarray(v) @ Q.T + t), np.asarray(f)


def export_rollout(directory: Union[str, os.PathLike], x, *, groups=None, colors=None, materials=None,
                   colliders: Union[None, Collider, Sequence[Collider], Callable[[int], Sequence[Collider]]] = None,
                   batch_index: int = 0, every: int = 1) -> List[str]:
    """One PLY per frame: ``particles_{t:05d}.ply`` and, with colliders, ``colliders_{t:05d}.ply``.

    Args:
        x: ``[T, N, dim]`` or ``[T, B, N, dim]`` trajectory (e.g. ``RolloutResult['x']``).
        groups / colors: per-particle group ids ``[N]`` (coloured like the renderer) or RGB ``[N, 3]``.
        materials: ``[N]`` material ids (``Simulator.material_id``): passive particles take their
            model's colour, as in the renderer's frames.
        colliders: static colliders, or a function of the frame index giving them
            (e.g. ``simulator.colliders.at``).
        batch_index: which batch element of a ``[T, B, N, dim]`` trajectory.
        every: write every ``every``-th frame; the last frame is always written.
    Returns:
        The paths written.
    """
    os.makedirs(directory, exist_ok=True)
    traj = _np(x)
    if traj.ndim == 4:
        traj = traj[:, batch_index]
    if traj.ndim != 3:
        raise ValueError(f"x must have shape [T, N, dim] or [T, B, N, dim], got {list(traj.shape)}")
    if not (isinstance(every, int) and every >= 1):
        raise ValueError(f"every must be an int >= 1, got {every!r}")
    rgb = particle_colors(traj.shape[1], groups=groups, colors=colors, materials=materials)
    at = colliders if callable(colliders) else (lambda t, cs=as_collider_list(colliders): cs)
    paths = []
    frames = list(range(0, traj.shape[0], every))
    if frames and frames[-1] != traj.shape[0] - 1:
        frames.append(traj.shape[0] - 1)  # the final state, whatever the stride
    for t in frames:
        paths.append(write_points_ply(os.path.join(directory, f"particles_{t:05d}.ply"), traj[t], rgb))
        cs = as_collider_list(at(t)) if colliders is not None else []
        if cs:
            vs, fs, off = [], [], 0
            for c in cs:
                v, f = collider_mesh(c, batch_index)
                vs.append(v)
                fs.append(f + off)
                off += len(v)
            paths.append(write_mesh_ply(os.path.join(directory, f"colliders_{t:05d}.ply"), np.concatenate(vs),
                                        np.concatenate(fs)))
    return paths
