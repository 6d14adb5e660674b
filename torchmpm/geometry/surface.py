"""Random points on a triangle surface (nearest-surface bounds, face labels)."""
from __future__ import annotations

import numpy as np


def surface_samples(triangles: np.ndarray, spacing: float, seed: int = 0, max_samples: int = 4_000_000):
    """Seeded random points on the triangles, about ``2 * area / spacing^2`` of them.

    Returns ``(points [S, 3], face [S])``; every face also contributes its centroid
    so that tiny faces are represented.
    """
    tri = np.asarray(triangles, dtype=np.float64)
    T = tri.shape[0]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    n = int(min(max_samples, 2.0 * area.sum() / (spacing * spacing)))
    rng = np.random.default_rng(seed)
    face = rng.choice(T, size=n, p=area / area.sum()) if area.sum() > 0 else rng.integers(T, size=n)
    r = rng.random((n, 2))
    flip = r.sum(1) > 1
    r[flip] = 1 - r[flip]  # fold the unit square onto the triangle: uniform barycentrics
    pts = tri[face, 0] + r[:, :1] * (tri[face, 1] - tri[face, 0]) + r[:, 1:] * (tri[face, 2] - tri[face, 0])
    return np.concatenate([pts, tri.mean(1)]), np.concatenate([face, np.arange(T)])
