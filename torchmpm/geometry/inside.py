"""Inside tests of triangle meshes on a regular lattice: exact parity scanlines, and winding numbers for open surfaces.

trimesh's ``contains`` needs the optional ``rtree`` (or embree) package and its
voxelizer marks every surface-touching voxel (an overestimate), so this module
does the classic parity scan instead: cast one ray per lattice column along z,
collect its crossings with all triangles (vectorised over triangle-column
pairs), and mark the lattice points with an odd number of crossings below them.
Work is ~(surface columns + lattice points), memory is bounded by chunking.
Several overlapping closed shells (a CAD multi-body export) take the nonzero
rule instead: the signed crossings below a point sum to its winding number, and
the point is inside where that is not zero (parity would hollow out the overlap).

A surface with holes (a scan) has no parity inside. For it the inside is where
the generalised winding number (Jacobson et al. 2013)
``w(p) = sum_triangles solid_angle(p) / (4 pi)`` exceeds 1/2. Summing solid
angles over every triangle for every lattice point costs ``points x triangles``;
instead :func:`boundary_caps` closes the surface S with a cone D over its
boundary (``boundary(S + D) = 0``, few triangles), so that
``w_S = w_{S+D} - w_D``: ``w_{S+D}`` is an integer counted exactly by signed ray
crossings (the scan above), and only ``w_D`` is summed by solid angles
(:func:`winding_numbers`), over the few cap triangles.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

# Rays are moved off the lattice by this irrational fraction of the spacing so they
# never pass exactly through an edge or vertex (which would count a crossing twice
# or not at all, e.g. on a box face's diagonal). It does not move any particle.
_RAY_SHIFT = (math.sqrt(2.0) * 1e-7, math.sqrt(3.0) * 1e-7)
_PAIR_CHUNK = 1 << 22
_CELL_CHUNK = 1 << 24
_POINT_CHUNK = 1 << 20


def _crossings(uv: np.ndarray, w: np.ndarray, nx: int, ny: int):
    """Column index, ``ceil(z)`` and winding step of every ray/triangle crossing.

    ``uv`` ``[T, 3, 2]`` are triangle vertices in column units (column ``(i, j)`` is
    the ray at ``(i, j)``), ``w`` ``[T, 3]`` heights in z-lattice units. The step
    is ``+1`` where the upward ray enters an outward-oriented (counter-clockwise)
    surface and ``-1`` where it leaves, so their sum below a point is its winding
    number with respect to a closed surface.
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
    cols, kz, step = [], [], []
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
        # The projected area is positive when the normal points up (+z): the ray leaves.
        step.append(-np.sign(area2[t[hit]]))
    if not cols:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
    return np.concatenate(cols), np.concatenate(kz), np.concatenate(step)


