"""The grouped scene values a :class:`~torchmpm.Simulator` takes: the grid and the walls.

Their values are checked where the step checks them (``torchmpm.ops.validate.check_config``),
so a simulator and :func:`torchmpm.mpm_step` refuse the same scenes with the same words.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Dict, Optional, Sequence, Tuple, Union

__all__ = ["Grid", "Walls", "LEGACY_KEYWORDS", "legacy_keywords"]


@dataclass(frozen=True)
class Grid:
    """The background grid: node ``i`` sits at ``i * dx``, ``res`` nodes per axis.

    Attributes:
        dx: grid spacing (> 0).
        res: nodes per axis, an int (all axes) or ``dim`` ints.
    """

    dx: float
    res: Union[int, Tuple[int, ...]]

    @classmethod
    def unit(cls, res: Union[int, Sequence[int]]) -> "Grid":
        """The grid over the unit box along axis 0: ``dx = 1 / res[0]``."""
        first = res if isinstance(res, int) else int(res[0])
        return cls(1.0 / first, res if isinstance(res, int) else tuple(int(r) for r in res))


@dataclass(frozen=True)
class Walls:
    """The domain's walls: ``bound`` cells thick on every side, with Coulomb friction.

    Attributes:
        bound: wall thickness in cells (>= 0).
        friction: friction coefficient >= 0 (``0`` frictionless, ``float("inf")`` sticky).
    """

    bound: int = 3
    friction: float = 0.0


#: The keywords the grouped values replace: ``old keyword -> what to write instead``.
LEGACY_KEYWORDS: Dict[str, str] = {
    "dx": "grid=Grid(dx, res)", "grid_res": "grid=Grid(dx, res)",
    "bound": "walls=Walls(bound, friction)", "friction": "walls=Walls(bound, friction)",
    "yield_stress": "material=VonMises(yield_stress=...)", "friction_angle": "material=Sand(friction_angle=...)",
    "theta_c": "material=Snow(theta_c=...)", "theta_s": "material=Snow(theta_s=...)", "xi": "material=Snow(xi=...)",
    "Jp": "material=MaterialField(..., Jp=...) (or Robot.material_field())",
}


def legacy_keywords(who: str, given: Dict[str, object], grid: Optional[Grid], walls: Optional[Walls],
                    stacklevel: int = 3) -> Tuple[Grid, Walls, Dict[str, object]]:
    """``(grid, walls, plastic and Jp keywords)`` from the grouped values and the old keywords.

    The old keywords (:data:`LEGACY_KEYWORDS`) still work, with a DeprecationWarning
    saying what to write instead; giving a value both ways, or an unknown keyword,
    is an error.

    Raises:
        TypeError: an unknown keyword, or a grid / walls given both ways.
    """
    unknown = sorted(k for k in given if k not in LEGACY_KEYWORDS)
    if unknown:
        raise TypeError(f"{who} got unexpected keyword argument(s) {', '.join(unknown)}")
    if given:
        hints = sorted({LEGACY_KEYWORDS[k] for k in given})
        warnings.warn(f"{who}: the keywords {', '.join(sorted(given))} are deprecated and go in the next release; "
                      f"write {'; '.join(hints)}", DeprecationWarning, stacklevel=stacklevel)
    if "dx" in given or "grid_res" in given:
        if grid is not None:
            raise TypeError(f"{who}: give the grid once, as grid=Grid(dx, res) or (deprecated) dx= and grid_res=")
        if "dx" not in given or "grid_res" not in given:
            raise TypeError(f"{who}: dx and grid_res go together (better: grid=Grid(dx, res))")
        res = given["grid_res"]
        grid = Grid(given["dx"], res if isinstance(res, int) else tuple(res))
    if grid is None:
        raise TypeError(f"{who} needs grid=Grid(dx, res), the background grid")
    if "bound" in given or "friction" in given:
        if walls is not None:
            raise TypeError(f"{who}: give the walls once, as walls=Walls(bound, friction) or (deprecated) "
                            f"bound= / friction=")
        walls = Walls(**{k: given[k] for k in ("bound", "friction") if k in given})
    plastic = {k: v for k, v in given.items() if k not in ("dx", "grid_res", "bound", "friction")}
    return grid, walls if walls is not None else Walls(), plastic
