"""2D dam break of the weakly compressible fluid against Martin and Moyce (1952).

A water column of width a and height 2a (n^2 = 2) at rest against the left wall collapses under gravity on a
frictionless floor. The surge front, the largest particle x measured from the column's initial left edge, is
compared with Martin & Moyce's measured front Z = x_front / a against T = t sqrt(2 g / a) (their Figure 3,
n^2 = 2, a = 1.125 in and 2.25 in, as digitised in PySPH's pysph/examples/db_exp_data.py). Time scaling:
T = t sqrt(2 g / a), i.e. Martin & Moyce's n t sqrt(g / a) with n^2 = 2.

The fluid's bulk stiffness lam = rho c^2 with a sound speed c of ten times the largest free-fall speed
sqrt(2 g 2a) (Mach number 0.1) keeps density changes of the order of 1%.

The simulated dam vanishes at t = 0; Martin & Moyce's was a membrane removed in a finite time, so their front
starts late and the simulated one runs ahead of it at every time by a near-constant delay. The script reports
three comparisons: the raw deviation, the deviation after the one time shift (gate lag) that best aligns the
curves (fitted, printed), and the late-phase front speed dZ/dT (a least-squares line over T >= 2), which a
delay does not change. Prints the front curve and the three comparisons, and writes
benchmarks/media/dam_break.png (line: torchmpm; crosses: Martin & Moyce, a = 1.125 in, then 2.25 in).

    python benchmarks/dam_break.py              # 128^2 grid, about 3k particles
    python benchmarks/dam_break.py --res 256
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

# Martin & Moyce (1952), Figure 3, n^2 = 2: (T = t sqrt(2g/a), Z = x_front / a).
MM_A1125 = np.array([[0.849, 1.245], [1.212, 1.443], [1.602, 1.884], [2.283, 2.689], [2.950, 3.728],
                     [3.598, 4.528], [3.905, 4.999], [4.592, 5.841], [4.961, 6.271], [5.316, 6.717]])
MM_A2250 = np.array([[0.832, 1.217], [1.219, 1.474], [1.997, 2.292], [2.547, 2.995], [3.345, 4.134],
                     [4.034, 4.944], [4.418, 5.881], [5.091, 6.980], [5.685, 7.945], [6.306, 8.966],
                     [6.822, 9.986], [7.439, 10.963], [8.031, 11.977], [8.633, 13.005], [9.237, 13.970]])


def simulate(res: int, width: float, T_end: float, g: float = 9.8, rho: float = 1.0, bound: int = 3,
             dtype=torch.float32) -> tuple:
    """Returns (T, Z) of the surge front, the column width a and the largest Z the tank allows."""
    dx = 1.0 / res
    h = dx / 2
    x0 = bound * dx
    nx = int(round(width / h))
    a = nx * h
    ny = 2 * nx
    i, j = torch.meshgrid(torch.arange(nx), torch.arange(ny), indexing="ij")
    x = torch.stack([x0 + (i.flatten() + 0.5) * h, x0 + (j.flatten() + 0.5) * h], -1).to(dtype)[None]
    N = x.shape[1]
    v = torch.zeros_like(x)
    C = torch.zeros(1, N, 2, 2, dtype=dtype)
    F = torch.eye(2, dtype=dtype).expand(1, N, 2, 2).contiguous()
    c = 10.0 * math.sqrt(2 * g * 2 * a)
    lam = rho * c * c
    dt = 0.3 * dx / (c + math.sqrt(2 * g * 2 * a))
    kw = dict(mass=rho * h * h, volume=h * h, mu=0.0, lam=lam, dx=dx, dt=dt, grid_res=res, gravity=(0.0, -g),
              bound=bound, friction=0.0, material="fluid")
    t_scale = math.sqrt(2 * g / a)
    steps = int(math.ceil(T_end / t_scale / dt))
    every = max(1, steps // 200)
    Ts, Zs = [0.0], [float(x[0, :, 0].max() - x0) / a]
    with torch.no_grad():
        for n in range(1, steps + 1):
            x, v, C, F = torchmpm.mpm_step(x, v, C, F, **kw)
            if n % every == 0:
                Ts.append(n * dt * t_scale)
                Zs.append(float(x[0, :, 0].max() - x0) / a)
    z_max = (1.0 - 2 * bound * dx - h) / a
    return np.array(Ts), np.array(Zs), a, z_max, N, steps, dt


def deviation(T: np.ndarray, Z: np.ndarray, data: np.ndarray, z_max: float) -> tuple:
    """Max and mean |Z_sim - Z_exp| at the data's T, over the data points inside the tank and the run."""
    keep = (data[:, 1] <= z_max) & (data[:, 0] <= T[-1])
    d = np.abs(np.interp(data[keep, 0], T, Z) - data[keep, 1])
    return float(d.max()), float(d.mean()), int(keep.sum())


