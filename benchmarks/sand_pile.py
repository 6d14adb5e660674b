"""Angle of repose of a 3D sand pile against the friction angle.

A cylinder of sand (radius r0, height h0 = a r0) stands on a sticky floor in the middle of a 1 x 1 x 1
domain (frictionless walls, far from the pile), two particles per cell per axis, and collapses into a
pile; it runs until the fastest particle is below 0.003 sqrt(g h0) at three checks in a row (one every
0.05 sqrt(h0/g)) or until 10 sqrt(h0/g). The angle: the pile's surface height per one-cell ring of radius
about the pile's axis (the highest particle of the ring), fitted by a straight line over the flank, the
rings whose height is between 20% and 80% of the peak's; angle = atan(-slope).

    python benchmarks/sand_pile.py                 # grid 48, phi = 30 degrees, sand
    python benchmarks/sand_pile.py --res 32 --material sand
"""
from __future__ import annotations

import argparse
import math
import time

import torch

import torchmpm
from granular_column import granular_scene, settle  # benchmarks/granular_column.py: the same protocol


def pile(res: int, material="sand", friction_angle: float = 30.0, r0: float = 0.12, a: float = 2.0,
         E: float = 2000.0, nu: float = 0.3, rho: float = 1.0, g: float = 9.8, bound: int = 3,
         t_end: float = 10.0, rest: float = 0.003) -> dict:
    dx = 1.0 / res
    s = dx / 2
    h0 = a * r0
    n = int(math.ceil(r0 / s))
    i, j, k = torch.meshgrid(torch.arange(-n, n), torch.arange(int(round(h0 / s))), torch.arange(-n, n),
                             indexing="ij")
    p = torch.stack([(i.flatten() + 0.5) * s, (j.flatten() + 0.5) * s, (k.flatten() + 0.5) * s], -1)
    p = p[p[:, 0] ** 2 + p[:, 2] ** 2 <= r0 * r0]
    y0 = bound * dx
    x = (p + torch.tensor([0.5, y0, 0.5])).to(torch.float32)[None]
    N = x.shape[1]
    v = torch.zeros_like(x)
    C = torch.zeros(1, N, 3, 3)
    F = torch.eye(3).expand(1, N, 3, 3).contiguous()
    kw = granular_scene(x, res, h0, material, friction_angle, E, nu, rho, g, bound)
    (x, v, C, F), steps, t_rest, vmax = settle(torchmpm.mpm_step, (x, v, C, F), kw, h0, g, t_end, rest)
    q = x[0].double()
    r = torch.sqrt((q[:, 0] - 0.5) ** 2 + (q[:, 2] - 0.5) ** 2)
    ring = (r / dx).floor().long()
    top = torch.full((int(ring.max()) + 1,), float("nan"), dtype=torch.float64)
    top = top.scatter_reduce(0, ring, q[:, 1] - y0 + s / 2, reduce="amax", include_self=False)
    radius = (torch.arange(top.numel(), dtype=torch.float64) + 0.5) * dx
    peak = float(top.nan_to_num(0).max())
    flank = torch.isfinite(top) & (top >= 0.2 * peak) & (top <= 0.8 * peak)
    A = torch.stack([radius[flank], torch.ones_like(radius[flank])], -1)
    slope = torch.linalg.lstsq(A, top[flank][:, None]).solution[0, 0]
    return dict(N=N, steps=steps, t_rest=t_rest, vmax=vmax, peak=peak, radius=float(r.max()),
                rings=int(flank.sum()), angle=math.degrees(math.atan(-float(slope))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--res", type=int, nargs="+", default=[48])
    ap.add_argument("--material", default="sand")
    ap.add_argument("--friction-angle", type=float, default=30.0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"3D sand pile: {args.material}, phi = {args.friction_angle:g} deg, cylinder r0 = 0.12, h0 = 0.24, "
          f"sticky floor")
    print()
    print("| grid | particles | steps | at rest at t / sqrt(h0/g) | peak height | flank rings | angle | "
          "angle - phi | run s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for res in args.res:
        t0 = time.perf_counter()
        out = pile(res, args.material, args.friction_angle)
        rest = f"{out['t_rest']:.2f}" if math.isfinite(out["t_rest"]) else f"moving ({out['vmax']:.4f})"
        print(f"| {res} | {out['N']} | {out['steps']} | {rest} | {out['peak']:.4f} | {out['rings']} | "
              f"{out['angle']:.1f} | {out['angle'] - args.friction_angle:+.1f} | {time.perf_counter() - t0:.0f} |")


if __name__ == "__main__":
    main()
