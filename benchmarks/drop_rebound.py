"""A dropped elastic block at several Kelvin-Voigt viscosities: rebound height and ringing.

A 0.2 x 0.1 neo-Hookean block (E = 2000, nu = 0.3, density 1; 2D) falls from 0.1 above a frictional floor
(friction 0.5) under gravity 9.8, lands, bounces and rings. For each viscosity eta the script records the
block's centre of mass and its height h (the spread of its particles' y) every step, and reports:

- the rebound: the highest centre-of-mass rise after the first impact (the first time the centre of mass
  stops falling, t_i), relative to its height at that impact;
- the ringing, measured in the flight after the bounce, where only gravity acts and the block vibrates
  freely. Lift-off t_l: the first step after t_i at which the centre of mass's acceleration (second
  difference) is within 1% of -g again; the second impact t_2: the first step after t_l at which it is
  not. The ringing amplitude A(t) is half the peak-to-peak of h over the window (t - 30 ms, t]: the two
  strongest modes of the undamped flight's h, 114 and 146 Hz (its spectrum), beat with a period of 30 ms,
  so a shorter window would read the beat's nodes as damping. Its first-cycle value is A1 = A(t_l +
  30 ms), the first whole window of the flight. The ringing is damped within 0.2 s when
  A(t_i + 0.2 s) <= 5% of A1 (and the block is still in flight then, t_2 > t_i + 0.2 s).

Prints two tables and whether the rebound falls monotonically with eta, names the smallest eta of the
list whose ringing is damped within 0.2 s, and writes benchmarks/media/drop_rebound.png (the centre of
mass against time, one line per viscosity) and benchmarks/media/drop_rebound_ringing.png (log10 A(t) / A1
against the time after the impact, from t_l + 30 ms to the second impact, one line per viscosity, the
5% level dashed grey); plots by benchmarks/xy_plot.py, colours in the order of --etas: blue, red, green,
purple, orange.

    python benchmarks/drop_rebound.py                  # eta 0, 0.05, 0.1, 0.15, 0.2; 4,000 steps each
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from typing import NamedTuple, Optional

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

from torchmpm import Grid, Simulator, Walls  # noqa: E402
from torchmpm.materials import NeoHookean  # noqa: E402
from torchmpm.robot import box  # noqa: E402

DX, DT, RES = 1 / 64, 1e-4, 64
G = 9.8
WINDOW = 0.03  # s, the ringing amplitude's window: one beat of the two strongest modes (114 and 146 Hz)
SETTLE = 0.2  # s after the impact by which the ringing should be damped
LEVEL = 0.05  # ... below this fraction of its first-cycle value


def drop(eta: float, steps: int) -> tuple:
    """``(t [T], centre-of-mass height [T], block height [T])`` of one drop."""
    block = box((0.4, 3 * DX + 0.1), (0.2, 0.1), dx=DX, E=2000.0, nu=0.3, density=1.0)
    sim = Simulator.from_robot(block, grid=Grid(DX, RES), walls=Walls(friction=0.5), dt=DT, gravity=-G,
                               material=NeoHookean(viscosity=eta), dtype=torch.float64)
    with torch.no_grad():
        y = sim.rollout(None, steps, record=("x",))["x"][:, 0, :, 1]
    com = y.mean(-1).numpy()
    height = (y.max(-1).values - y.min(-1).values).numpy()
    return (np.arange(1, steps + 1) * DT), com, height


def impact_index(com: np.ndarray) -> int:
    """The first step at which the centre of mass no longer falls (the first impact)."""
    return int(np.argmax(np.diff(com) >= 0))


def rebound(com: np.ndarray) -> float:
    """The highest rise of the centre of mass after it first stops falling (the first impact)."""
    first = impact_index(com)
    return float(com[first:].max() - com[first])


class Ringing(NamedTuple):
    """The ringing of one drop (times in s, from the start of the run; amplitudes in the units of h)."""

    t_impact: float
    t_liftoff: float
    t_second: Optional[float]  # None: no second impact within the run
    a1: float  # first-cycle amplitude A(t_l + WINDOW)
    a_settle: float  # A(t_i + SETTLE)
    t_env: np.ndarray  # times of the envelope, t_l + WINDOW .. the second impact (or the run's end)
    a_env: np.ndarray  # A(t) there

    @property
    def ratio(self) -> float:
        return self.a_settle / self.a1

    @property
    def in_flight(self) -> bool:
        """The block is still in flight at t_i + SETTLE, so A there is free ringing."""
        return self.t_second is None or self.t_second > self.t_impact + SETTLE

    @property
    def damped(self) -> bool:
        return self.in_flight and self.ratio <= LEVEL


def ringing(t: np.ndarray, com: np.ndarray, height: np.ndarray) -> Ringing:
    """The flight after the first impact and the ringing amplitude's envelope in it (see the module doc)."""
    dt = float(t[1] - t[0])
    w = int(round(WINDOW / dt))
    acc = np.diff(com, 2) / dt ** 2  # acc[k]: at step k + 1
    free = np.abs(acc + G) <= 0.01 * G
    i = impact_index(com)
    lift = i + int(np.argmax(free[i:])) + 1
    off = np.flatnonzero(~free[lift:])
    second = lift + int(off[0]) if off.size else None

    def amplitude(k: int) -> float:  # A at step k: the window (k - w, k]
        seg = height[k - w + 1:k + 1]
        return float(seg.max() - seg.min()) / 2

    end = (second if second is not None else len(t) - 1)
    ks = np.arange(lift + w, end + 1)
    settle = i + int(round(SETTLE / dt))
    if settle >= len(t):
        raise ValueError(f"the run ends before t_impact + {SETTLE} s: use more --steps")
    return Ringing(float(t[i]), float(t[lift]), None if second is None else float(t[second]),
                   amplitude(lift + w), amplitude(settle), t[ks], np.array([amplitude(k) for k in ks]))


