"""Collider test scenes: every shape, in 2D and 3D, cutting through the particle cloud of
``helpers.random_inputs(lo=0.3, hi=0.6)`` on a 12-node grid."""
from __future__ import annotations


import numpy as np
import torch

from torchmpm import colliders as C

D64 = torch.float64
#: Every shape of the table (torchmpm.colliders.SHAPES), in its order.
SHAPES = tuple(C.SHAPES)


def dims_of(shape: str):
    """The scene dimensions shape ``shape`` exists in (its class's ``dims``)."""
    return C.SHAPES[shape].dims


def _rotation(dim: int) -> torch.Tensor:
    if dim == 2:
        return C.rotation_2d(torch.tensor(0.3, dtype=D64))
    return C.axis_angle_to_matrix(torch.tensor([0.2, -0.3, 0.25], dtype=D64))


def pose(dim: int, moving: bool, batch: int = 0) -> dict:
    """Pose / velocity leaves (float64): t near the cloud's centre, a tilted Q, u and w."""
    t = torch.tensor([0.45, 0.43, 0.46][:dim], dtype=D64)
    u = torch.tensor([0.3, -0.2, 0.25][:dim], dtype=D64) * (1.0 if moving else 0.0)
    w = (torch.tensor(0.7, dtype=D64) if dim == 2 else torch.tensor([0.4, -0.6, 0.5], dtype=D64))
    w = w * (1.0 if moving else 0.0)
    out = dict(position=t, rotation=_rotation(dim), velocity=u, angular_velocity=w)
    if batch:
        g = torch.Generator().manual_seed(batch)
        for k, v in out.items():
            jitter = 0.02 * torch.randn((batch,) + v.shape, generator=g, dtype=D64)
            out[k] = v.expand((batch,) + v.shape) + (0 if k == "rotation" else jitter)
        if dim == 2:
            out["rotation"] = C.rotation_2d(0.3 + 0.1 * torch.arange(batch, dtype=D64))
    return out


_MESHES = {}


def _sphere_mesh():
    if "sphere" not in _MESHES:
        import trimesh

        _MESHES["sphere"] = trimesh.creation.icosphere(subdivisions=1, radius=0.12)
    return _MESHES["sphere"]


def _height_field(dim: int, kw: dict) -> C.Collider:
    if dim == 2:
        h = 0.04 * np.sin(np.linspace(0, 5, 9)) - 0.02
        return C.HeightField(h, 0.08, origin=-0.32, **kw)
    u, w = np.meshgrid(np.linspace(0, 4, 7), np.linspace(0, 3, 6), indexing="ij")
    return C.HeightField(0.04 * np.sin(u) * np.cos(w) - 0.02, [0.1, 0.11], origin=[-0.3, -0.28], **kw)


def _sdf_grid(dim: int, kw: dict) -> C.Collider:
    n = 13
    axes = np.meshgrid(*(np.linspace(-0.3, 0.3, n),) * dim, indexing="ij")
    scale = np.array([1.0, 1.4, 0.8][:dim]).reshape((dim,) + (1,) * dim)
    values = np.sqrt(((np.stack(axes) * scale) ** 2).sum(0)) - 0.12
    return C.SDFGrid(values, 0.6 / (n - 1), origin=[-0.3] * dim, **kw)


def _half_space(dim: int, kw: dict) -> C.Collider:
    kw.pop("rotation", None)
    return C.HalfSpace([0.3, 1.0, -0.2][:dim], **kw)


#: shape name -> builder(dim, pose and friction kwargs): one case per shape of the table.
BUILDERS = {
    "half_space": _half_space,
    "sphere": lambda dim, kw: C.Sphere(0.12, **kw),
    "box": lambda dim, kw: C.Box([0.12, 0.08, 0.1][:dim], **kw),
    "capsule": lambda dim, kw: C.Capsule([0.1, 0.03, 0.02][:dim], 0.07, **kw),
    "height_field": _height_field,
    "sdf_grid": _sdf_grid,
    "mesh": lambda dim, kw: C.MeshSDF(_sphere_mesh(), resolution=12, **kw),
}
if set(BUILDERS) != set(C.SHAPES):
    raise RuntimeError(f"tests/collider_cases.py: every shape of torchmpm.colliders.SHAPES needs a case; missing "
                       f"{sorted(set(C.SHAPES) - set(BUILDERS))}, unknown {sorted(set(BUILDERS) - set(C.SHAPES))}")


def make(shape: str, dim: int, friction: float, p: dict) -> C.Collider:
    """The collider ``shape`` (a key of ``torchmpm.colliders.SHAPES``) placed by the pose ``p`` (see :func:`pose`)."""
    if dim not in dims_of(shape):
        raise ValueError(f"shape {shape!r} exists in {dims_of(shape)}D, not {dim}D")
    return BUILDERS[shape](dim, dict(p, friction=friction))
