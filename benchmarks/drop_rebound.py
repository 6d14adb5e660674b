"""A dropped elastic block at several Kelvin-Voigt viscosities: rebound height and ringing.

A 0.2 x 0.1 neo-Hookean block (E = 2000, nu = 0.3, density 1; 2D) falls from 0.1 above a frictional floor
(friction 0.5) under gravity 9.8, lands, bounces and rings. For each viscosity eta the script records the
block's centre of mass and its height (the spread of its particles' y) every step, and reports:

- the rebound: the highest centre-of-mass rise after the first impact (the first time the centre of mass
  stops falling), relative to its height at that impact;
- the ringing: the standard deviation of the block's height over the last quarter of the run, relative to
  the undamped one.

Prints a table and writes benchmarks/media/drop_rebound.png (the centre of mass against time, one line per
viscosity; benchmarks/xy_plot.py) and whether the rebound falls monotonically with eta. (At these
viscosities the block still bounces like a ball, so the last quarter holds a second impact: the ringing
figure mixes the two.)

    python benchmarks/drop_rebound.py                  # eta 0, 0.01, 0.02, 0.05, 0.1; 4,000 steps each
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

from torchmpm import Grid, Simulator, Walls  # noqa: E402
from torchmpm.materials import NeoHookean  # noqa: E402
from torchmpm.robot import box  # noqa: E402

DX, DT, RES = 1 / 64, 1e-4, 64


def drop(eta: float, steps: int) -> tuple:
    """``(t [T], centre-of-mass height [T], block height [T])`` of one drop."""
    block = box((0.4, 3 * DX + 0.1), (0.2, 0.1), dx=DX, E=2000.0, nu=0.3, density=1.0)
    sim = Simulator.from_robot(block, grid=Grid(DX, RES), walls=Walls(friction=0.5), dt=DT, gravity=-9.8,
                               material=NeoHookean(viscosity=eta), dtype=torch.float64)
    with torch.no_grad():
        y = sim.rollout(None, steps, record=("x",))["x"][:, 0, :, 1]
    com = y.mean(-1).numpy()
    height = (y.max(-1).values - y.min(-1).values).numpy()
    return (np.arange(1, steps + 1) * DT), com, height


def rebound(com: np.ndarray) -> float:
    """The highest rise of the centre of mass after it first stops falling (the first impact)."""
    v = np.diff(com)
    first = int(np.argmax(v >= 0))  # the first step it no longer falls
    return float(com[first:].max() - com[first])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--etas", default="0,0.01,0.02,0.05,0.1")
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--plot", default=os.path.join(HERE, "media", "drop_rebound.png"))
    args = ap.parse_args()
    etas = [float(e) for e in args.etas.split(",")]
    t0 = time.perf_counter()
    runs = {eta: drop(eta, args.steps) for eta in etas}
    print(f"drop rebound: {len(etas)} viscosities, {args.steps} steps each, {time.perf_counter() - t0:.0f} s")
    print()
    print("| eta | rebound of the centre of mass | ringing (std of block height, last quarter) / undamped |")
    print("|---|---|---|")
    quarter = args.steps * 3 // 4
    ring0 = float(np.std(runs[etas[0]][2][quarter:]))
    rebounds = []
    for eta in etas:
        _, com, height = runs[eta]
        rebounds.append(rebound(com))
        ring = float(np.std(height[quarter:]))
        print(f"| {eta:g} | {rebounds[-1]:.5f} | {ring / ring0 if ring0 > 0 else float('nan'):.3f} |")
    monotone = all(a >= b for a, b in zip(rebounds, rebounds[1:]))
    print()
    print(f"rebound falls monotonically with eta: {monotone}")
    if args.plot:
        from xy_plot import plot_xy

        lines = [(runs[eta][0], runs[eta][1]) for eta in etas]
        plot_xy(args.plot, lines=lines, points=[], x_range=(0.0, args.steps * DT),
                y_range=(min(float(l[1].min()) for l in lines) - 0.005, max(float(l[1].max()) for l in lines) + 0.005))
        print(f"wrote {args.plot} (centre of mass against time; one line per eta, in the order {etas})")


if __name__ == "__main__":
    main()
