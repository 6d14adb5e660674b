"""Primitive shapes sampled on a particle lattice: boxes, spheres (disks), cylinders.

Each builder returns a :class:`~torchmpm.robot.Robot` made of one shape, passive
or forming one actuator group; combine them with ``+`` (or
:meth:`Robot.combine`) to build a robot. The lattice spacing is
``h = dx / particles_per_cell``; docs/physics.md's convention (2 per axis, ``V_p =
(dx/2)^dim``) is the default.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np

from ._sampling import (ActuatorSpec, actuator_group, check_jitter, grid_points, jitter_points,
                        spacing, vector)
from ..materials import MaterialLike
from .robot import Robot

COUNT_RULES = ("round", "floor", "floor_cells")


def _robot(points: np.ndarray, volume: float, actuator: ActuatorSpec, fiber, kind: str, fixed: bool,
           material: MaterialLike, E: float, nu: float, density: float) -> Robot:
    dim = points.shape[1]
    groups = actuator_group(actuator, fiber, kind, dim)
    group = np.full(points.shape[0], 0 if groups else -1, dtype=np.int64)
    return Robot(points, particle_volume=volume, E=E, nu=nu, density=density, group=group, groups=groups,
                 material=material, fixed=bool(fixed))


def _count(size: float, dx: float, ppc: int, rule: str) -> int:
    h = dx / ppc
    if rule == "round":
        return max(1, int(round(size / h)))
    # The 1e-9 guards against 0.3 / (1/128) landing just below an integer.
    if rule == "floor":
        return max(1, int(math.floor(size / h + 1e-9)))
    if rule == "floor_cells":
        return max(1, int(math.floor(size / dx + 1e-9)) * ppc)
    raise ValueError(f"count must be one of {COUNT_RULES}, got {rule!r}")


def box(lower: Sequence[float], size: Sequence[float], *, dx: float = 1 / 64, particles_per_cell: int = 2,
        count: str = "round", jitter: float = 0.0, seed: int = 0, actuator: ActuatorSpec = None,
        fiber: Optional[Sequence[float]] = None, kind: str = "uniaxial", fixed: bool = False,
        material: MaterialLike = "neo_hookean", E: float = 1000.0, nu: float = 0.3, density: float = 1.0) -> Robot:
    """An axis-aligned box (rectangle in 2D) filled with particles.

    Args:
        lower: ``[dim]`` lower corner; ``size``: ``[dim]`` extents (> 0). ``dim`` = len.
        dx, particles_per_cell: lattice spacing ``h = dx / particles_per_cell``.
        count: particles per axis ``n``: ``"round"`` = ``round(size / h)``,
            ``"floor"`` = ``floor(size / h)`` (DiffTaichi diffmpm3d),
            ``"floor_cells"`` = ``floor(size / dx) * particles_per_cell`` (DiffTaichi
            diffmpm). The lattice is then stretched to fill the box exactly:
            point ``k`` sits at ``lower + (k + 0.5) * size / n``, and the particle
            volume is ``prod(size / n)`` (``= h^dim`` when size is a multiple of h),
            so the total volume is exactly the box's.
        jitter, seed: seeded random offsets, a fraction of the spacing (0 = lattice).
        actuator: None (passive), a group name, or an :class:`ActuatorGroup`.
        fiber: fibre of a named actuator (default ``e_y``); kind: its kind.
        fixed: mark all particles as fixed (see :attr:`Robot.fixed`).
        material: one model for all particles: a material value (``Sand(friction_angle=30)``), a
            model name (``"sand:friction_angle=30"``) or id (:mod:`torchmpm.materials`).
        E, nu, density: elasticity and density of all particles.
    Returns:
        A :class:`Robot` with ``prod(n)`` particles, positions ``[N, dim]``.
    """
    lo = vector("lower", lower)
    dim = lo.shape[0]
    sz = vector("size", size, dim)
    if (sz <= 0).any():
        raise ValueError(f"size must be > 0 on every axis, got {list(size)}")
    spacing(dx, particles_per_cell)
    check_jitter(jitter)
    n = [_count(float(s), float(dx), particles_per_cell, count) for s in sz]
    real = sz / np.array(n)
    axes = [lo[d] + (np.arange(n[d]) + 0.5) * real[d] for d in range(dim)]
    pts = jitter_points(grid_points(axes), real, jitter, seed)
    return _robot(pts, float(np.prod(real)), actuator, fiber, kind, fixed, material, E, nu, density)


def _ball_lattice(center: np.ndarray, radius: float, h: float, dims: Sequence[int]) -> np.ndarray:
    # Centred lattice, so the sampling has the ball's mirror symmetries.
    m = int(math.ceil(radius / h))
    ax = (np.arange(-m, m) + 0.5) * h
    pts = grid_points([ax] * len(dims))
    keep = (pts ** 2).sum(1) <= radius * radius
    return pts[keep] + center[list(dims)]


def sphere(center: Sequence[float], radius: float, *, dx: float = 1 / 64, particles_per_cell: int = 2,
           jitter: float = 0.0, seed: int = 0, actuator: ActuatorSpec = None,
           fiber: Optional[Sequence[float]] = None, kind: str = "uniaxial", fixed: bool = False,
           material: MaterialLike = "neo_hookean", E: float = 1000.0, nu: float = 0.3, density: float = 1.0) -> Robot:
    """A ball (a disk when ``center`` has 2 components) of lattice particles.

    Lattice points ``center + (k + 0.5) h`` within ``radius`` are kept; each has
    volume ``h^dim``, so the count is about ``volume / h^dim``. Other arguments
    as :func:`box`.

    Returns:
        A :class:`Robot`, positions ``[N, dim]``.
    """
    c = vector("center", center)
    if not isinstance(radius, (int, float)) or not math.isfinite(radius) or radius <= 0:
        raise ValueError(f"radius must be a finite number > 0, got {radius!r}")
    h = spacing(dx, particles_per_cell)
    check_jitter(jitter)
    pts = _ball_lattice(c, float(radius), h, range(c.shape[0]))
    if pts.shape[0] == 0:
        raise ValueError(f"radius={radius} is too small for lattice spacing {h:.4g}: no particle inside")
    pts = jitter_points(pts, h, jitter, seed)
    return _robot(pts, h ** c.shape[0], actuator, fiber, kind, fixed, material, E, nu, density)


def cylinder(center: Sequence[float], radius: float, height: float, *, axis: int = 1, dx: float = 1 / 64,
             particles_per_cell: int = 2, jitter: float = 0.0, seed: int = 0, actuator: ActuatorSpec = None,
             fiber: Optional[Sequence[float]] = None, kind: str = "uniaxial", fixed: bool = False,
             material: MaterialLike = "neo_hookean", E: float = 1000.0, nu: float = 0.3,
             density: float = 1.0) -> Robot:
    """A 3D cylinder of lattice particles, centred at ``center``, along ``axis`` (0, 1 or 2).

    The cross-section is a centred disk lattice of spacing ``h``; along the axis
    ``n = round(height / h)`` layers are stretched to fill ``height`` exactly
    (particle volume ``h^2 * height / n``). Other arguments as :func:`box`.

    Returns:
        A :class:`Robot`, positions ``[N, 3]``.
    """
    c = vector("center", center, 3)
    if axis not in (0, 1, 2):
        raise ValueError(f"axis must be 0, 1 or 2, got {axis!r}")
    for name, val in (("radius", radius), ("height", height)):
        if not isinstance(val, (int, float)) or not math.isfinite(val) or val <= 0:
            raise ValueError(f"{name} must be a finite number > 0, got {val!r}")
    h = spacing(dx, particles_per_cell)
    check_jitter(jitter)
    others = [d for d in range(3) if d != axis]
    disk = _ball_lattice(c, float(radius), h, others)
    if disk.shape[0] == 0:
        raise ValueError(f"radius={radius} is too small for lattice spacing {h:.4g}: no particle inside")
    n = max(1, int(round(height / h)))
    hz = height / n
    along = c[axis] - 0.5 * height + (np.arange(n) + 0.5) * hz
    pts = np.empty((disk.shape[0] * n, 3))
    pts[:, others[0]] = np.tile(disk[:, 0], n)
    pts[:, others[1]] = np.tile(disk[:, 1], n)
    pts[:, axis] = np.repeat(along, disk.shape[0])
    hvec = np.full(3, h)
    hvec[axis] = hz
    pts = jitter_points(pts, hvec, jitter, seed)
    return _robot(pts, h * h * hz, actuator, fiber, kind, fixed, material, E, nu, density)
