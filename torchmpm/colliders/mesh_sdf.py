"""The signed distance of a triangle mesh on a regular grid (for :class:`torchmpm.colliders.MeshSDF`).

trimesh's own proximity queries need the optional rtree package, so the
distance is computed here: exact point-triangle distances (Ericson,
"Real-Time Collision Detection" 5.1.5), vectorised over blocks of grid points
against the triangles that can be nearest to the block (culled with an upper
bound from the nearest surface sample). The sign is the inside test of the
mesh robots (:mod:`torchmpm.geometry.inside`): parity for a closed surface,
generalised winding number for one with holes (closed by its caps).
"""
from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING, List, Optional, Tuple

import numpy as np

if TYPE_CHECKING:
    import trimesh

_BLOCK = 4          # grid points per block edge
_PAIR_CHUNK = 1 << 21


def load_mesh(mesh) -> Tuple["trimesh.Trimesh", str]:
    """``mesh`` (a ``trimesh.Trimesh`` or a path trimesh loads) and a label naming it for messages."""
    import trimesh

    label = "the MeshSDF mesh"
    if isinstance(mesh, (str, os.PathLike)):
        label = f"the MeshSDF mesh {os.fspath(mesh)!r}"
        try:
            mesh = trimesh.load(os.fspath(mesh), force="mesh")
        except Exception as exc:  # trimesh raises many kinds
            raise ValueError(f"MeshSDF: trimesh could not read {os.fspath(mesh)!r}: {exc}") from exc
    if not isinstance(mesh, trimesh.Trimesh):
        raise TypeError(f"MeshSDF: mesh must be a trimesh.Trimesh or a path, got {type(mesh).__name__}")
    if len(mesh.faces) == 0:
        raise ValueError(f"MeshSDF: {label} has no faces")
    return mesh, label


def fitted_mesh(mesh, fit) -> Tuple["trimesh.Trimesh", List[float]]:
    """A copy of ``mesh`` scaled to fit the world box ``fit = (lower, upper)`` (as ``Robot.from_mesh``'s
    ``fit``: uniformly, bounding-box lower corner at ``lower``), centred on its bounding box, and the
    world position of that centre: placed there it lies in the box."""
    from ..geometry.fit import fit_into

    lo, hi = np.asarray(mesh.bounds[0], np.float64), np.asarray(mesh.bounds[1], np.float64)
    factor, lower = fit_into(lo, hi, fit, 3)
    out = mesh.copy()
    out.apply_translation(-0.5 * (lo + hi))
    out.apply_scale(factor)
    return out, (lower + 0.5 * factor * (hi - lo)).tolist()


