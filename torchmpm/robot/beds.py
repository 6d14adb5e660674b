"""Passive scene parts of one material: sand beds, fluid blocks (a water tank's fill), columns.

Each builder fills an axis-aligned box with a particle lattice (:func:`.shapes.box`'s
sampling: spacing ``dx / particles_per_cell``, stretched to fill the box exactly)
and returns a passive :class:`~torchmpm.robot.Robot` of one model, with its
plastic parameters. Put a robot on it or in it with :meth:`Robot.combine`::

    bed = sand_bed((0.05, 0.05), (0.95, 0.15), friction_angle=35.0, dx=dx)
    scene = Robot.combine(walker.translate((0.3, 0.12)), bed)

2D or 3D follows the length of the corners. The domain walls hold the parts
in (a tank is the walls plus a :func:`fluid_block`).
"""
from __future__ import annotations

from typing import Optional, Sequence, Union

import numpy as np

from ..materials import MaterialLike, Sand, as_material
from ._sampling import vector
from .robot import Robot
from .shapes import box

__all__ = ["material_block", "sand_bed", "fluid_block", "column"]

Number = Union[float, Sequence[float], np.ndarray]


def material_block(lower: Sequence[float], upper: Sequence[float], material: MaterialLike, *, dx: float = 1 / 64,
                   particles_per_cell: int = 2, jitter: float = 0.0, seed: int = 0, E: float = 1000.0,
                   nu: float = 0.3, density: float = 1.0, fixed: bool = False,
                   yield_stress: Optional[float] = None, friction_angle: Optional[float] = None,
                   theta_c: Optional[float] = None, theta_s: Optional[float] = None, xi: Optional[float] = None,
                   Jp: Optional[float] = None) -> Robot:
    """A passive box of particles of one model, from corner ``lower`` to corner ``upper``.

    Args:
        lower, upper: ``[dim]`` opposite corners, ``upper > lower`` on every axis (dim 2 or 3).
        material: a material value (``Sand(friction_angle=30)``), or a model name or id of
            :data:`torchmpm.materials.MATERIALS` (its parameters then as keywords).
        dx, particles_per_cell, jitter, seed: the lattice, as :func:`.shapes.box`.
        E, nu, density: elasticity and density (a fluid's bulk stiffness is ``lam(E, nu)``).
        fixed: mark all particles as fixed.
        yield_stress, friction_angle, theta_c, theta_s, xi, Jp: the plastic parameters
            (see :class:`Robot`); the model's own are required or defaulted there.
    Returns:
        A passive :class:`Robot` with positions ``[N, dim]``.
    Raises:
        ValueError: corners of different lengths or ``upper <= lower``, or what
            :class:`Robot` refuses (an unknown material, a yield stress <= 0, a
            friction angle outside ``(0, 90)``, ...).
    """
    lo = vector("lower", lower)
    hi = vector("upper", upper, lo.shape[0])
    if not (hi > lo).all():
        d = int(np.flatnonzero(~(hi > lo))[0])
        raise ValueError(f"upper must exceed lower on every axis, got lower {lo.tolist()} and upper {hi.tolist()} "
                         f"(axis {d})")
    lattice = box(lo, hi - lo, dx=dx, particles_per_cell=particles_per_cell, jitter=jitter, seed=seed)
    return Robot(lattice.positions, particle_volume=lattice.particle_volume, E=E, nu=nu, density=density,
                 material=material, fixed=fixed, yield_stress=yield_stress, friction_angle=friction_angle,
                 theta_c=theta_c, theta_s=theta_s, xi=xi, Jp=Jp)


def sand_bed(lower: Sequence[float], upper: Sequence[float], *, friction_angle: float = 30.0,
             dx: float = 1 / 64, particles_per_cell: int = 2, jitter: float = 0.0, seed: int = 0,
             E: float = 1000.0, nu: float = 0.3, density: float = 1.0) -> Robot:
    """A bed of Drucker-Prager sand (docs/physics.md) filling the box ``lower .. upper``.

    Args:
        lower, upper: ``[dim]`` corners (the bed's top is ``upper[1]``).
        friction_angle: degrees in ``(0, 90)`` (dry sand: about 30 to 40).
        Other arguments as :func:`material_block`.
    Returns:
        A passive :class:`Robot` of sand, positions ``[N, dim]``.
    """
    return material_block(lower, upper, "sand", dx=dx, particles_per_cell=particles_per_cell, jitter=jitter,
                          seed=seed, E=E, nu=nu, density=density, friction_angle=friction_angle)


def fluid_block(lower: Sequence[float], upper: Sequence[float], *, dx: float = 1 / 64, particles_per_cell: int = 2,
                jitter: float = 0.0, seed: int = 0, E: float = 1000.0, nu: float = 0.3,
                density: float = 1.0) -> Robot:
    """A block of weakly compressible fluid (docs/physics.md) filling ``lower .. upper``: a tank's water.

    The fluid ignores ``mu``; its bulk stiffness is ``lam = E nu / ((1 + nu)(1 - 2 nu))``
    (the stability check still counts ``mu``, so it errs on the safe side).
    Other arguments as :func:`material_block`.

    Returns:
        A passive :class:`Robot` of fluid, positions ``[N, dim]``.
    """
    return material_block(lower, upper, "fluid", dx=dx, particles_per_cell=particles_per_cell, jitter=jitter,
                          seed=seed, E=E, nu=nu, density=density)


def column(base: Sequence[float], width: float, height: float, material: MaterialLike = "sand",
           **kwargs) -> Robot:
    """A column standing on ``base``: the centre of its bottom face, ``width`` wide on each horizontal axis.

    Axis 1 is up: the column spans ``base[1] .. base[1] + height`` and
    ``base[d] -/+ width / 2`` on the other axes (a square cross-section in 3D).

    Args:
        base: ``[dim]`` centre of the bottom face.
        width, height: > 0.
        material: a material value or a model name (sand without a friction angle gets 30
            degrees); ``kwargs`` go to :func:`material_block` (``friction_angle`` for sand,
            ``yield_stress`` for von Mises, ``dx``, ``E``, ...).
    Returns:
        A passive :class:`Robot`, positions ``[N, dim]``.
    """
    b = vector("base", base)
    for name, val in (("width", width), ("height", height)):
        if not isinstance(val, (int, float)) or not np.isfinite(val) or val <= 0:
            raise ValueError(f"{name} must be a finite number > 0, got {val!r}")
    half = np.full(b.shape[0], 0.5 * float(width))
    half[1] = 0.0
    lo, hi = b - half, b + half
    hi[1] = b[1] + float(height)
    value = as_material(material)
    if isinstance(value, Sand) and value.friction_angle is None:
        kwargs.setdefault("friction_angle", 30.0)
    return material_block(lo, hi, material, **kwargs)
