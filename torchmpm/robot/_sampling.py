"""Shared helpers of the builders: argument checks, lattices, jitter, group specs."""
from __future__ import annotations

import math
import numbers
from typing import List, Sequence, Tuple, Union

import numpy as np

from ..geometry.fit import fit_into, vector  # noqa: F401 (the builders import them from here)
from .robot import KINDS, ActuatorGroup

ActuatorSpec = Union[None, str, ActuatorGroup]


def check_dx(dx: float) -> float:
    """Validate the grid spacing ``dx`` (a finite number > 0)."""
    if isinstance(dx, bool) or not isinstance(dx, numbers.Real) or not math.isfinite(dx) or dx <= 0:
        raise ValueError(f"dx must be a finite number > 0, got {dx!r}")
    return float(dx)


def spacing(dx: float, particles_per_cell: int) -> float:
    """Lattice spacing ``h = dx / particles_per_cell`` after validating both."""
    dx = check_dx(dx)
    if isinstance(particles_per_cell, bool) or not isinstance(particles_per_cell, int) or particles_per_cell < 1:
        raise ValueError(f"particles_per_cell must be an int >= 1 (particles per cell per axis), "
                         f"got {particles_per_cell!r}")
    return dx / particles_per_cell


def check_jitter(jitter: float) -> float:
    """Validate ``jitter``, a fraction of the lattice spacing in ``[0, 1]``."""
    if not isinstance(jitter, (int, float)) or not (0.0 <= jitter <= 1.0):
        raise ValueError(f"jitter must be a number in [0, 1] (fraction of the lattice spacing), got {jitter!r}")
    return float(jitter)


def check_max_particles(estimate: float, max_particles: int, what: str, h: float, shrink: str) -> None:
    """Refuse before sampling when ``estimate`` exceeds ``max_particles``.

    ``shrink`` names the importer's ways to make the object smaller (an object
    in the wrong units is the usual cause of an absurd estimate).
    """
    if estimate > max_particles:
        raise ValueError(
            f"{what} would make about {int(round(estimate)):,} particles at lattice spacing {h:.4g}, "
            f"above max_particles={max_particles:,}. If the object is far larger than the simulation domain "
            f"(CAD files are often in millimetres), shrink it: {shrink}, or fit=(lower, upper) to fit it into "
            f"a box of the domain; otherwise use a larger dx or fewer particles_per_cell, or raise max_particles")


def centred_axis(lo: float, hi: float, h: float) -> np.ndarray:
    """Lattice coordinates of spacing ``h`` covering ``[lo, hi]``, symmetric about its middle.

    Points sit at cell centres, so a symmetric object gets a symmetric sampling.
    The tolerance absorbs float32 noise in mesh files (an extent of 0.30000001
    must give 30 points of spacing 0.01, not 31 shifted onto the faces).
    """
    n = max(1, int(math.ceil((hi - lo) / h - 1e-4)))
    mid = 0.5 * (lo + hi)
    return mid + (np.arange(n) + 0.5 - 0.5 * n) * h


def grid_points(axes: Sequence[np.ndarray]) -> np.ndarray:
    """All lattice points ``[M, dim]`` of the per-axis coordinates, C order (last axis fastest)."""
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], 1)


def jitter_points(points: np.ndarray, h: Union[float, np.ndarray], jitter: float, seed: int) -> np.ndarray:
    """Move each point by a seeded uniform offset in ``[-jitter/2, jitter/2] * h`` per axis.

    Breaking the lattice's regularity avoids the aliasing artefacts regular MPM
    samplings can show; the offset stays within the particle's own lattice cell.
    """
    if jitter == 0.0:
        return points
    rng = np.random.default_rng(seed)
    return points + (rng.random(points.shape) - 0.5) * jitter * np.asarray(h)


def default_fiber(dim: int) -> Tuple[float, ...]:
    """``e_y`` (the vertical axis), the fibre of the DiffTaichi and ChainQueen walkers."""
    return (0.0, 1.0) if dim == 2 else (0.0, 1.0, 0.0)


