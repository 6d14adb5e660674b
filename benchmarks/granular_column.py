"""Runout of collapsing planar granular columns (2D sand) against the law of Lube et al. (2005).

Protocol. A column of length L0 along the channel and height H0 = a L0 (the same area a L0^2 = 0.04 at every a,
in a 1 x 1 domain, so that short columns are resolved too) stands against a frictionless
left wall on a sticky floor, two particles per cell per axis. It collapses under gravity until the
fastest particle is below 0.003 sqrt(g H0) at three checks in a row (one check every 0.05 sqrt(H0/g))
or until 10 sqrt(H0/g). The runout L is the end of the contiguous deposit: one-cell bins along the
floor from the wall, L = the distance from the wall to the first empty bin. The floor is a sticky
half-space collider on the floor's wall nodes, the domain walls are frictionless (so the left wall is).

Lube, Huppert, Sparks & Freundt (Phys. Rev. E 72, 041301, 2005), quasi-2D channel collapses of sands and
other granular materials: (L - L0) / L0 = 1.2 a for a < 1.8 and 1.9 a^(2/3) for a > 2.8 (no branch in
between). Balmforth & Kerswell (J. Fluid Mech. 538, 2005) found a^(0.9 +- 0.1) in wide channels.
Printed per grid: the runs against the law, the exponent between a = 3 and a = 5 (Lube: 2/3), whether
each column came to rest; with several grids, the convergence. Writes benchmarks/media/granular_column.png
(x: a, y: (L - L0) / L0; blue and red: the law's two branches; crosses, one colour per grid in the order
given: green, purple, orange).

    python benchmarks/granular_column.py                        # grid 128, a = 0.5, 1, 3, 5
    python benchmarks/granular_column.py --res 128 192 256
    python benchmarks/granular_column.py --material sand --res 64
"""
from __future__ import annotations

import argparse
import math
import os
import time
from typing import Callable, Dict, Optional

import numpy as np
import torch

import torchmpm
from torchmpm.colliders import HalfSpace

HERE = os.path.dirname(os.path.abspath(__file__))
TOLERANCE = 0.15  # of the law
EXPONENT, EXPONENT_TOL = 2.0 / 3.0, 0.15


def lube(a: float) -> Optional[float]:
    """Lube et al. (2005): (L - L0) / L0 at aspect ratio a, None between the branches."""
    if a < 1.8:
        return 1.2 * a
    if a > 2.8:
        return 1.9 * a ** (2.0 / 3.0)
    return None


def runout(x: torch.Tensor, x0: float, dx: float) -> float:
    """The end of the contiguous deposit: from the wall x0, one-cell bins up to the first empty one."""
    per_bin = torch.bincount(((x - x0) / dx).floor().long().clamp_min(0))
    empty = torch.nonzero(per_bin == 0).flatten()
    return float(empty[0] if empty.numel() else per_bin.numel()) * dx


def granular_scene(x: torch.Tensor, res: int, H0: float, material, friction_angle: Optional[float], E: float,
                   nu: float, rho: float, g: float, bound: int) -> dict:
    """The step arguments of a granular benchmark for particles ``x`` ``[1, N, dim]`` at two per cell per
    axis: the time step from the wave and free-fall speeds, frictionless walls, and a sticky floor (a
    half-space collider on the floor's wall nodes)."""
    dim = x.shape[-1]
    dx = 1.0 / res
    s = dx / 2
    mu, lam = torchmpm.physics.lame_parameters(E, nu)
    c = math.sqrt((lam + 2 * mu) / rho)
    dt = 0.3 * dx / (c + math.sqrt(2 * g * H0))
    up = tuple(1.0 if d == 1 else 0.0 for d in range(dim))
    floor = HalfSpace(up, position=tuple((bound - 0.5) * dx if d == 1 else 0.0 for d in range(dim)),
                      friction=float("inf"))
    kw = dict(mass=rho * s ** dim, volume=s ** dim, mu=mu, lam=lam, dx=dx, dt=dt, grid_res=res,
              gravity=tuple(-g if d == 1 else 0.0 for d in range(dim)), bound=bound, friction=0.0,
              material=material, colliders=[floor])
    if friction_angle is not None:
        kw["friction_angle"] = friction_angle
    return kw


