"""Decay of a standing shear wave under Kelvin-Voigt viscosity against its closed form.

A neo-Hookean layer (0.9 x 0.2, E = 1000, nu = 0.3, rho = 1) with free surfaces
at y = y0 and y0 + H starts with the standing shear mode v_x = A cos(k (y - y0)),
k = pi / H (and C its velocity gradient), no gravity. From
rho u_tt = mu u_yy + eta u_yyt the mode decays as exp(-eta k^2 t / (2 rho)). Two
copies of the layer run as one batch, one with viscosity eta = 0.02 and one with
eta = 0 given; the mode's amplitude is read in the layer's middle third (the
projection of v_x on cos(k (y - y0)) over the particles there) after every
step, and the damped-over-undamped amplitude at the first peaks (interpolated
between steps, at the measured times: the finite layer's own period is shorter
than the infinite layer's) is compared with the closed form at those times.

    python benchmarks/shear_wave.py            # R = 128, as docs/physics.md's measurement
    python benchmarks/shear_wave.py --res 64
"""
from __future__ import annotations

import argparse
import math
import time
from typing import List, Tuple

import torch

import torchmpm
from torchmpm.physics import lame_parameters, max_stable_dt

LAYER = (0.9, 0.2)  # length, height H
ORIGIN = (0.05, 0.4)  # lower left corner: the layer's free surfaces are y0 = 0.4 and y0 + H


def closed_form_ratio(eta: float, rho: float, t: float) -> float:
    """exp(-eta k^2 t / (2 rho)), k = pi / H: the damped-over-undamped amplitude of the mode at time t."""
    k = math.pi / LAYER[1]
    return math.exp(-eta * k * k * t / (2.0 * rho))


def _peaks(t: torch.Tensor, a: torch.Tensor, count: int) -> List[Tuple[float, float]]:
    # The first `count` local maxima after t = 0, (time, value), each from the parabola through
    # the sample at the maximum and its two neighbours.
    out = []
    for i in range(1, a.numel() - 1):
        if a[i - 1] < a[i] >= a[i + 1]:
            y0, y1, y2 = float(a[i - 1]), float(a[i]), float(a[i + 1])
            h = float(t[i + 1] - t[i])
            curv = y0 - 2.0 * y1 + y2
            s = 0.5 * (y0 - y2) / curv if curv != 0 else 0.0
            out.append((float(t[i]) + s * h, y1 - 0.25 * (y0 - y2) * s))
            if len(out) == count:
                break
    return out


def shear_wave(res: int, *, eta: float = 0.02, E: float = 1000.0, nu: float = 0.3, rho: float = 1.0,
               amplitude: float = 0.05, periods: int = 2, cfl: float = 0.5, dtype=torch.float64) -> dict:
    """Runs the undamped and the damped layer on a ``res``^2 grid of the unit square.

    Returns:
        ``dict(res, dt, steps, particles, seconds, peaks=[(t, damped / undamped, closed form), ...])``
        for the first ``periods`` peaks.
    """
    dx = 1.0 / res
    s = dx / 2  # 2 x 2 particles per cell
    nx, ny = int(round(LAYER[0] / s)), int(round(LAYER[1] / s))
    i, j = torch.meshgrid(torch.arange(nx, dtype=dtype), torch.arange(ny, dtype=dtype), indexing="ij")
    X = torch.stack([ORIGIN[0] + (i.flatten() + 0.5) * s, ORIGIN[1] + (j.flatten() + 0.5) * s], -1)
    N = X.shape[0]
    H = LAYER[1]
    k = math.pi / H
    phase = k * (X[:, 1] - ORIGIN[1])
    x = X.expand(2, N, 2).contiguous()
    v = torch.zeros(2, N, 2, dtype=dtype)
    v[..., 0] = amplitude * torch.cos(phase)
    C = torch.zeros(2, N, 2, 2, dtype=dtype)
    C[..., 0, 1] = -amplitude * k * torch.sin(phase)  # d v_x / d y
    F = torch.eye(2, dtype=dtype).expand(2, N, 2, 2).contiguous()
    volume = torch.full((N,), s * s, dtype=dtype)
    mass = rho * volume
    mu, lam = (torch.full((N,), float(q), dtype=dtype) for q in lame_parameters(E, nu))
    viscosity = torch.zeros(2, N, dtype=dtype)
    viscosity[1] = eta
    params = dict(mass=mass, volume=volume, mu=mu, lam=lam)
    dt = cfl * max_stable_dt(dx=dx, **params, velocity=v, viscosity=viscosity, dim=2)
    # The closed form's period in the infinite layer, to know how long to run (the finite one's is shorter).
    period = 2.0 * math.pi / (k * math.sqrt(float(mu[0]) / rho))
    steps = int(math.ceil((periods + 0.6) * period / dt))
    middle = (X[:, 0] >= ORIGIN[0] + LAYER[0] / 3) & (X[:, 0] <= ORIGIN[0] + 2 * LAYER[0] / 3)
    mode = torch.cos(phase) * middle
    norm = float((mode * mode).sum())
    kw = dict(dx=dx, dt=dt, grid_res=res, gravity=(0.0, 0.0), bound=3, material="neo_hookean")
    times, amp = [0.0], [(v[..., 0] @ mode) / norm]
    start = time.perf_counter()
    with torch.no_grad():
        for n in range(steps):
            x, v, C, F = torchmpm.mpm_step(x, v, C, F, **params, viscosity=viscosity, **kw)
            times.append((n + 1) * dt)
            amp.append((v[..., 0] @ mode) / norm)
    seconds = time.perf_counter() - start
    t = torch.tensor(times, dtype=torch.float64)
    a = torch.stack(amp).to(torch.float64)  # [steps + 1, 2]: undamped, damped
    undamped, damped = _peaks(t, a[:, 0], periods), _peaks(t, a[:, 1], periods)
    if len(undamped) < periods or len(damped) < periods:
        raise RuntimeError(f"found {len(undamped)} undamped and {len(damped)} damped peaks, wanted {periods}")
    peaks = [(td, ad / au, closed_form_ratio(eta, rho, td)) for (_, au), (td, ad) in zip(undamped, damped)]
    return dict(res=res, dt=dt, steps=steps, particles=N, seconds=seconds, peaks=peaks)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--res", type=int, default=128, help="grid nodes per axis of the unit square")
    ap.add_argument("--eta", type=float, default=0.02, help="viscosity (Pa s)")
    ap.add_argument("--periods", type=int, default=2, help="peaks to compare")
    args = ap.parse_args()
    r = shear_wave(args.res, eta=args.eta, periods=args.periods)
    print(f"standing shear wave, R = {r['res']}, {r['particles']} particles per layer, dt = {r['dt']:.4g}, "
          f"{r['steps']} steps (two layers, one batch) in {r['seconds']:.1f} s")
    print(f"{'peak':>4} {'t':>8} {'damped/undamped':>16} {'exp(-eta k^2 t / 2 rho)':>24} {'deviation':>10}")
    for n, (t, ratio, closed) in enumerate(r["peaks"], 1):
        print(f"{n:>4} {t:>8.4f} {ratio:>16.4f} {closed:>24.4f} {100 * (ratio / closed - 1):>9.2f}%")


if __name__ == "__main__":
    main()