def actuator_group(actuator: ActuatorSpec, fiber, kind: str, dim: int) -> List[ActuatorGroup]:
    """The group list (empty for passive) of a builder's ``actuator``/``fiber``/``kind`` arguments."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    if actuator is None:
        return []
    if isinstance(actuator, ActuatorGroup):
        if len(actuator.fiber) != dim:
            raise ValueError(f"actuator {actuator.name!r} has a {len(actuator.fiber)}-d fiber, expected {dim}")
        return [actuator]
    if isinstance(actuator, str):
        fib = default_fiber(dim) if fiber is None else tuple(vector("fiber", fiber, dim))
        return [ActuatorGroup(actuator, fib, kind)]
    raise TypeError(f"actuator must be None (passive), a group name or an ActuatorGroup, got {actuator!r}")


def principal_axis(points: np.ndarray) -> Tuple[float, ...]:
    """Unit largest-variance direction ``[dim]`` of ``points [M, dim]``.

    The sign is fixed (largest component positive) so results are reproducible;
    fewer than two points fall back to :func:`default_fiber`.
    """
    dim = points.shape[1]
    if points.shape[0] < 2:
        return default_fiber(dim)
    cov = np.cov(points.T)
    w, v = np.linalg.eigh(cov)
    axis = v[:, int(np.argmax(w))]
    if axis[int(np.argmax(np.abs(axis)))] < 0:
        axis = -axis
    # Snap rounding noise so axis-aligned parts get exactly axis-aligned fibres.
    axis = np.where(np.abs(axis) < 1e-12, 0.0, axis)
    return tuple(float(a) for a in axis / np.linalg.norm(axis))


def kmeans(points: np.ndarray, k: int, seed: int = 0, iters: int = 100, fit_size: int = 50_000) -> np.ndarray:
    """Seeded k-means (k-means++ start, Lloyd iterations): labels ``[M]`` in ``0..k-1``.

    The centres are fitted on a seeded subsample of at most ``fit_size`` points
    (Lloyd's tail converges slowly on big lattices), then every point takes its
    nearest centre. Clusters are renumbered by their centroids' coordinates
    (x, then y, then z) so the numbering is stable and readable.
    """
    m = points.shape[0]
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"the number of groups k must be an int >= 1, got {k!r}")
    if k > m:
        raise ValueError(f"cannot split {m} particle(s) into k={k} groups: k-means needs at least one particle "
                         f"per group (sample more particles, e.g. with a smaller dx, or ask for fewer groups)")
    rng = np.random.default_rng(seed)
    fit = points if m <= fit_size else points[np.sort(rng.choice(m, fit_size, replace=False))]
    n = fit.shape[0]
    centres = [fit[rng.integers(n)]]
    d2 = ((fit - centres[0]) ** 2).sum(1)
    for _ in range(1, k):
        p = d2 / d2.sum() if d2.sum() > 0 else np.full(n, 1.0 / n)
        centres.append(fit[rng.choice(n, p=p)])
        d2 = np.minimum(d2, ((fit - centres[-1]) ** 2).sum(1))
    c = np.stack(centres)
    spread = max(float(np.ptp(fit, axis=0).max()), 1e-300)

    def nearest(x: np.ndarray) -> np.ndarray:
        # |p - c|^2 = |p|^2 - 2 p.c + |c|^2 as a matrix product: O(M k) memory, fast.
        return ((x ** 2).sum(1, keepdims=True) - 2.0 * x @ c.T + (c ** 2).sum(1)).argmin(1)

    labels = np.zeros(n, dtype=np.int64)
    for it in range(iters):
        new = nearest(fit)
        if it > 0 and np.array_equal(new, labels):
            break
        labels = new
        count = np.bincount(labels, minlength=k)
        sums = np.stack([np.bincount(labels, weights=fit[:, d], minlength=k) for d in range(fit.shape[1])], 1)
        nonempty = count > 0
        previous = c.copy()
        c[nonempty] = sums[nonempty] / count[nonempty, None]
        # Lattice data has exact ties that can flip a few labels forever; stop once
        # the centres have settled instead.
        if np.abs(c - previous).max() <= 1e-9 * spread:
            break
    labels = np.concatenate([nearest(points[s:s + 1_000_000]) for s in range(0, m, 1_000_000)])
    order = np.lexsort(tuple(np.round(c[:, d], 9) for d in reversed(range(points.shape[1]))))
    rank = np.empty(k, dtype=np.int64)
    rank[order] = np.arange(k)
    return rank[labels]