def settle(step: Callable, state: tuple, kw: dict, H0: float, g: float, t_end: float, rest: float):
    """Steps until the fastest particle is below ``rest`` sqrt(g H0) at three checks in a row (one every
    0.05 sqrt(H0 / g)) or until ``t_end`` sqrt(H0 / g). Returns ``(state, steps, t_rest in sqrt(H0/g) or nan,
    the last max |v| / sqrt(g H0))``."""
    x, v, C, F = state
    dt = kw["dt"]
    t_fall = math.sqrt(H0 / g)
    check = max(1, int(round(0.05 * t_fall / dt)))
    n, quiet, t_rest, vmax = 0, 0, float("nan"), float("nan")
    with torch.no_grad():
        while n * dt < t_end * t_fall:
            x, v, C, F = step(x, v, C, F, **kw)[:4]
            n += 1
            if n % check == 0:
                vmax = float(v.norm(dim=-1).max()) / math.sqrt(g * H0)
                quiet = quiet + 1 if vmax < rest else 0
                if quiet == 3:
                    t_rest = n * dt / t_fall
                    break
    return (x, v, C, F), n, t_rest, vmax


def collapse(res: int, a: float, L: float, material="sand", friction_angle: float = 30.0,
             E: float = 2000.0, nu: float = 0.3, rho: float = 1.0, g: float = 9.8, bound: int = 3,
             t_end: float = 10.0, rest: float = 0.003, step: Optional[Callable] = None) -> Dict[str, float]:
    """One collapse by the protocol. ``material``: a model name or material value of the step;
    ``step``: the step function (``torchmpm.mpm_step`` by default; experiments pass their own).
    Returns the runout L, L0, H0, particles, steps, the time at rest in sqrt(H0/g) (nan if still
    moving at ``t_end``), the final max |v| / sqrt(g H0) and the largest particle x from the wall."""
    step = step or torchmpm.mpm_step
    dx = 1.0 / res
    s = dx / 2
    nx, ny = int(round(L / s)), int(round(a * L / s))
    x0 = bound * dx
    i, j = torch.meshgrid(torch.arange(nx), torch.arange(ny), indexing="ij")
    x = torch.stack([x0 + (i.flatten() + 0.5) * s, x0 + (j.flatten() + 0.5) * s], -1).to(torch.float32)[None]
    N = x.shape[1]
    v = torch.zeros_like(x)
    C = torch.zeros(1, N, 2, 2)
    F = torch.eye(2).expand(1, N, 2, 2).contiguous()
    L0, H0 = nx * s, ny * s
    kw = granular_scene(x, res, H0, material, friction_angle, E, nu, rho, g, bound)
    (x, v, C, F), n, t_rest, vmax = settle(step, (x, v, C, F), kw, H0, g, t_end, rest)
    return dict(a=a, L=runout(x[0, :, 0], x0, dx), L0=L0, H0=H0, N=N, steps=n, t_rest=t_rest, vmax=vmax,
                tip=float(x[0, :, 0].max()) - x0 + s / 2)


def exponent(rows) -> Optional[float]:
    """The exponent of (L - L0) / L0 between the runs at a = 3 and a = 5 (None without both)."""
    by_a = {r["a"]: (r["L"] - r["L0"]) / r["L0"] for r in rows}
    if 3.0 not in by_a or 5.0 not in by_a or min(by_a[3.0], by_a[5.0]) <= 0:
        return None
    return math.log(by_a[5.0] / by_a[3.0]) / math.log(5.0 / 3.0)