def gate_lag(T: np.ndarray, Z: np.ndarray, data: np.ndarray, z_max: float) -> tuple:
    """The delay dT >= 0 minimising the mean |Z_sim(T - dT) - Z_exp(T)|, and that mean relative to Z_exp."""
    keep = (data[:, 1] <= z_max) & (data[:, 0] <= T[-1])
    Te, Ze = data[keep, 0], data[keep, 1]
    shifts = np.linspace(0.0, 1.0, 1001)
    errs = [float(np.mean(np.abs(np.interp(Te - s, T, Z) - Ze) / Ze)) for s in shifts]
    k = int(np.argmin(errs))
    return float(shifts[k]), errs[k], float(np.mean(np.abs(np.interp(Te, T, Z) - Ze) / Ze))


def late_speed(T: np.ndarray, Z: np.ndarray, t_from: float, t_to: float) -> float:
    """Least-squares slope dZ/dT of a front curve over ``t_from <= T <= t_to``."""
    sel = (T >= t_from) & (T <= t_to)
    return float(np.polyfit(T[sel], Z[sel], 1)[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--width", type=float, default=0.15, help="column width a (the tank is 1 long)")
    ap.add_argument("--T", type=float, default=5.0, help="run until T = t sqrt(2g/a)")
    ap.add_argument("--plot", default=os.path.join(HERE, "media", "dam_break.png"))
    args = ap.parse_args()
    t0 = time.perf_counter()
    T, Z, a, z_max, N, steps, dt = simulate(args.res, args.width, args.T)
    wall = time.perf_counter() - t0
    print(f"dam break: {N} particles, grid {args.res}^2, a = {a:.4f}, dt = {dt:.3g}, {steps} steps, "
          f"{wall:.0f} s; the tank allows Z <= {z_max:.2f}")
    print()
    print("| T | Z torchmpm | Z Martin & Moyce a=1.125in | Z Martin & Moyce a=2.25in |")
    print("|---|---|---|---|")
    for Tk in (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0):
        if Tk > T[-1]:
            break
        e1 = np.interp(Tk, *MM_A1125.T) if MM_A1125[0, 0] <= Tk <= MM_A1125[-1, 0] else float("nan")
        e2 = np.interp(Tk, *MM_A2250.T) if MM_A2250[0, 0] <= Tk <= MM_A2250[-1, 0] else float("nan")
        print(f"| {Tk:.1f} | {np.interp(Tk, T, Z):.3f} | {e1:.3f} | {e2:.3f} |")
    print()
    for name, data in (("a = 1.125 in", MM_A1125), ("a = 2.25 in", MM_A2250)):
        mx, mean, n = deviation(T, Z, data, z_max)
        print(f"against Martin & Moyce {name}: max |dZ| = {mx:.3f}, mean |dZ| = {mean:.3f} over {n} points")
        lag, shifted, raw = gate_lag(T, Z, data, z_max)
        print(f"  mean relative deviation {raw:.1%} raw; {shifted:.1%} with the best gate lag dT = {lag:.2f}")
        inside = data[(data[:, 1] <= z_max) & (data[:, 0] <= T[-1]) & (data[:, 0] >= 2.0)]
        if len(inside) >= 2:
            lo, hi = float(inside[0, 0]), float(inside[-1, 0])
            sim_v = late_speed(T[Z <= z_max], Z[Z <= z_max], lo, hi)
            exp_v = float(np.polyfit(inside[:, 0], inside[:, 1], 1)[0])
            print(f"  late-phase front speed dZ/dT over T in [{lo:.2f}, {hi:.2f}]: torchmpm {sim_v:.3f}, "
                  f"experiment {exp_v:.3f} ({sim_v / exp_v - 1:+.1%})")
    if args.plot:
        from xy_plot import plot_xy

        inside = Z <= z_max
        plot_xy(args.plot, lines=[(T[inside], Z[inside])], points=[tuple(MM_A1125.T), tuple(MM_A2250[:8].T)],
                x_range=(0.0, args.T), y_range=(0.0, 8.0))
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
