"""Creep of an elastic block on an incline it should hold, with gravity switched on at once, against viscosity.

The scene of benchmarks/physics_colliders.py's incline: 2D, grid 96 (dx = 1/96), a 0.16 x 0.06 neo-Hookean
block (E = 2000, nu = 0.3, density 1; particles on a lattice of dx / 2, 372 of them) resting, its bottom a
quarter cell above a half-space collider tilted by theta with Coulomb friction c, gravity 9.8 switched on at
t = 0 from rest, float64, the compiled CPU step (``torchmpm.mpm_step``). tan(theta) / c < 1, so Coulomb's law
says the block stays put; an undamped block rings after the sudden load, and the ringing can ratchet it down
the slope. Each case runs with eta = 0 and with a Kelvin-Voigt viscosity eta (``mpm_step(viscosity=eta)``),
both at the same dt.

Measured per case, s(t) = the block's centre of mass along the slope (downhill positive), from its start:

- the slide while settling, s(T_SETTLE) with T_SETTLE = 0.2 s, the time by which eta = 0.15 damps a dropped
  block's ringing to 5% (benchmarks/drop_rebound.py);
- the creep: the mean speed along the slope over the second after that, (s(1.2 s) - s(0.2 s)) / 1 s;
  target with damping: at most 1e-3 (1 mm/s with lengths in metres and times in seconds);
- the ringing left at 0.2 s: half the peak-to-peak of the block's thickness (the spread of its particles
  along the plane's normal) over the 30 ms before 0.2 s, over the same over the first 30 ms.

The stability number of a step, dt (c_p + |v|) / dx + 4 dim dt eta / (rho dx^2) (docs/physics.md), with
c_p = sqrt((lambda + 2 mu) / rho) = 51.9: dt = 5e-5 gives 0.25 + 0.55 = 0.80 at eta = 0.15 (dt = 1e-4, the
physics_colliders one, would give 1.60, over the limit 1).

Prints a markdown table and writes benchmarks/media/incline_creep.png: s(t) in mm for the cases of
friction --plot-c, one line per (tan/c, eta), colours in the table's order (blue, red, green, purple).

    python benchmarks/incline_creep.py            # c 0.1, 0.3, 0.5, 1; tan/c 0.9, 0.64; eta 0 and 0.15
    python benchmarks/incline_creep.py --quick    # c 0.3, tan/c 0.9 only
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import torchmpm  # noqa: E402
from torchmpm import colliders as C  # noqa: E402
from torchmpm.physics import lame_parameters  # noqa: E402

from physics_colliders import DX, E, NU, R, RHO, _block, block_scene  # noqa: E402

D64 = torch.float64
T_SETTLE = 0.2  # s
T_CREEP = 1.0  # s of creep measured after T_SETTLE
WINDOW = 0.03  # s, the ringing amplitude's window
TARGET = 1e-3  # creep speed with damping, length units per second


def stability_number(dt: float, eta: float, speed: float = 0.0) -> float:
    """docs/physics.md's per-particle stability number for this block (2D), at particle speed ``speed``."""
    mu, lam = lame_parameters(E, NU)
    c_p = math.sqrt((lam + 2 * mu) / RHO)
    return dt * (c_p + speed) / DX + 4 * 2 * dt * eta / (RHO * DX ** 2)


def run(theta: float, c: float, eta: float, dt: float, seconds: float):
    """``(t [T], s [T], thickness [T])`` of the block on the incline: time, displacement of the centre of
    mass along the slope (downhill positive) from its start, spread of the particles along the normal."""
    n = torch.tensor([-math.sin(theta), math.cos(theta)], dtype=D64)
    down = torch.tensor([-math.cos(theta), -math.sin(theta)], dtype=D64)
    anchor = torch.tensor([0.7, 0.45], dtype=D64)  # a point on the plane
    plane = C.HalfSpace(n.tolist(), position=anchor.tolist(), friction=c)
    half = (0.08, 0.03)
    center = anchor - 0.12 * down + (half[1] + DX / 4) * n  # bottom a quarter cell above the plane
    x0 = _block(center.tolist(), half, theta)
    state, kw = block_scene(x0, dt)
    if eta > 0:
        kw["viscosity"] = eta
    steps = int(round(seconds / dt))
    s0 = float(x0.mean(0) @ down)
    s, thick = np.empty(steps), np.empty(steps)
    with torch.no_grad():
        for k in range(steps):
            state = torchmpm.mpm_step(*state, colliders=[plane], **kw)
            x = state[0][0]
            s[k] = float(x.mean(0) @ down) - s0
            h = x @ n
            thick[k] = float(h.max() - h.min())
    return dt * np.arange(1, steps + 1), s, thick