def table(res: int, rows, label: str) -> bool:
    """Prints one grid's table; returns whether every target is met."""
    print(f"{label}, grid {res}^2 (dx = 1/{res})")
    print()
    print("| a | L0 | H0 / dx | particles | steps | at rest at t / sqrt(H0/g) | runout L | (L - L0) / L0 | Lube et al. | "
          "off the law | run s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    ok = True
    for r in rows:
        rel = (r["L"] - r["L0"]) / r["L0"]
        law = lube(r["a"])
        off = "" if law is None else f"{100 * (rel / law - 1):+.0f}%"
        if law is not None:
            ok &= abs(rel / law - 1) <= TOLERANCE
        at_rest = math.isfinite(r["t_rest"])
        ok &= at_rest
        rest_txt = f"{r['t_rest']:.2f}" if at_rest else f"moving (max v = {r['vmax']:.4f} sqrt(g H0))"
        print(f"| {r['a']:g} | {r['L0']:.4f} | {r['H0'] * res:.0f} | {r['N']} | {r['steps']} | {rest_txt} | {r['L']:.4f} | {rel:.3f} | "
              f"{'-' if law is None else f'{law:.3f}'} | {off} | {r['wall']:.0f} |")
    beta = exponent(rows)
    if beta is not None:
        inside = abs(beta - EXPONENT) <= EXPONENT_TOL
        ok &= inside
        print()
        print(f"exponent between a = 3 and 5: {beta:.3f} (Lube et al.: 2/3 +- {EXPONENT_TOL}: "
              f"{'inside' if inside else 'outside'})")
    print()
    return ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--res", type=int, nargs="+", default=[128])
    ap.add_argument("--area", type=float, default=0.04,
                    help="the column's area a L0^2 (domain 1 x 1): L0 = sqrt(area / a), the same mass at every a")
    ap.add_argument("--aspect", type=float, nargs="+", default=[0.5, 1.0, 3.0, 5.0])
    ap.add_argument("--material", default="sand", help="a model name of the step (default sand)")
    ap.add_argument("--friction-angle", type=float, default=30.0)
    ap.add_argument("--plot", default=os.path.join(HERE, "media", "granular_column.png"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    label = f"granular column collapse: {args.material}, phi = {args.friction_angle:g} deg, sticky floor, " \
            f"frictionless wall"
    results = {}
    all_ok = True
    for res in args.res:
        rows = []
        for a in args.aspect:
            t0 = time.perf_counter()
            r = collapse(res, a, math.sqrt(args.area / a), args.material, args.friction_angle)
            r["wall"] = time.perf_counter() - t0
            rows.append(r)
        results[res] = rows
        all_ok &= table(res, rows, label)
    if len(args.res) > 1:
        print("convergence: (L - L0) / L0 per grid")
        print()
        print("| a | " + " | ".join(f"grid {r}" for r in args.res) + " | Lube et al. |")
        print("|---|" + "---|" * (len(args.res) + 1))
        for k, a in enumerate(args.aspect):
            rels = [(results[r][k]["L"] - results[r][k]["L0"]) / results[r][k]["L0"] for r in args.res]
            law = lube(a)
            print(f"| {a:g} | " + " | ".join(f"{x:.3f}" for x in rels) + f" | {'-' if law is None else f'{law:.3f}'} |")
        print()
    print(f"all targets met at every grid: {'yes' if all_ok else 'no'}")
    if args.plot:
        from xy_plot import plot_xy

        a_hi = max(args.aspect)
        lo = np.linspace(0.0, 1.8, 20)
        hi = np.linspace(2.8, max(a_hi, 2.9), 30)
        lines = [(lo, 1.2 * lo), (hi, 1.9 * hi ** (2.0 / 3.0))]  # the law's two branches
        points = [([r["a"] for r in results[res]], [(r["L"] - r["L0"]) / r["L0"] for r in results[res]])
                  for res in args.res]
        y_hi = 1.2 * max([float(np.max(ln[1])) for ln in lines] + [max(p[1]) for p in points])
        plot_xy(args.plot, lines=lines, points=points, x_range=(0.0, a_hi + 0.2), y_range=(0.0, y_hi))
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
