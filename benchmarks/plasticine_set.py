"""Plasticine keeps a permanent set past yield and springs back below it, 2D von Mises.

A block of width 2h and height h drops at speed v0 onto a sticky floor. The impact's deviatoric Kirchhoff
stress is about 2 mu v0 / c (c = sqrt(E / rho)). With the same impact, a block with a yield stress tau_Y well
below it must keep a permanent set (it stays flattened after the impact is over), and one with tau_Y well
above it must deform elastically: compressed during the impact, back to its height afterwards (up to its
static sag under gravity, rho g h / E). Heights are the particles' vertical extent, averaged over the last
quarter of the run (the block still rings). Prints the table and writes benchmarks/media/plasticine_set.png
(height / h over time: tau_Y below the impact stress, then above it).

    python benchmarks/plasticine_set.py
"""
from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np
import torch

import torchmpm

HERE = os.path.dirname(os.path.abspath(__file__))


E, NU, RHO = 5000.0, 0.3, 1.0


def lame(E: float, nu: float) -> tuple:
    return E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))


def impact_stress(v0: float, E: float = E, nu: float = NU, rho: float = RHO) -> float:
    """Deviatoric Kirchhoff stress of the impact, about 2 mu times the strain v0 / c."""
    return 2 * lame(E, nu)[0] * v0 / math.sqrt(E / rho)


def drop(res: int, h: float, v0: float, yield_stress: float, E: float = E, nu: float = NU, rho: float = RHO,
         t_end: float = 0.4, g: float = 9.8, bound: int = 3) -> tuple:
    """Times and heights (vertical extent) of the block, and its initial height."""
    dx = 1.0 / res
    s = dx / 2
    nx, ny = int(round(2 * h / s)), int(round(h / s))
    i, j = torch.meshgrid(torch.arange(nx), torch.arange(ny), indexing="ij")
    floor = bound * dx
    x = torch.stack([0.5 - nx * s / 2 + (i.flatten() + 0.5) * s, floor + dx + (j.flatten() + 0.5) * s], -1)[None]
    x = x.to(torch.float32)
    N = x.shape[1]
    v = torch.zeros_like(x)
    v[..., 1] = -v0
    C = torch.zeros(1, N, 2, 2)
    F = torch.eye(2).expand(1, N, 2, 2).contiguous()
    mu, lam = lame(E, nu)
    c = math.sqrt((lam + 2 * mu) / rho)
    dt = 0.3 * dx / (c + v0)
    kw = dict(mass=rho * s * s, volume=s * s, mu=mu, lam=lam, dx=dx, dt=dt, grid_res=res, gravity=(0.0, -g),
              bound=bound, friction=float("inf"), material="von_mises", yield_stress=yield_stress)
    steps = int(math.ceil(t_end / dt))
    every = max(1, steps // 400)
    ts, hs = [], []
    with torch.no_grad():
        for n in range(steps + 1):
            if n % every == 0:
                ts.append(n * dt)
                hs.append(float(x[0, :, 1].max() - x[0, :, 1].min()) + s)
            if n < steps:
                x, v, C, F = torchmpm.mpm_step(x, v, C, F, **kw)
    return np.array(ts), np.array(hs), ny * s, N, steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--h", type=float, default=0.1)
    ap.add_argument("--v0", type=float, default=3.0)
    ap.add_argument("--plot", default=os.path.join(HERE, "media", "plasticine_set.png"))
    args = ap.parse_args()
    rows, curves = [], []
    for label, factor in (("past yield", 0.1), ("below yield", 10.0)):
        t0 = time.perf_counter()
        impact = impact_stress(args.v0)
        t, hgt, h0, N, steps = drop(args.res, args.h, args.v0, factor * impact)
        tail = hgt[int(0.75 * len(hgt)):].mean()
        rows.append((label, factor * impact, impact, hgt.min() / h0, tail / h0, time.perf_counter() - t0, N, steps))
        curves.append((t, hgt / h0))
    print(f"plasticine drop: block {2 * args.h:g} x {args.h:g}, v0 = {args.v0:g}, grid {args.res}^2, "
          f"{rows[0][6]} particles, {rows[0][7]} steps per run")
    print()
    print("| case | tau_Y | impact stress 2 mu v0 / c | min height / h | final height / h | permanent set | run s |")
    print("|---|---|---|---|---|---|---|")
    for label, tau, impact, hmin, hend, wall, _, _ in rows:
        print(f"| {label} | {tau:.4g} | {impact:.4g} | {hmin:.4f} | {hend:.4f} | {1 - hend:.4f} | {wall:.0f} |")
    if args.plot:
        from xy_plot import plot_xy

        plot_xy(args.plot, lines=curves, y_range=(0.9, 1.05))
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
