"""Where particles may be: the one rule, and the one message when they are not.

The step (docs/physics.md step 1, ``make_stencil`` in ``csrc/include/torchmpm/stencil.h``)
needs every particle's 3^dim stencil on the grid: per axis of ``R`` nodes,
``0 <= floor(x / dx - 0.5)`` and ``floor(x / dx - 0.5) + 2 <= R - 1``, that is

    ``dx / 2 <= x < (R - 1.5) dx``.

A body should also start inside the walls (nodes ``i < bound`` and
``i > R - 1 - bound`` are wall): with ``bound`` given, the box shrinks to
``max(bound, 0.5) dx <= x < min(R - 1 - bound, R - 1.5) dx``.

:class:`torchmpm.Simulator` checks the grid rule (it is what the step refuses);
:meth:`torchmpm.robot.Robot.check_inside` the rule with walls.
"""
from __future__ import annotations

import math
from typing import List, Optional, Sequence, Tuple, Union

import torch

__all__ = ["particle_box", "outside_box", "check_inside_box"]

GridRes = Union[int, Sequence[int]]


def _resolution(grid_res: GridRes, dim: Optional[int]) -> Tuple[int, ...]:
    if isinstance(grid_res, int) and dim is None:
        raise ValueError("particle_box needs dim when grid_res is one int")
    res = (int(grid_res),) * dim if isinstance(grid_res, int) else tuple(int(r) for r in grid_res)
    if dim is not None and len(res) != dim:
        raise ValueError(f"grid_res must be an int or {dim} ints (nodes per axis), got {grid_res!r}")
    return res


def particle_box(dx: float, grid_res: GridRes, bound: Optional[int] = None,
                 dim: Optional[int] = None) -> List[Tuple[float, float]]:
    """The valid box per axis: a particle at ``x`` is valid iff ``lo <= x < hi`` on every axis.

    Args:
        dx: grid spacing. grid_res: nodes per axis, an int (then ``dim`` is needed)
            or one int per axis.
        bound: wall thickness in cells, or None for the grid rule alone.
    Returns:
        ``[(lo, hi)]`` per axis, in world units.
    """
    res = _resolution(grid_res, dim)
    out = []
    for R in res:
        lo, hi = 0.5 * dx, (R - 1.5) * dx
        if bound is not None:
            lo, hi = max(lo, bound * dx), min(hi, (R - 1 - bound) * dx)
        out.append((lo, hi))
    return out


def outside_box(x: torch.Tensor, dx: float, grid_res: GridRes, bound: Optional[int] = None) -> torch.Tensor:
    """Which particles break the rule (or have a non-finite position).

    The grid rule is evaluated as the kernel evaluates it, in ``x``'s dtype:
    ``floor(x * (1 / dx) - 0.5)`` against ``[0, R - 3]``.

    Args:
        x: ``[..., dim]`` positions.
    Returns:
        ``[...]`` bool.
    """
    res = torch.tensor(_resolution(grid_res, x.shape[-1]), dtype=x.dtype, device=x.device)
    base = torch.floor(x * (1.0 / dx) - 0.5)
    bad = ~torch.isfinite(x) | (base < 0) | (base + 2 > res - 1)
    if bound is not None:
        bad |= (x < bound * dx) | (x >= (res - 1 - bound) * dx)
    return bad.any(-1)


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def check_inside_box(x: torch.Tensor, dx: float, grid_res: GridRes, bound: Optional[int] = None,
                     hint: str = "move the particles, enlarge grid_res or change dx") -> None:
    """Raise ``ValueError`` unless every particle of ``x`` lies in :func:`particle_box`.

    The message says how many particles are out, the first one (index, batch,
    position), and the valid box per axis as numbers, e.g. ``x must lie in
    [0.00390625, 0.988281) on every axis``.

    Args:
        x: ``[N, dim]`` or ``[B, N, dim]`` positions.
        dx, grid_res, bound: as in :func:`particle_box`.
        hint: what the caller can do about it, appended to the message.
    """
    if isinstance(dx, bool) or not (isinstance(dx, (int, float)) and math.isfinite(dx) and dx > 0):
        raise ValueError(f"dx must be a finite number > 0, got {dx!r}")
    if bound is not None and (isinstance(bound, bool) or not isinstance(bound, int) or bound < 0):
        raise ValueError(f"bound must be an int >= 0 (wall thickness in cells) or None, got {bound!r}")
    x = x.detach()
    bad = outside_box(x, dx, grid_res, bound)
    if not bool(bad.any()):
        return
    dim = x.shape[-1]
    N = x.shape[-2]
    flat = bad.reshape(-1)
    first = int(torch.nonzero(flat)[0, 0])
    where = f"particle {first % N}" + (f" of batch {first // N}" if x.dim() == 3 else "")
    pos = [float(v) for v in x.reshape(-1, dim)[first]]
    res = _resolution(grid_res, dim)
    box = particle_box(dx, res, bound)
    if len(set(box)) == 1:
        rule = f"[{_fmt(box[0][0])}, {_fmt(box[0][1])}) on every axis"
    else:
        rule = ", ".join(f"[{_fmt(lo)}, {_fmt(hi)}) on axis {d}" for d, (lo, hi) in enumerate(box))
    axes = [d for d in range(dim) if not (math.isfinite(pos[d]) and box[d][0] <= pos[d] < box[d][1])]
    walls = "" if bound is None else f", bound={bound}"
    why = f"so that each particle's {'x'.join('3' * dim)} stencil stays on the grid" + (
        "" if bound is None else " and the body starts inside the walls")
    raise ValueError(
        f"{int(flat.sum())} of {flat.numel()} particles lie outside the simulation domain (first: {where} at "
        f"[{', '.join(_fmt(v) for v in pos)}], out on axis {', '.join(map(str, axes)) or '?'}): with dx={dx:.6g}, "
        f"grid_res={res}{walls}, x must lie in {rule} ({why}); {hint}")