def inside_indices(triangles: np.ndarray, lower: np.ndarray, h: float, counts,
                   caps: Optional[np.ndarray] = None, nonzero: bool = False, with_winding: bool = False):
    """Flat C-order indices of the lattice points inside a mesh.

    Args:
        triangles: ``[T, 3, 3]`` float vertex coordinates.
        lower: ``[3]``: lattice point ``(i, j, k)`` sits at ``lower + (i, j, k) * h``.
        h: lattice spacing; counts: ``(nx, ny, nz)`` points per axis.
        caps: None for a closed surface: a point is inside when an odd number of
            surface crossings lie below it (``nonzero`` false), or when its winding
            number, the signed crossings below it, is not zero (``nonzero``: the
            union of several overlapping closed shells, which parity would hollow
            out where they overlap; needs every shell's faces wound consistently).
            For an open surface, the ``[C, 3, 3]`` cone of :func:`boundary_caps`:
            a point is inside when its generalised winding number
            ``w_{S+D} - w_D`` has magnitude above 1/2 (the magnitude, so a
            surface oriented inwards works too); ``nonzero`` changes nothing there.
        with_winding: also return the magnitude of each inside point's winding
            number (1 for the parity rule), e.g. 2 where two shells overlap.
    Returns:
        ``[M]`` int64 sorted indices ``(i * ny + j) * nz + k`` of the points inside;
        with ``with_winding``, ``(indices [M], |winding| [M] float64)``.
    """
    nx, ny, nz = (int(c) for c in counts)
    lower = np.asarray(lower, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.float64)
    if caps is not None:
        tri = np.concatenate([tri, np.asarray(caps, dtype=np.float64).reshape(-1, 3, 3)])
    uvw = (tri - lower) / h
    uv = uvw[..., :2] - np.asarray(_RAY_SHIFT)
    w = uvw[..., 2]
    if caps is not None:
        balls = _cap_balls(caps)
    out, winding = [], []
    # Slabs of columns along x bound the parity table's memory for large lattices.
    slab = max(1, _CELL_CHUNK // max(1, ny * (nz + 1)))
    umin, umax = uv[..., 0].min(1), uv[..., 0].max(1)
    for i0 in range(0, nx, slab):
        i1 = min(nx, i0 + slab)
        sel = (umax >= i0 - 1) & (umin <= i1)
        col, z, step = _crossings(uv[sel] - np.array([i0, 0.0]), w[sel], i1 - i0, ny)
        # Lattice point k is above a crossing at height z iff k >= ceil(z).
        k = np.clip(z, 0, nz).astype(np.int64)
        bins = col * (nz + 1) + k
        size = (i1 - i0) * ny * (nz + 1)
        if caps is None and not nonzero:
            toggles = np.bincount(bins, minlength=size)
            inside = (np.cumsum(toggles.reshape(-1, nz + 1)[:, :nz], axis=1) & 1).astype(bool).reshape(-1)
            magnitude = inside.astype(np.float64)
        elif caps is None:
            steps = np.bincount(bins, weights=step, minlength=size)
            magnitude = np.abs(np.cumsum(steps.reshape(-1, nz + 1)[:, :nz], axis=1).reshape(-1)).round()
            inside = magnitude > 0.5
        else:
            steps = np.bincount(bins, weights=step, minlength=size)
            closed_w = np.cumsum(steps.reshape(-1, nz + 1)[:, :nz], axis=1).reshape(-1)
            # |closed_w - w_D| > 1/2 is closed_w != 0 wherever |w_D| < 1/2, i.e. away from the
            # holes; the cap's solid angles are summed only at the points near them.
            inside = closed_w != 0
            magnitude = np.abs(closed_w)
            for f0 in range(0, closed_w.size, _POINT_CHUNK):
                f = np.arange(f0, min(f0 + _POINT_CHUNK, closed_w.size))
                ijk = np.stack(np.unravel_index(f, (i1 - i0, ny, nz)), 1).astype(np.float64)
                # The cap's winding number at the points the shifted rays stand for.
                ijk[:, 0] += i0
                ijk[:, :2] += np.asarray(_RAY_SHIFT)
                pts = lower + ijk * h
                near = _cap_bound(pts, *balls) > 0.25
                f, pts = f[near], pts[near]
                magnitude[f] = np.abs(closed_w[f] - winding_numbers(caps, pts))
                inside[f] = magnitude[f] > 0.5
        here = np.flatnonzero(inside)
        out.append(here + i0 * ny * nz)
        winding.append(magnitude[here])
    idx = np.concatenate(out) if out else np.zeros(0, np.int64)
    if with_winding:
        return idx, (np.concatenate(winding) if winding else np.zeros(0))
    return idx


def _cap_balls(caps: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Centre ``[R, 3]`` and radius ``[R]`` of a ball around each rim's cone (its apex, the shared vertex 2)."""
    caps = np.asarray(caps, dtype=np.float64).reshape(-1, 3, 3)
    centres, rim = np.unique(caps[:, 2], axis=0, return_inverse=True)
    reach = np.linalg.norm(caps[:, :2] - caps[:, 2:3], axis=2).max(1)
    radii = np.zeros(centres.shape[0])
    np.maximum.at(radii, rim.reshape(-1), reach)
    return centres, radii


def _cap_bound(points: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """``[P]`` bound on ``|w_D|``: the summed solid angles of the rims' balls over ``4 pi``.

    A cone inside a ball seen from ``p`` covers at most the ball's disc on the
    sphere of directions, once per turn of its rim; rims of a surface turn
    once, and the caller's threshold (1/4 for a decision at 1/2) allows two.
    """
    bound = np.zeros(points.shape[0])
    for c, rho in zip(centres, radii):
        d2 = ((points - c) ** 2).sum(1)
        cos = np.sqrt(np.clip(1.0 - rho * rho / np.maximum(d2, 1e-300), 0.0, 1.0))
        bound += np.where(d2 > rho * rho, 0.5 * (1.0 - cos), 1.0)
    return bound


def winding_numbers(triangles: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Generalised winding number of each point with respect to the triangles.

    ``w(p) = sum_t Omega_t(p) / (4 pi)`` with ``Omega_t`` the signed solid angle
    of triangle ``t`` seen from ``p`` (van Oosterom and Strackee's formula):
    1 inside and 0 outside a closed outward-oriented surface, in between near
    the holes of an open one.

    Args:
        triangles: ``[T, 3, 3]`` vertex coordinates (counter-clockwise seen from outside).
        points: ``[P, 3]``.
    Returns:
        ``[P]`` float64. Work is ``P x T``, in chunks of about ``_PAIR_CHUNK`` pairs.
    """
    tri = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(pts.shape[0])
    if tri.shape[0] == 0:
        return out
    # Relative to one centre, so the expanded dot products below lose no precision.
    centre = 0.5 * (tri.reshape(-1, 3).min(0) + tri.reshape(-1, 3).max(0))
    A, B, C = (tri[:, k] - centre for k in range(3))
    # det[a, b, c] with a = A - p, ... is A.(B x C) - p.((B - A) x (C - A)): one product per pair.
    triple = np.einsum("ij,ij->i", A, np.cross(B, C))
    normal = np.cross(B - A, C - A)
    AB, AC, BC = (np.einsum("ij,ij->i", X, Y) for X, Y in ((A, B), (A, C), (B, C)))
    AA, BB, CC = (np.einsum("ij,ij->i", X, X) for X in (A, B, C))
    chunk = max(1, _PAIR_CHUNK // (4 * tri.shape[0]))
    for s in range(0, pts.shape[0], chunk):
        p = pts[s:s + chunk] - centre
        pp = np.einsum("ij,ij->i", p, p)[:, None]
        pA, pB, pC = p @ A.T, p @ B.T, p @ C.T
        la = np.sqrt(np.maximum(AA - 2 * pA + pp, 0.0))
        lb = np.sqrt(np.maximum(BB - 2 * pB + pp, 0.0))
        lc = np.sqrt(np.maximum(CC - 2 * pC + pp, 0.0))
        num = triple - p @ normal.T
        den = (la * lb * lc + (AB - pA - pB + pp) * lc + (AC - pA - pC + pp) * lb
               + (BC - pB - pC + pp) * la)
        out[s:s + chunk] = np.arctan2(num, den).sum(1) / (2.0 * math.pi)
    return out


@dataclass
class Openness:
    """How far a surface is from closed (for the warning of an open mesh).

    ``open_edges``: edges whose faces do not cancel (a hole's rim, or faces that
    disagree on orientation); ``holes``: connected rims; ``hole_area``: the
    summed area of the rims' spanning cones, projected flat (the area of a
    planar hole); ``surface_area``: the mesh's area.
    """

    open_edges: int
    holes: int
    hole_area: float
    surface_area: float


def boundary_caps(vertices: np.ndarray, faces: np.ndarray) -> Tuple[np.ndarray, Openness]:
    """Triangles ``[C, 3, 3]`` that close the surface, and how open it was.

    The boundary chain of the faces (each undirected edge with the number of
    times it is used in one direction minus the other) is coned from the
    centroid of each connected rim: edge ``u -> v`` of the boundary gets the cap
    triangle ``(v, u, apex)``, repeated for edges used more than once. The
    spokes of a rim cancel, so faces plus caps have no boundary. No caps for a
    closed surface.
    """
    faces = np.asarray(faces, dtype=np.int64)
    v = np.asarray(vertices, dtype=np.float64)
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    lo, hi = directed.min(1), directed.max(1)
    keys, inv = np.unique(np.stack([lo, hi], 1), axis=0, return_inverse=True)
    net = np.bincount(inv.reshape(-1), weights=np.where(directed[:, 0] == lo, 1.0, -1.0),
                      minlength=keys.shape[0]).round().astype(np.int64)
    rim = np.flatnonzero(net)
    area = 0.5 * float(np.linalg.norm(np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]]),
                                      axis=1).sum()) if faces.size else 0.0
    if rim.size == 0:
        return np.zeros((0, 3, 3)), Openness(0, 0, 0.0, area)
    # Boundary edges oriented as the faces use them (u -> v), repeated |net| times.
    e = keys[rim]
    e = np.where((net[rim] > 0)[:, None], e, e[:, ::-1])
    e = np.repeat(e, np.abs(net[rim]), axis=0)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    nodes, local = np.unique(e, return_inverse=True)
    local = local.reshape(-1, 2)
    graph = coo_matrix((np.ones(local.shape[0]), (local[:, 0], local[:, 1])), shape=(nodes.size, nodes.size))
    n_rims, label = connected_components(graph, directed=False)
    apex = np.stack([np.bincount(label, weights=v[nodes, d], minlength=n_rims) for d in range(3)], 1)
    apex /= np.bincount(label, minlength=n_rims)[:, None]
    rim_of = label[local[:, 0]]
    caps = np.stack([v[e[:, 1]], v[e[:, 0]], apex[rim_of]], 1)
    vector_area = 0.5 * np.cross(caps[:, 1] - caps[:, 0], caps[:, 2] - caps[:, 0])
    per_rim = np.stack([np.bincount(rim_of, weights=vector_area[:, d], minlength=n_rims) for d in range(3)], 1)
    return caps, Openness(int(rim.size), int(n_rims), float(np.linalg.norm(per_rim, axis=1).sum()), area)


def enclosed_volume(triangles: np.ndarray, caps: Optional[np.ndarray] = None) -> float:
    """Signed volume ``sum det(a, b, c) / 6`` bounded by the triangles plus their caps (``[T, 3, 3]``)."""
    tri = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
    if caps is not None:
        tri = np.concatenate([tri, np.asarray(caps, dtype=np.float64).reshape(-1, 3, 3)])
    if tri.shape[0] == 0:
        return 0.0
    c = tri.reshape(-1, 3).mean(0)  # any origin works for a closed chain; the centre keeps precision
    a, b, d = (tri[:, k] - c for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, d)).sum() / 6.0)
