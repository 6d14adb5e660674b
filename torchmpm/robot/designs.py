"""Ready-made robots after the ChainQueen paper and the DiffTaichi examples.

Every geometric parameter is a keyword argument whose default is the original
scene's value. Particle order follows the original scripts (DiffTaichi adds
rectangles in a fixed order), so positions can be compared with them directly.

DiffTaichi's diffmpm/diffmpm3d use ``p_vol = 1``, ``m_p = 1`` and
``mu = lambda = 10``; the dynamics only depend on the ratios ``mu / rho`` and
``lambda / rho``, so ``density = 1`` with ``E = 25``, ``nu = 0.25`` (which give
``mu = lambda = 10``) reproduce them.
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

from .robot import ActuatorGroup, Robot
from .shapes import box

Vec = Sequence[float]


def _place(rects, offset: Vec, seed: int = 0, **common) -> Robot:
    # rects: (lower, size, actuator or None, fixed) in local coordinates. Each block
    # gets its own seed so jittered blocks don't repeat one pattern.
    if len(offset) != len(rects[0][0]):
        raise ValueError(f"offset must have {len(rects[0][0])} components, got {tuple(offset)!r}")
    parts = []
    for i, (lower, size, actuator, fixed) in enumerate(rects):
        lo = [float(a) + float(b) for a, b in zip(lower, offset)]
        parts.append(box(lo, size, actuator=actuator, fixed=fixed, seed=seed + i, **common))
    return Robot.combine(parts, merge_groups=True)


def walker2d(*, dx: float = 1 / 128, offset: Vec = (0.1, 0.03), body_lower: Vec = (0.0, 0.1),
             body_size: Vec = (0.3, 0.1), leg_x: Sequence[float] = (0.0, 0.05, 0.2, 0.25),
             leg_size: Vec = (0.05, 0.1), particles_per_cell: int = 2, jitter: float = 0.0, seed: int = 0,
             E: float = 25.0, nu: float = 0.25, density: float = 1.0, material: str = "neo_hookean") -> Robot:
    """DiffTaichi ``diffmpm.py``'s walker: a passive body on four actuated legs.

    Body rectangle at ``body_lower`` of ``body_size``; legs of ``leg_size`` at
    ``x = leg_x``, ``y = 0`` are actuators ``leg_0..leg_3`` (channels 0-3,
    uniaxial, vertical fibre); everything is shifted by ``offset``. Particles per
    axis are ``floor(size / dx) * particles_per_cell`` as in DiffTaichi: 2,976
    particles with the defaults (1,824 body + 4 x 288 legs).

    Returns:
        A 2D :class:`Robot` with 4 actuator groups.
    """
    rects = [(body_lower, body_size, None, False)]
    for i, x in enumerate(leg_x):
        rects.append(((x, 0.0), leg_size, ActuatorGroup(f"leg_{i}", (0.0, 1.0)), False))
    return _place(rects, offset, dx=dx, particles_per_cell=particles_per_cell, count="floor_cells",
                  jitter=jitter, seed=seed, E=E, nu=nu, density=density, material=material)


def finger2d(*, dx: float = 1 / 64, offset: Vec = (0.4, 0.1), base_size: Vec = (0.2, 0.05),
             column_size: Vec = (0.05, 0.25), head_size: Vec = (0.1, 0.05), particles_per_cell: int = 2,
             jitter: float = 0.0, seed: int = 0, fixed_base: bool = True, E: float = 1000.0, nu: float = 0.3,
             density: float = 1.0, material: str = "neo_hookean") -> Robot:
    """A soft finger: a fixed base, two side-by-side actuated columns, a passive head.

    Contracting one column (``left`` or ``right``, vertical uniaxial fibres) bends
    the finger towards it. The base (``base_size``, centred under the columns,
    lower-left corner at ``offset``) is marked :attr:`Robot.fixed` when
    ``fixed_base``.

    Returns:
        A 2D :class:`Robot` with groups ``left``, ``right``.
    """
    bw, bh = base_size
    cw, ch = column_size
    hw, hh = head_size
    x0 = 0.5 * bw - cw  # columns centred on the base
    rects = [
        ((0.0, 0.0), base_size, None, fixed_base),
        ((x0, bh), column_size, ActuatorGroup("left", (0.0, 1.0)), False),
        ((x0 + cw, bh), column_size, ActuatorGroup("right", (0.0, 1.0)), False),
        ((0.5 * bw - 0.5 * hw, bh + ch), head_size, None, False),
    ]
    return _place(rects, offset, dx=dx, particles_per_cell=particles_per_cell, count="round",
                  jitter=jitter, seed=seed, E=E, nu=nu, density=density, material=material)


def crawler3d(*, dx: float = 1 / 64, offset: Vec = (0.1, 0.05, 0.3), block_size: float = 0.1,
              particles_per_cell: int = 3, jitter: float = 0.0, seed: int = 0, E: float = 25.0,
              nu: float = 0.25, density: float = 1.0, material: str = "neo_hookean") -> Robot:
    """DiffTaichi ``diffmpm3d.py``'s quadruped: four legs of four actuated blocks, a body.

    Leg ``l`` (0-3) sits at ``x = (l // 2) * 2 b``, ``z = (l % 2) * 2 b`` (``b =
    block_size``); its part ``i`` (0-3) is a ``b/2 x 0.35 b x b`` block at
    ``(x + b/2 (i // 2), 0.35 b (i % 2), z)``, actuator ``leg{l}_{i}`` = channel
    ``4 l + i`` (uniaxial, fibre along z as DiffTaichi's ``diag(0, 0, 1)``). The
    passive body is three ``b x 0.7 b x b`` blocks at ``(i b, 0, b)``. DiffTaichi
    samples ``floor(size / dx * 3)`` particles per axis: ``particles_per_cell=3``,
    30,495 particles at the defaults.

    Returns:
        A 3D :class:`Robot` with 16 actuator groups.
    """
    b = float(block_size)
    rects = []
    fiber = (0.0, 0.0, 1.0)
    for leg in range(4):
        x, z = (leg // 2) * b * 2, (leg % 2) * b * 2
        for i in range(4):
            rects.append(((x + b / 2 * (i // 2), 0.7 * b / 2 * (i % 2), z), (b / 2, 0.7 * b / 2, b),
                          ActuatorGroup(f"leg{leg}_{i}", fiber), False))
    for i in range(3):
        rects.append(((b * i, 0.0, b), (b, 0.7 * b, b), None, False))
    return _place(rects, offset, dx=dx, particles_per_cell=particles_per_cell, count="floor",
                  jitter=jitter, seed=seed, E=E, nu=nu, density=density, material=material)


def _arm_rects(base: Tuple[float, float], link: Tuple[float, float], joint: Tuple[float, float],
               depth: Optional[float], fixed_base: bool, fiber):
    # Local 2D layout; ``depth`` extrudes it along z for the 3D arm.
    bw, bh = base
    lw, lh = link
    jw, jh = joint

    def r(x, y, w, h):
        if depth is None:
            return (x, y), (w, h)
        return (x, y, 0.0), (w, h, depth)

    cx = 0.5 * bw
    out = [(*r(0.0, 0.0, bw, bh), None, fixed_base)]
    y = bh
    for k in (1, 2):
        out.append((*r(cx - lw / 2, y, lw / 2, lh), ActuatorGroup(f"link{k}_left", fiber), False))
        out.append((*r(cx, y, lw / 2, lh), ActuatorGroup(f"link{k}_right", fiber), False))
        y += lh
        if k == 1:
            out.append((*r(cx - jw / 2, y, jw, jh), None, False))
            y += jh
    return out


def arm2d(*, dx: float = 1 / 64, offset: Vec = (0.4, 0.05), base_size: Vec = (0.2, 0.04),
          link_size: Vec = (0.08, 0.2), joint_size: Vec = (0.04, 0.04), particles_per_cell: int = 2,
          jitter: float = 0.0, seed: int = 0, fixed_base: bool = True, E: float = 1000.0, nu: float = 0.3,
          density: float = 1.0, material: str = "neo_hookean") -> Robot:
    """A planar two-link soft arm standing on a fixed base.

    Each link (``link_size``) is split lengthwise into an antagonistic pair of
    actuators ``link{k}_left`` / ``link{k}_right`` (vertical uniaxial fibres);
    a narrower passive joint (``joint_size``) between the links concentrates the
    bending there. The base is marked fixed when ``fixed_base``.

    Returns:
        A 2D :class:`Robot` with 4 actuator groups (link1_left, link1_right, link2_left, link2_right).
    """
    rects = _arm_rects(tuple(base_size), tuple(link_size), tuple(joint_size), None, fixed_base, (0.0, 1.0))
    return _place(rects, offset, dx=dx, particles_per_cell=particles_per_cell, count="round",
                  jitter=jitter, seed=seed, E=E, nu=nu, density=density, material=material)


def arm3d(*, dx: float = 1 / 64, offset: Vec = (0.4, 0.05, 0.4), base_size: Vec = (0.2, 0.04),
          link_size: Vec = (0.08, 0.2), joint_size: Vec = (0.04, 0.04), depth: float = 0.08,
          particles_per_cell: int = 2, jitter: float = 0.0, seed: int = 0, fixed_base: bool = True,
          E: float = 1000.0, nu: float = 0.3, density: float = 1.0, material: str = "neo_hookean") -> Robot:
    """:func:`arm2d` extruded ``depth`` along z: it bends in the x-y plane.

    Returns:
        A 3D :class:`Robot` with 4 actuator groups.
    """
    rects = _arm_rects(tuple(base_size), tuple(link_size), tuple(joint_size), float(depth), fixed_base,
                       (0.0, 1.0, 0.0))
    return _place(rects, offset, dx=dx, particles_per_cell=particles_per_cell, count="round",
                  jitter=jitter, seed=seed, E=E, nu=nu, density=density, material=material)


DESIGNS = {"walker2d": walker2d, "finger2d": finger2d, "crawler3d": crawler3d, "arm2d": arm2d, "arm3d": arm3d}
"""Name -> builder, for the command line."""
