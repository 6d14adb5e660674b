"""Export a rollout for Blender / ParaView: particles as PLY point clouds (with group colours)
and colliders as PLY triangle meshes, one file per frame.

2D scenes are written in the z = 0 plane (colliders as flat triangulated shapes).
"""
from __future__ import annotations

import os
from typing import Callable, List, Sequence, Union

import numpy as np
import torch

from ..colliders import Collider, HalfSpace, as_collider_list
from .colors import particle_colors

#: Half size of the square drawn for a (boundless) half-space, around its point t (its home:
#: ``HalfSpace.mesh_extent``).
HALF_SPACE_EXTENT = HalfSpace.mesh_extent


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


def body_colliders(bodies) -> List[Collider]:
    """The free bodies of a frame as colliders at their pose: ``bodies`` is None, or a pair
    ``(RigidBodies, BodyState)`` (``BodyState`` of ``[B, nb, ...]`` tensors, e.g. ``state.bodies``).

    Raises:
        TypeError: anything else.
    """
    if bodies is None:
        return []
    if not (isinstance(bodies, tuple) and len(bodies) == 2 and hasattr(bodies[0], "colliders")):
        raise TypeError(f"bodies must be None or a pair (RigidBodies, BodyState), got {type(bodies).__name__}")
    system, state = bodies
    with torch.no_grad():
        return system.colliders(state.detach())


def collider_mesh(c: Collider, batch_index: int = 0):
    """``(vertices [V, 3], faces [F, 3])`` of a collider in world coordinates (2D: in z = 0): the shape's
    mesh in its frame (:meth:`~torchmpm.colliders.Collider.local_mesh`) placed by its pose."""
    t = _np(c.t).reshape(-1, c.dim)
    t = t[batch_index if t.shape[0] > 1 else 0]
    Q = _np(c.Q).reshape(-1, c.dim, c.dim)
    Q = Q[batch_index if Q.shape[0] > 1 else 0]
    v, f = c.local_mesh()
    return _to3(np.asarray(v) @ Q.T + t), np.asarray(f)


def export_rollout(directory: Union[str, os.PathLike], x, *, groups=None, colors=None, materials=None,
                   colliders: Union[None, Collider, Sequence[Collider], Callable[[int], Sequence[Collider]]] = None,
                   batch_index: int = 0, every: int = 1, bodies=None) -> List[str]:
    """One PLY per frame: ``particles_{t:05d}.ply``, with colliders ``colliders_{t:05d}.ply``, with free
    bodies ``bodies_{t:05d}.ply``.

    Args:
        x: ``[T, N, dim]`` or ``[T, B, N, dim]`` trajectory (e.g. ``RolloutResult['x']``).
        groups / colors: per-particle group ids ``[N]`` (coloured like the renderer) or RGB ``[N, 3]``.
        materials: ``[N]`` material ids (``Simulator.material_id``): passive particles take their
            model's colour, as in the renderer's frames.
        colliders: static colliders, or a function of the frame index giving them
            (e.g. ``simulator.colliders.at``).
        batch_index: which batch element of a ``[T, B, N, dim]`` trajectory.
        every: write every ``every``-th frame; the last frame is always written.
        bodies: free rigid bodies, ``(RigidBodies, BodyState)`` with the body state of every frame, its
            fields ``[T, B, nb, ...]`` (a rollout's ``record=("bodies",)``: ``(sim.bodies, result.bodies)``),
            written as triangle meshes at their pose.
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
    if bodies is not None:
        if not (isinstance(bodies, tuple) and len(bodies) == 2 and hasattr(bodies[0], "colliders")):
            raise TypeError(f"bodies must be a pair (RigidBodies, BodyState), got {type(bodies).__name__}")
        T_b = bodies[1].t.shape[0] if bodies[1].t.dim() == 4 else None
        if T_b != traj.shape[0]:
            raise ValueError(f"bodies' state must have one entry per frame, fields [T={traj.shape[0]}, B, nb, ...]; "
                             f"got t of shape {list(bodies[1].t.shape)}")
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
            paths.append(_write_meshes(os.path.join(directory, f"colliders_{t:05d}.ply"), cs, batch_index))
        if bodies is not None:
            frame = bodies[1].map(lambda f, t=t: f[t])  # the bodies' state of this frame, [B, nb, ...]
            paths.append(_write_meshes(os.path.join(directory, f"bodies_{t:05d}.ply"),
                                       body_colliders((bodies[0], frame)), batch_index))
    return paths


def _write_meshes(path: str, cs: Sequence[Collider], batch_index: int) -> str:
    vs, fs, off = [], [], 0
    for c in cs:
        v, f = collider_mesh(c, batch_index)
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    return write_mesh_ply(path, np.concatenate(vs), np.concatenate(fs))
