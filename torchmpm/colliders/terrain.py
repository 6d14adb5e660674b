"""Terrain builders: :class:`~torchmpm.colliders.HeightField` colliders from a function, an array,
a grey-scale image, or seeded random rough ground.

Heights are sampled on a regular grid over the horizontal axes of the
collider frame (axis 0 in 2D; axes 0 and 2 in 3D), up being its axis 1.
``extent`` gives the sampled horizontal range: ``(x0, x1)`` in 2D,
``((x0, x1), (z0, z1))`` in 3D.
"""
from __future__ import annotations

import math
import os
from typing import Callable, Optional, Sequence, Tuple, Union

import numpy as np

from .shapes import HeightField

__all__ = ["from_array", "from_function", "from_image", "rough", "Extent"]

Extent = Union[Tuple[float, float], Tuple[Tuple[float, float], Tuple[float, float]]]


def _axes(dim: int, extent, samples) -> Tuple[list, list]:
    """Per horizontal axis: (lo, hi) and sample counts."""
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    nh = dim - 1
    ext = [tuple(extent)] if nh == 1 else [tuple(e) for e in extent]
    if len(ext) != nh or any(len(e) != 2 for e in ext):
        want = "(x0, x1)" if nh == 1 else "((x0, x1), (z0, z1))"
        raise ValueError(f"extent must be {want} for a {dim}D terrain, got {extent!r}")
    ext = [(float(a), float(b)) for a, b in ext]
    if not all(math.isfinite(a) and math.isfinite(b) and b > a for a, b in ext):
        raise ValueError(f"extent must be finite ranges with hi > lo, got {extent!r}")
    n = [samples] * nh if isinstance(samples, int) else list(samples)
    if len(n) != nh or not all(isinstance(k, int) and k >= 2 for k in n):
        raise ValueError(f"samples must be an int >= 2 (or {nh} of them), got {samples!r}")
    return ext, n


def _field(heights: np.ndarray, ext, n, **pose) -> HeightField:
    spacing = [(b - a) / (k - 1) for (a, b), k in zip(ext, n)]
    origin = [a for a, _ in ext]
    return HeightField(heights, spacing, origin=origin, **pose)


def from_array(heights, extent: Extent, **pose) -> HeightField:
    """A height field whose samples ``heights`` (``[n0]`` for 2D, ``[n0, n2]`` for 3D) span ``extent``.

    ``pose``: position, rotation, velocity, angular_velocity, friction (see ``Collider``).
    """
    h = np.asarray(heights, dtype=np.float64)
    if h.ndim not in (1, 2):
        raise ValueError(f"heights must be [n0] (2D) or [n0, n2] (3D), got shape {list(h.shape)}")
    ext, n = _axes(h.ndim + 1, extent, list(h.shape))
    return _field(h, ext, n, **pose)


def from_function(fn: Callable, extent: Extent, samples: Union[int, Sequence[int]], *, dim: int = 2,
                  **pose) -> HeightField:
    """Heights ``fn(x)`` (2D) or ``fn(x, z)`` (3D, broadcasting numpy arrays) at ``samples`` points per axis."""
    ext, n = _axes(dim, extent, samples)
    coords = [np.linspace(a, b, k) for (a, b), k in zip(ext, n)]
    if dim == 2:
        h = fn(coords[0])
    else:
        X, Z = np.meshgrid(coords[0], coords[1], indexing="ij")
        h = fn(X, Z)
    h = np.broadcast_to(np.asarray(h, dtype=np.float64), tuple(n)).copy()
    return _field(h, ext, n, **pose)


def from_image(image, extent: Extent, height_range: Tuple[float, float], *, dim: int = 3,
               **pose) -> HeightField:
    """Heights from a grey-scale image (a path imageio reads, or an array): black is
    ``height_range[0]``, white ``height_range[1]``.

    3D: pixel row ``i``, column ``j`` is sample ``[i, j]`` (rows along frame axis 0,
    columns along axis 2). 2D: each column's mean over the rows is a sample along axis 0.
    Colour images are converted to grey by their channel mean (alpha ignored).
    """
    if isinstance(image, (str, os.PathLike)):
        import imageio.v3 as iio

        img = np.asarray(iio.imread(os.fspath(image)), dtype=np.float64)
    else:
        img = np.asarray(image, dtype=np.float64)
    if img.ndim == 3:
        img = img[..., :3].mean(-1) if img.shape[-1] in (3, 4) else img.mean(-1)
    if img.ndim != 2 or min(img.shape) < 1:
        raise ValueError(f"image must be a 2D grey-scale or colour image, got shape {list(img.shape)}")
    lo, hi = (float(v) for v in height_range)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"height_range must be finite, got {height_range!r}")
    scale = 65535.0 if img.max() > 255 else 255.0 if img.max() > 1 else 1.0
    g = lo + (hi - lo) * (img / scale)
    h = g.mean(0) if dim == 2 else g
    return from_array(h, extent, **pose)


def rough(extent: Extent, samples: Union[int, Sequence[int]], *, dim: int = 2, amplitude: float = 0.02,
          base: float = 0.0, wavelength: Optional[float] = None, seed: int = 0, **pose) -> HeightField:
    """Seeded random rough ground: ``base`` plus a sum of random sinusoids (the same for a seed).

    The modes' wavelengths lie between ``wavelength`` (default: a tenth of the extent)
    and the extent, with amplitudes falling with frequency; the heights are scaled so
    that their largest deviation from ``base`` is ``amplitude``.
    """
    ext, n = _axes(dim, extent, samples)
    if not (math.isfinite(amplitude) and amplitude >= 0):
        raise ValueError(f"amplitude must be finite and >= 0, got {amplitude!r}")
    size = max(b - a for a, b in ext)
    lam_min = size / 10 if wavelength is None else float(wavelength)
    if not (math.isfinite(lam_min) and lam_min > 0):
        raise ValueError(f"wavelength must be finite and > 0, got {wavelength!r}")
    rng = np.random.default_rng(seed)
    coords = np.meshgrid(*(np.linspace(a, b, k) for (a, b), k in zip(ext, n)), indexing="ij")
    h = np.zeros(tuple(n))
    for _ in range(16):
        lam = math.exp(rng.uniform(math.log(lam_min), math.log(size)))
        direction = rng.normal(size=dim - 1)
        direction /= np.linalg.norm(direction) or 1.0
        phase = rng.uniform(0, 2 * math.pi)
        arg = sum(d * c for d, c in zip(direction, coords)) * (2 * math.pi / lam) + phase
        h += lam * np.sin(arg)
    peak = np.abs(h).max()
    h = base + (amplitude / peak if peak > 0 else 0.0) * h
    return _field(h, ext, n, **pose)
