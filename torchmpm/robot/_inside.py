"""Exact inside test of a closed triangle mesh on a regular lattice, by scanlines.

trimesh's ``contains`` needs the optional ``rtree`` (or embree) package and its
voxelizer marks every surface-touching voxel (an overestimate), so this module
does the classic parity scan instead: cast one ray per lattice column along z,
collect its crossings with all triangles (vectorised over triangle-column
pairs), and mark the lattice points with an odd number of crossings below them.
Work is ~(surface columns + lattice points), memory is bounded by chunking.
"""
from __future__ import annotations

import math

import numpy as np

# Rays are moved off the lattice by this irrational fraction of the spacing so they
# never pass exactly through an edge or vertex (which would count a crossing twice
# or not at all, e.g. on a box face's diagonal). It does not move any particle.
_RAY_SHIFT = (math.sqrt(2.0) * 1e-7, math.sqrt(3.0) * 1e-7)
_PAIR_CHUNK = 1 << 22
_CELL_CHUNK = 1 << 24


def _crossings(uv: np.ndarray, w: np.ndarray, nx: int, ny: int):
    """Column index and ``ceil(z)`` of every ray/triangle crossing.

    ``uv`` ``[T, 3, 2]`` are triangle vertices in column units (column ``(i, j)`` is
    the ray at ``(i, j)``), ``w`` ``[T, 3]`` heights in z-lattice units.
    """
    u, v = uv[..., 0], uv[..., 1]
    i_lo = np.clip(np.ceil(u.min(1)), 0, nx).astype(np.int64)
    i_hi = np.clip(np.floor(u.max(1)), -1, nx - 1).astype(np.int64)
    j_lo = np.clip(np.ceil(v.min(1)), 0, ny).astype(np.int64)
    j_hi = np.clip(np.floor(v.max(1)), -1, ny - 1).astype(np.int64)
    ni = np.maximum(i_hi - i_lo + 1, 0)
    nj = np.maximum(j_hi - j_lo + 1, 0)
    area2 = (u[:, 1] - u[:, 0]) * (v[:, 2] - v[:, 0]) - (u[:, 2] - u[:, 0]) * (v[:, 1] - v[:, 0])
    # Triangles seen edge-on by the rays (walls parallel to z) are never crossed.
    npair = np.where(np.abs(area2) > 1e-12, ni * nj, 0)
    keep = np.flatnonzero(npair)
    cols, kz = [], []
    start = 0
    while start < keep.size:
        # Take triangles until the chunk holds about _PAIR_CHUNK pairs.
        csum = np.cumsum(npair[keep[start:]])
        stop = start + max(1, int(np.searchsorted(csum, _PAIR_CHUNK, side="right")))
        t_idx = keep[start:stop]
        start = stop
        counts = npair[t_idx]
        t = np.repeat(t_idx, counts)
        local = np.arange(t.size) - np.repeat(np.cumsum(counts) - counts, counts)
        i = i_lo[t] + local // nj[t]
        j = j_lo[t] + local % nj[t]
        du, dv = i - u[t, 0], j - v[t, 0]
        b1 = (du * (v[t, 2] - v[t, 0]) - (u[t, 2] - u[t, 0]) * dv) / area2[t]
        b2 = ((u[t, 1] - u[t, 0]) * dv - du * (v[t, 1] - v[t, 0])) / area2[t]
        b0 = 1.0 - b1 - b2
        hit = (b0 >= 0) & (b1 >= 0) & (b2 >= 0)
        z = b0[hit] * w[t[hit], 0] + b1[hit] * w[t[hit], 1] + b2[hit] * w[t[hit], 2]
        cols.append(i[hit] * ny + j[hit])
        kz.append(np.ceil(z))
    if not cols:
        return np.zeros(0, np.int64), np.zeros(0)
    return np.concatenate(cols), np.concatenate(kz)


def inside_indices(triangles: np.ndarray, lower: np.ndarray, h: float, counts) -> np.ndarray:
    """Flat C-order indices of the lattice points inside a closed mesh.

    Args:
        triangles: ``[T, 3, 3]`` float vertex coordinates.
        lower: ``[3]``: lattice point ``(i, j, k)`` sits at ``lower + (i, j, k) * h``.
        h: lattice spacing; counts: ``(nx, ny, nz)`` points per axis.
    Returns:
        ``[M]`` int64 sorted indices ``(i * ny + j) * nz + k`` of the points that
        lie inside (odd number of surface crossings below them).
    """
    nx, ny, nz = (int(c) for c in counts)
    tri = np.asarray(triangles, dtype=np.float64)
    uvw = (tri - np.asarray(lower, dtype=np.float64)) / h
    uv = uvw[..., :2] - np.asarray(_RAY_SHIFT)
    w = uvw[..., 2]
    out = []
    # Slabs of columns along x bound the parity table's memory for large lattices.
    slab = max(1, _CELL_CHUNK // max(1, ny * (nz + 1)))
    umin, umax = uv[..., 0].min(1), uv[..., 0].max(1)
    for i0 in range(0, nx, slab):
        i1 = min(nx, i0 + slab)
        sel = (umax >= i0 - 1) & (umin <= i1)
        col, z = _crossings(uv[sel] - np.array([i0, 0.0]), w[sel], i1 - i0, ny)
        # Lattice point k is above a crossing at height z iff k >= ceil(z).
        k = np.clip(z, 0, nz).astype(np.int64)
        toggles = np.bincount(col * (nz + 1) + k, minlength=(i1 - i0) * ny * (nz + 1))
        parity = np.cumsum(toggles.reshape(-1, nz + 1)[:, :nz], axis=1) & 1
        out.append(np.flatnonzero(parity) + i0 * ny * nz)
    return np.concatenate(out) if out else np.zeros(0, np.int64)