def plot_ringing(path: str, etas, rings) -> None:
    """log10 A(t) / A1 against the time after the impact, one line per eta, and the LEVEL line dashed grey."""
    from xy_plot import plot_xy

    from torchmpm.viz import draw_line, draw_text

    lines = [(r.t_env - r.t_impact, np.log10(np.maximum(r.a_env / r.a1, 1e-6))) for r in rings]
    x_hi = max(float(x.max()) for x, _ in lines)
    y_lo = min(-2.0, min(float(y.min()) for _, y in lines))
    size = (420, 600)
    img = plot_xy(path, lines=lines, x_range=(0.0, x_hi), y_range=(y_lo, 0.5), size=size).astype(float) / 255
    H, W = size
    left, right, top, bottom = 70, W - 20, 20, H - 40  # plot_xy's frame
    row = bottom - (bottom - top) * (np.log10(LEVEL) - y_lo) / (0.5 - y_lo)
    col = left + (right - left) * SETTLE / x_hi
    grey = (0.45, 0.45, 0.45)
    for c in np.arange(left, right, 12):
        draw_line(img, (row, c), (row, min(c + 6, right)), grey, 2)
    for r in np.arange(top, bottom, 12):
        draw_line(img, (r, col), (min(r + 6, bottom), col), grey, 2)
    draw_text(img, "LOG10 A / A1 VS T - T_IMPACT (S)", 24, left + 150)
    draw_text(img, f"ETA {', '.join(f'{e:g}' for e in etas)}", 40, left + 150)
    draw_text(img, "GREY: 5% AND 0.2 S", 56, left + 150, color=grey)
    import imageio.v3 as iio

    iio.imwrite(path, (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8), extension=".png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--etas", default="0,0.05,0.1,0.15,0.2")
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--plot", default=os.path.join(HERE, "media", "drop_rebound.png"))
    ap.add_argument("--plot-ringing", default=os.path.join(HERE, "media", "drop_rebound_ringing.png"))
    args = ap.parse_args()
    etas = [float(e) for e in args.etas.split(",")]
    t0 = time.perf_counter()
    runs = {eta: drop(eta, args.steps) for eta in etas}
    print(f"drop rebound: {len(etas)} viscosities, {args.steps} steps each, {time.perf_counter() - t0:.0f} s")
    print()
    print("| eta | rebound of the centre of mass |")
    print("|---|---|")
    rebounds = []
    for eta in etas:
        rebounds.append(rebound(runs[eta][1]))
        print(f"| {eta:g} | {rebounds[-1]:.5f} |")
    monotone = all(a >= b for a, b in zip(rebounds, rebounds[1:]))
    print()
    print(f"rebound falls monotonically with eta: {monotone}")
    print()
    rings = [ringing(*runs[eta]) for eta in etas]
    print(f"ringing: A(t) = half the peak-to-peak of the block's height over the {1e3 * WINDOW:g} ms before t; "
          f"A1 = A(lift-off + {1e3 * WINDOW:g} ms); damped within {SETTLE:g} s: A(t_impact + {SETTLE:g} s) <= "
          f"{100 * LEVEL:g}% of A1, in flight")
    print()
    print(f"| eta | t_impact (s) | lift-off - t_impact (s) | second impact - t_impact (s) | A1 | "
          f"A(t_impact + {SETTLE:g} s) | / A1 | damped |")
    print("|---|---|---|---|---|---|---|---|")
    for eta, r in zip(etas, rings):
        second = "-" if r.t_second is None else f"{r.t_second - r.t_impact:.4f}"
        print(f"| {eta:g} | {r.t_impact:.4f} | {r.t_liftoff - r.t_impact:.4f} | {second} | {r.a1:.3e} | "
              f"{r.a_settle:.3e} | {r.ratio:.3f} | {'yes' if r.damped else 'no'} |")
    damped = [eta for eta, r in zip(etas, rings) if r.damped]
    print()
    print(f"smallest eta of the list whose ringing is damped within {SETTLE:g} s: "
          f"{damped[0]:g}" if damped else f"no eta of the list damps the ringing within {SETTLE:g} s")
    if args.plot:
        from xy_plot import plot_xy

        lines = [(runs[eta][0], runs[eta][1]) for eta in etas]
        plot_xy(args.plot, lines=lines, points=[], x_range=(0.0, args.steps * DT),
                y_range=(min(float(l[1].min()) for l in lines) - 0.005, max(float(l[1].max()) for l in lines) + 0.005))
        print(f"wrote {args.plot} (centre of mass against time; one line per eta, in the order {etas})")
    if args.plot_ringing:
        plot_ringing(args.plot_ringing, etas, rings)
        print(f"wrote {args.plot_ringing} (log10 A / A1 against the time after the impact; one line per eta)")


if __name__ == "__main__":
    main()