def _dist2_point_triangles(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Squared distances ``[P, T]`` from points ``[P, 3]`` to triangles ``[T, 3, 3]``."""
    a, b, c = (tri[None, :, k] for k in range(3))
    p = p[:, None]
    ab, ac, ap = b - a, c - a, p - a
    dot = lambda u, v: (u * v).sum(-1)  # noqa: E731
    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp = p - b
    d3, d4 = dot(ab, bp), dot(ac, bp)
    cp = p - c
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v_in = np.where(denom != 0, vb / denom, 0.0)
        w_in = np.where(denom != 0, vc / denom, 0.0)
        t_ab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        t_ac = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        e_bc = (d4 - d3) + (d5 - d6)
        t_bc = np.where(e_bc != 0, (d4 - d3) / e_bc, 0.0)
    # Barycentric (v, w) of the closest point, region by region (later assignments win).
    v, w = v_in, w_in
    m = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    v, w = np.where(m, 1 - t_bc, v), np.where(m, t_bc, w)
    m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    v, w = np.where(m, 0.0, v), np.where(m, t_ac, w)
    m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    v, w = np.where(m, t_ab, v), np.where(m, 0.0, w)
    m = (d6 >= 0) & (d5 <= d6)
    v, w = np.where(m, 0.0, v), np.where(m, 1.0, w)
    m = (d3 >= 0) & (d4 <= d3)
    v, w = np.where(m, 1.0, v), np.where(m, 0.0, w)
    m = (d1 <= 0) & (d2 <= 0)
    v, w = np.where(m, 0.0, v), np.where(m, 0.0, w)
    q = a + v[..., None] * ab + w[..., None] * ac
    return ((p - q) ** 2).sum(-1)


def unsigned_distance(points: np.ndarray, triangles: np.ndarray, sample_spacing: float) -> np.ndarray:
    """Exact distance ``[P]`` from each point to the nearest of ``triangles`` ``[T, 3, 3]``.

    ``points`` are processed in the given order in blocks of ``_BLOCK^3``; callers
    pass them block-ordered for tight culling.
    """
    from scipy.spatial import cKDTree

    from ..geometry.surface import surface_samples

    samples, _ = surface_samples(triangles, sample_spacing)
    samples = np.concatenate([samples, triangles.reshape(-1, 3)])
    upper, _ = cKDTree(samples).query(points)  # any surface point bounds the distance from above
    t_lo, t_hi = triangles.min(1), triangles.max(1)
    out = np.empty(len(points))
    nb = _BLOCK ** 3
    for s in range(0, len(points), nb):
        p = points[s:s + nb]
        lo, hi = p.min(0), p.max(0)
        # Distance between the block's box and each triangle's box: a lower bound for every point.
        gap = np.maximum(0.0, np.maximum(t_lo - hi, lo - t_hi))
        cand = np.flatnonzero((gap ** 2).sum(1) <= upper[s:s + nb].max() ** 2 * (1 + 1e-9) + 1e-300)
        best = np.full(len(p), np.inf)
        step = max(1, _PAIR_CHUNK // max(1, len(p)))
        for c0 in range(0, len(cand), step):
            best = np.minimum(best, _dist2_point_triangles(p, triangles[cand[c0:c0 + step]]).min(1))
        out[s:s + nb] = np.sqrt(best)
    return out


def mesh_sdf_grid(mesh, *, resolution: int = 32, spacing: Optional[float] = None,
                  padding: Optional[float] = None,
                  caps: Optional[np.ndarray] = None) -> Tuple[np.ndarray, Tuple[float, ...], float]:
    """Signed distance of ``mesh`` (negative inside) on a grid around it.

    Returns ``(values [n0, n1, n2], origin (3 floats), spacing)``; sample ``i`` sits at
    ``origin + i * spacing``. Without ``spacing``, the longest side of the sampled box
    has ``resolution`` samples; the box extends ``padding`` (default 3 samples) beyond
    the mesh's bounds. ``caps`` ``[C, 3, 3]``: the triangles that close an open surface
    (:func:`torchmpm.geometry.solid.solid`), for its winding-number inside; the
    distance is to the mesh's own triangles.
    """
    from ..geometry.inside import inside_indices

    lo, hi = np.asarray(mesh.bounds[0], np.float64), np.asarray(mesh.bounds[1], np.float64)
    ext = float((hi - lo).max())
    if not ext > 0:
        raise ValueError("MeshSDF: the mesh has zero extent")
    if spacing is None:
        if not (isinstance(resolution, int) and resolution >= 8):
            raise ValueError(f"MeshSDF: resolution must be an int >= 8, got {resolution!r}")
        h = (ext + 2 * padding) / (resolution - 1) if padding is not None else ext / (resolution - 7)
    else:
        h = float(spacing)
        if not (math.isfinite(h) and h > 0):
            raise ValueError(f"MeshSDF: spacing must be finite and > 0, got {spacing!r}")
    pad = 3 * h if padding is None else float(padding)
    if not (math.isfinite(pad) and pad >= 0):
        raise ValueError(f"MeshSDF: padding must be finite and >= 0, got {padding!r}")
    counts = np.ceil((hi - lo + 2 * pad) / h - 1e-9).astype(np.int64) + 1
    if int(np.prod(counts)) > 1 << 26:
        raise ValueError(f"MeshSDF: {tuple(int(c) for c in counts)} samples is too many; use a coarser spacing")
    origin = 0.5 * (lo + hi) - 0.5 * (counts - 1) * h
    tri = np.asarray(mesh.triangles, np.float64)
    # Points in blocks of _BLOCK^3 (for culling), then scattered back to C order.
    idx = np.stack(np.meshgrid(*(np.arange(c) for c in counts), indexing="ij"), -1).reshape(-1, 3)
    block = idx // _BLOCK
    order = np.lexsort((idx[:, 2], idx[:, 1], idx[:, 0], block[:, 2], block[:, 1], block[:, 0]))
    dist = np.empty(len(idx))
    dist[order] = unsigned_distance(origin + idx[order] * h, tri, 0.5 * h)
    inside = np.zeros(len(idx), bool)
    inside[inside_indices(tri, origin, h, counts, caps)] = True
    values = np.where(inside, -dist, dist).reshape(tuple(int(c) for c in counts))
    return values, tuple(float(o) for o in origin), float(h)
