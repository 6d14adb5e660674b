"""The palettes of the frames and particle colours.

Particles are coloured by actuator group (:data:`GROUP_COLORS`, passive particles
grey), or, given a material id per particle, passive particles by their material
(:data:`MATERIAL_COLORS`: sand ochre, fluid blue, snow pale blue, von Mises clay)
while actuated ones keep their group's colour. When a per-particle activation in
``[-1, 1]`` is given, active particles blend towards red for ``a > 0`` (a tensile
active stress: the muscle contracts along its fibre) and towards blue for
``a < 0`` (extension).
"""
from __future__ import annotations

from typing import Optional, Sequence, Union

import numpy as np

from ..materials import MATERIALS, MODELS
from ._arrays import ArrayLike, to_numpy

__all__ = ["GROUP_COLORS", "PASSIVE_COLOR", "FIXED_COLOR", "MATERIAL_COLORS", "material_color", "unit_rgb",
           "particle_colors"]

#: Colour of actuator group ``g`` is ``GROUP_COLORS[g % len(GROUP_COLORS)]`` (RGB in [0, 1]).
GROUP_COLORS = np.array([
    [0.12, 0.47, 0.71], [1.00, 0.50, 0.05], [0.17, 0.63, 0.17], [0.58, 0.40, 0.74],
    [0.55, 0.34, 0.29], [0.89, 0.47, 0.76], [0.74, 0.74, 0.13], [0.09, 0.75, 0.81],
    [0.84, 0.15, 0.16], [0.50, 0.50, 0.50],
])
PASSIVE_COLOR = np.array([0.35, 0.35, 0.38])
#: Particles a scene holds in place (``Robot.fixed``), in previews.
FIXED_COLOR = np.array([0.12, 0.12, 0.12])
#: Colour of each material model, by name (:data:`torchmpm.materials.MATERIALS`); elastic ones are greys.
#: Read only through :func:`material_color`.
MATERIAL_COLORS = {m.name: np.array(m.color) for m in MODELS}  # the records' colours
_CONTRACT = np.array([0.90, 0.10, 0.10])
_EXTEND = np.array([0.10, 0.25, 0.90])


def material_color(name: str) -> np.ndarray:
    """RGB ``[3]`` in ``[0, 1]`` of the material model ``name`` (a name in :data:`torchmpm.materials.MATERIALS`).

    Raises:
        ValueError: ``name`` is not a model of the table (every record has a ``color``).
    """
    try:
        return MATERIAL_COLORS[name]
    except KeyError:
        raise ValueError(f"material model {name!r} has no colour: it is not a model of the table "
                         f"(torchmpm/materials/table.py has {', '.join(MATERIAL_COLORS)})") from None


def unit_rgb(color: Union[Sequence[float], np.ndarray]) -> np.ndarray:
    """``color`` as floats in ``[0, 1]``: given in ``[0, 1]``, or ``0..255`` (any entry above 1)."""
    c = np.asarray(color, dtype=np.float64)
    return c / 255.0 if c.max(initial=0) > 1.0 else c


def _material_colors(m: np.ndarray) -> np.ndarray:
    """``[N, 3]`` colour of each material id of ``m`` ``[N]`` (checked to be ids)."""
    if ((m < 0) | (m >= len(MATERIALS))).any():
        i = int(np.flatnonzero((m < 0) | (m >= len(MATERIALS)))[0])
        raise ValueError(f"materials[{i}] = {int(m[i])} is not a material id (0..{len(MATERIALS) - 1}: "
                         f"{', '.join(MATERIALS)})")
    ids, index = np.unique(m, return_inverse=True)
    table = np.stack([material_color(MATERIALS[k]) for k in ids]) if ids.size else np.zeros((0, 3))
    return table[index.reshape(-1)]


def particle_colors(n: int, groups: Optional[ArrayLike] = None, colors: Optional[ArrayLike] = None,
                    activation: Optional[ArrayLike] = None, batch_index: int = 0,
                    materials: Optional[ArrayLike] = None) -> np.ndarray:
    """Per-particle RGB colours ``[N, 3]`` in ``[0, 1]``.

    Args:
        n: number of particles ``N``.
        groups: ``[N]`` group id per particle (``-1`` passive), coloured from :data:`GROUP_COLORS`.
        colors: ``[N, 3]`` explicit colours (``[0, 1]`` floats or ``0..255``); overrides
            ``groups`` and ``materials``.
        materials: ``[N]`` material id per particle (``Robot.material_id``,
            ``Simulator.material_id``): particles outside actuator groups (all, without
            ``groups``) take their material's :data:`MATERIAL_COLORS`.
        activation: ``[N]`` (or ``[B, N]``, ``batch_index`` picked) per-particle activation in
            ``[-1, 1]``; active particles (``groups >= 0``, or all if no groups) blend
            towards red (``a > 0``) or blue (``a < 0``) by ``|a|``.
    """
    if colors is not None:
        c = unit_rgb(to_numpy(colors))
        if c.shape != (n, 3):
            raise ValueError(f"colors must have shape [{n}, 3], got {list(c.shape)}")
        out = c.copy()
    elif groups is not None:
        g = to_numpy(groups, np.int64)
        if g.shape != (n,):
            raise ValueError(f"groups must have shape [{n}], got {list(g.shape)}")
        out = np.where((g >= 0)[:, None], GROUP_COLORS[np.maximum(g, 0) % len(GROUP_COLORS)], PASSIVE_COLOR)
    else:
        out = np.tile(GROUP_COLORS[0], (n, 1))
    if colors is None and materials is not None:
        m = to_numpy(materials, np.int64)
        if m.shape != (n,):
            raise ValueError(f"materials must have shape [{n}] (one id per particle), got {list(m.shape)}")
        passive = np.ones(n, bool) if groups is None else to_numpy(groups, np.int64) < 0
        out = np.where(passive[:, None], _material_colors(m), out)
    if activation is not None:
        a = to_numpy(activation)
        if a.ndim == 2:
            a = a[batch_index]
        if a.shape != (n,):
            raise ValueError(f"activation must have shape [{n}] (one value per particle) or [B, {n}], "
                             f"got {list(a.shape)}")
        a = np.clip(np.nan_to_num(a), -1.0, 1.0)
        active = np.ones(n, bool) if groups is None else to_numpy(groups, np.int64) >= 0
        tint = np.where((a > 0)[:, None], _CONTRACT, _EXTEND)
        w = (np.abs(a) * active)[:, None]
        out = out * (1.0 - w) + tint * w
    return np.clip(out, 0.0, 1.0)