def measure(t: np.ndarray, s: np.ndarray, thick: np.ndarray, dt: float) -> dict:
    """The settling slide, the creep speed and the ringing left at T_SETTLE (see the module doc)."""
    k_settle = int(round(T_SETTLE / dt)) - 1
    k_end = int(round((T_SETTLE + T_CREEP) / dt)) - 1
    w = int(round(WINDOW / dt))

    def amp(k: int) -> float:
        seg = thick[k - w + 1:k + 1]
        return float(seg.max() - seg.min()) / 2

    return dict(slide=float(s[k_settle]), creep=float(s[k_end] - s[k_settle]) / T_CREEP,
                ringing=amp(k_settle) / amp(w - 1), max_speed=float(np.abs(np.diff(s)).max() / dt))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cs", default="0.1,0.3,0.5,1", help="friction coefficients (default 0.1,0.3,0.5,1)")
    ap.add_argument("--ratios", default="0.9,0.64", help="tan(theta) / c (default 0.9,0.64)")
    ap.add_argument("--eta", type=float, default=0.15, help="the damped runs' viscosity (default 0.15)")
    ap.add_argument("--dt", type=float, default=5e-5, help="time step of every run (default 5e-5)")
    ap.add_argument("--plot-c", type=float, default=0.3, help="friction of the plotted cases (default 0.3)")
    ap.add_argument("--plot", default=os.path.join(HERE, "media", "incline_creep.png"))
    ap.add_argument("--quick", action="store_true", help="c 0.3, tan/c 0.9 only")
    args = ap.parse_args()
    cs = [0.3] if args.quick else [float(c) for c in args.cs.split(",")]
    ratios = [0.9] if args.quick else [float(r) for r in args.ratios.split(",")]
    etas = (0.0, args.eta)
    seconds = T_SETTLE + T_CREEP
    print(f"incline creep: grid {R}, dt {args.dt:g}, {int(round(seconds / args.dt))} steps ({seconds:g} s) per run, "
          f"E {E:g}, nu {NU:g}, gravity on at t = 0; stability number at rest: eta 0: "
          f"{stability_number(args.dt, 0.0):.2f}, eta {args.eta:g}: {stability_number(args.dt, args.eta):.2f}")
    print()
    print(f"| tan/c | c | theta (deg) | eta | slide by {T_SETTLE:g} s | creep, mean speed {T_SETTLE:g}-"
          f"{T_SETTLE + T_CREEP:g} s | ringing at {T_SETTLE:g} s / first {1e3 * WINDOW:g} ms | "
          f"fastest speed | target (damped) |")
    print("|---|---|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    curves, all_ok = [], True
    for ratio in ratios:
        for c in cs:
            theta = math.atan(ratio * c)
            for eta in etas:
                t, s, thick = run(theta, c, eta, args.dt, seconds)
                m = measure(t, s, thick, args.dt)
                verdict = "-"
                if eta > 0:
                    ok = abs(m["creep"]) <= TARGET
                    all_ok &= ok
                    verdict = "ok" if ok else "MISSED"
                print(f"| {ratio:g} | {c:g} | {math.degrees(theta):.2f} | {eta:g} | {m['slide']:.3e} | "
                      f"{m['creep']:.3e} | {m['ringing']:.3f} | {m['max_speed']:.3e} | {verdict} |", flush=True)
                if c == args.plot_c:
                    curves.append((f"tan/c {ratio:g}, eta {eta:g}", t, s))
    print(f"\n{len(ratios) * len(cs) * 2} runs, {time.perf_counter() - t0:.0f} s; lengths in the library's units "
          "(metres with g = 9.8 m/s^2), speeds per second")
    print(f"damped creep within {TARGET:g} in every case: {all_ok}")
    if args.plot and curves:
        from xy_plot import plot_xy

        from xy_plot import COLORS

        from torchmpm.viz import draw_text

        every = max(1, int(round(1e-3 / args.dt)))  # a point per ms: plot_xy draws segment by segment
        lines = [(t[every - 1::every], 1e3 * s[every - 1::every]) for _, t, s in curves]
        y_hi = max(float(y.max()) for _, y in lines)
        img = plot_xy(args.plot, lines=lines, x_range=(0.0, seconds),
                      y_range=(min(0.0, min(float(y.min()) for _, y in lines)), 1.05 * y_hi)).astype(float) / 255
        draw_text(img, f"S (1E-3) VS T (S), C = {args.plot_c:g}", 180, 360)  # below the creeping curve's plateau
        for k, (name, _, _) in enumerate(curves):
            draw_text(img, name.upper(), 196 + 16 * k, 360, color=COLORS[k % len(COLORS)])
        import imageio.v3 as iio

        iio.imwrite(args.plot, (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8), extension=".png")
        print(f"wrote {args.plot} (displacement along the slope in 1e-3 units against time, c = {args.plot_c:g}; "
              f"lines in order: {'; '.join(name for name, _, _ in curves)})")


if __name__ == "__main__":
    main()
