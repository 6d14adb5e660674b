"""Fitting an object's bounding box into a box of the domain, and the vector argument check it uses
(shared by the robot importers and the mesh obstacles)."""
from __future__ import annotations

from typing import Optional, Tuple

import numpy as np


def fit_into(lo: np.ndarray, hi: np.ndarray, fit, dim: int) -> Tuple[float, np.ndarray]:
    """``(factor, lower)`` that fit the box ``[lo, hi]`` into ``fit = (lower, upper)``.

    The factor is the largest uniform scale (aspect ratio kept) at which the
    object's extent fits the box on every axis; the object's lower corner then
    goes to the box's ``lower``. Axes where the object is flat do not limit it.
    """
    try:
        box_lo, box_hi = fit
    except (TypeError, ValueError) as exc:
        raise TypeError(f"fit must be a (lower, upper) pair of {dim}-vectors, got {fit!r}") from exc
    box_lo, box_hi = vector("fit lower", box_lo, dim), vector("fit upper", box_hi, dim)
    if not (box_hi > box_lo).all():
        raise ValueError(f"fit=(lower, upper) needs upper > lower on every axis, got lower={box_lo.tolist()}, "
                         f"upper={box_hi.tolist()}")
    extent = np.asarray(hi, dtype=np.float64) - np.asarray(lo, dtype=np.float64)
    solid = extent > 1e-12 * max(float(extent.max()), 1e-300)
    if not solid.any():
        raise ValueError(f"cannot fit an object of zero size (extents {extent.tolist()}) into a box")
    return float(((box_hi - box_lo)[solid] / extent[solid]).min()), box_lo


def vector(name: str, value, dim: Optional[int] = None) -> np.ndarray:
    """A 1-d float64 vector of ``dim`` (2 or 3 if None) finite components."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a sequence of numbers, got {value!r}") from exc
    ok = arr.ndim == 1 and (arr.shape[0] == dim if dim is not None else arr.shape[0] in (2, 3))
    if not ok:
        want = f"{dim}" if dim is not None else "2 or 3"
        raise ValueError(f"{name} must have {want} components, got {value!r}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got {value!r}")
    return arr
