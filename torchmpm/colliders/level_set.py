"""Meshes of a sampled signed distance, for export: the zero surface of a 3D grid (marching
tetrahedra) and the inside area of a 2D grid (its cells' triangles clipped to ``phi <= 0``).

Samples ``values[i]`` sit at ``origin + i * spacing``. Each cell is split into simplices (6
tetrahedra around its main diagonal in 3D, the Kuhn split that neighbouring cells share, so the
surface is closed wherever it stays inside the samples; 2 triangles in 2D), on which the
signed distance is taken as linear: the vertices lie on the zero set of the samples' linear
interpolant along simplex edges, within about a sample spacing of the collider's
(multilinear) zero set.
"""
from __future__ import annotations

import itertools
from typing import Sequence, Tuple

import numpy as np


def _corner_ids(shape: Sequence[int]) -> Tuple[np.ndarray, np.ndarray]:
    """Flat sample index ``[cells, 2^dim]`` of every cell's corners (bit d of the corner: +1 on axis d)
    and the corners' offsets ``[2^dim, dim]``."""
    dim = len(shape)
    offsets = np.array([[(c >> d) & 1 for d in range(dim)] for c in range(1 << dim)])
    cells = np.stack(np.meshgrid(*(np.arange(n - 1) for n in shape), indexing="ij"), -1).reshape(-1, dim)
    corners = cells[:, None, :] + offsets[None]
    return np.ravel_multi_index(tuple(corners[..., d] for d in range(dim)), tuple(shape)), offsets


def _simplices(dim: int) -> np.ndarray:
    """``[S, dim + 1]`` corner numbers of the Kuhn split of a cell: one path from corner 0 to the
    opposite corner per order of the axes."""
    out = []
    for axes in itertools.permutations(range(dim)):
        path, c = [0], 0
        for a in axes:
            c |= 1 << a
            path.append(c)
        out.append(path)
    return np.array(out)


def _edge_points(keys_a: np.ndarray, keys_b: np.ndarray, values: np.ndarray, points: np.ndarray):
    """The zero crossing of the linear interpolant on each sample edge ``(a, b)``, merged by edge.

    Returns ``(vertices [V, dim], index [E])``: edge e's crossing is ``vertices[index[e]]``.
    """
    lo, hi = np.minimum(keys_a, keys_b), np.maximum(keys_a, keys_b)
    key = lo * values.size + hi
    uniq, first, index = np.unique(key, return_index=True, return_inverse=True)
    a, b = lo[first], hi[first]
    t = values[a] / (values[a] - values[b])  # one end inside (< 0), the other not: no 0/0
    return points[a] + t[:, None] * (points[b] - points[a]), index.reshape(-1)


def _sample_points(shape: Sequence[int], origin: Sequence[float], spacing: Sequence[float]) -> np.ndarray:
    axes = [o + h * np.arange(n) for o, h, n in zip(origin, spacing, shape)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(shape))


def zero_surface(values: np.ndarray, origin: Sequence[float],
                 spacing: Sequence[float]) -> Tuple[np.ndarray, np.ndarray]:
    """``(vertices [V, 3], faces [F, 3])`` of the surface ``phi = 0`` of 3D samples ``[n0, n1, n2]``,
    faces oriented outwards (towards increasing ``phi``)."""
    values = np.asarray(values, np.float64)
    flat, points = values.reshape(-1), _sample_points(values.shape, origin, spacing)
    ids, _ = _corner_ids(values.shape)
    tets = ids[:, _simplices(3)].reshape(-1, 4)  # [T, 4] sample indices
    inside = flat[tets] < 0
    count = inside.sum(1)
    order = np.argsort(~inside, axis=1, kind="stable")  # inside corners first
    tets = np.take_along_axis(tets, order, 1)
    tris = []
    # One corner apart from the others: a triangle on its three edges.
    for k, lone in ((1, 0), (3, 3)):
        t = tets[count == k]
        rest = [j for j in range(4) if j != lone]
        tris.append(np.stack([np.stack((t[:, lone], t[:, j]), -1) for j in rest], 1))
    # Two inside (a, b), two outside (c, d): the quad ac, ad, bd, bc as two triangles.
    t = tets[count == 2]
    ac, ad, bd, bc = ((t[:, i], t[:, j]) for i, j in ((0, 2), (0, 3), (1, 3), (1, 2)))
    for tri in ((ac, ad, bd), (ac, bd, bc)):
        tris.append(np.stack([np.stack(e, -1) for e in tri], 1))
    edges = np.concatenate(tris)  # [F, 3 edges, 2 ends]
    if len(edges) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    vertices, index = _edge_points(edges[..., 0].reshape(-1), edges[..., 1].reshape(-1), flat, points)
    faces = index.reshape(-1, 3)
    # Orient each face along the gradient: from its edges' inside ends towards their outside ends.
    ends = points[edges.reshape(-1, 2)].reshape(-1, 3, 2, 3)
    inside_end = (flat[edges] < 0)[..., None]
    outward = (np.where(inside_end, -1.0, 1.0) * ends).sum((1, 2))
    v = vertices[faces]
    normal = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    flip = (normal * outward).sum(-1) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return vertices, faces


def inside_area(values: np.ndarray, origin: Sequence[float],
                spacing: Sequence[float]) -> Tuple[np.ndarray, np.ndarray]:
    """``(vertices [V, 2], faces [F, 3])`` triangulating the area ``phi <= 0`` of 2D samples ``[n0, n1]``."""
    values = np.asarray(values, np.float64)
    flat, points = values.reshape(-1), _sample_points(values.shape, origin, spacing)
    ids, _ = _corner_ids(values.shape)
    tri = ids[:, _simplices(2)].reshape(-1, 3)
    inside = flat[tri] <= 0
    count = inside.sum(1)
    order = np.argsort(~inside, axis=1, kind="stable")
    tri = np.take_along_axis(tri, order, 1)
    n = len(flat)
    t3, t1, t2 = tri[count == 3], tri[count == 1], tri[count == 2]
    faces, vertices = [t3], points
    # One inside corner a: the triangle (a, ab, ac); two, a and b: the quad (a, b, bc, ac) as two.
    ea = np.concatenate([t1[:, 0], t1[:, 0], t2[:, 1], t2[:, 0]])
    eb = np.concatenate([t1[:, 1], t1[:, 2], t2[:, 2], t2[:, 2]])
    if len(ea):
        cross, index = _edge_points(ea, eb, flat, points)
        ab, ac, bc, ac2 = np.split(index + n, [len(t1), 2 * len(t1), 2 * len(t1) + len(t2)])
        faces += [np.stack((t1[:, 0], ab, ac), -1), np.stack((t2[:, 0], t2[:, 1], bc), -1),
                  np.stack((t2[:, 0], bc, ac2), -1)]
        vertices = np.concatenate([points, cross])
    used, index = np.unique(np.concatenate(faces), return_inverse=True)
    return vertices[used], index.reshape(-1, 3)
