"""Collider physics against closed forms, 2D, float64, the compiled CPU step.

1. Incline: an elastic block on a half-space tilted by theta, friction c, gravity g,
   starting at rest. Coulomb: it slides with a = g (sin(theta) - c cos(theta)) when
   tan(theta) > c, and stays put otherwise. The acceleration is the least-squares slope
   of the block's mean velocity along the incline over the second half of the run.
   Target: within 3% of the closed form over the grid of angles and coefficients; a
   block with tan(theta) < c moves, over the second half, less than 1% of the distance
   a frictionless block slides in that time.
2. Sticky incline (friction inf): the block stays put.
3. Ball on a sphere: a soft ball dropped on a sphere collider, a little off its top,
   rolls off to the side it was placed on (both sides).

Writes benchmarks/physics_colliders.png (measured / predicted acceleration per sliding
case) and prints a markdown table.

    python benchmarks/physics_colliders.py [--quick]
"""
from __future__ import annotations

import argparse
import math
import os

import numpy as np
import torch

import torchmpm
from torchmpm import colliders as C
from torchmpm.physics import lame_parameters
from torchmpm.viz import plot_loss_curve

HERE = os.path.dirname(os.path.abspath(__file__))
D64 = torch.float64
G = 9.8
R, DX = 96, 1 / 96
E, NU, RHO = 2000.0, 0.3, 1.0


def _block(center, half, theta, dim=2):
    """Lattice particles (spacing dx/2) of a rectangle ``2 half`` in slope coordinates, rotated by theta."""
    h = DX / 2
    nx, ny = int(round(2 * half[0] / h)), int(round(2 * half[1] / h))
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    local = np.stack(((i + 0.5) * h - half[0], (j + 0.5) * h - half[1]), -1).reshape(-1, 2)
    Rm = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    return torch.tensor(local @ Rm.T + np.asarray(center), dtype=D64)


def block_scene(x0, dt):
    """``(state, step kwargs)`` of the elastic block ``x0`` ``[N, 2]`` at rest, under gravity, time step ``dt``."""
    N = x0.shape[0]
    mu, lam = lame_parameters(E, NU)
    vol = (DX / 2) ** 2
    state = (x0.unsqueeze(0).contiguous(), torch.zeros(1, N, 2, dtype=D64), torch.zeros(1, N, 2, 2, dtype=D64),
             torch.eye(2, dtype=D64).expand(1, N, 2, 2).contiguous())
    kw = dict(mass=RHO * vol, volume=vol, mu=mu, lam=lam, dx=DX, dt=dt, grid_res=R, gravity=(0.0, -G), bound=3)
    return state, kw


def _run(x0, colliders, steps, dt, record_every=1):
    state, kw = block_scene(x0, dt)
    xs, vs = [], []
    with torch.no_grad():
        for k in range(steps):
            state = torchmpm.mpm_step(*state, colliders=colliders, **kw)
            if k % record_every == 0:
                xs.append(state[0][0].mean(0))
                vs.append(state[1][0].mean(0))
    return torch.stack(xs), torch.stack(vs)


def incline(theta, c, steps, dt=1e-4):
    """(measured a along the slope, predicted a, displacement along it over the second half,
    the displacement a frictionless block makes over that half)."""
    n = torch.tensor([-math.sin(theta), math.cos(theta)], dtype=D64)
    down = torch.tensor([-math.cos(theta), -math.sin(theta)], dtype=D64)  # along the slope, downhill
    anchor = torch.tensor([0.7, 0.45], dtype=D64)  # a point on the plane
    plane = C.HalfSpace(n.tolist(), position=anchor.tolist(), friction=c)
    half = (0.08, 0.03)
    center = anchor - 0.12 * down + (half[1] + DX / 4) * n  # bottom a quarter cell above the plane
    x0 = _block(center.tolist(), half, theta)
    _, vs = _run(x0, [plane], steps, dt)
    speed = vs @ down
    t = dt * (torch.arange(steps, dtype=D64) + 1)
    s = slice(steps // 2, steps)
    A = torch.stack((t[s], torch.ones_like(t[s])), -1)
    slope = torch.linalg.lstsq(A, speed[s].unsqueeze(-1)).solution[0, 0].item()
    pred = G * (math.sin(theta) - c * math.cos(theta)) if math.tan(theta) > c else 0.0
    disp = float(dt * speed[s].sum())
    free = 0.5 * G * math.sin(theta) * (float(t[-1]) ** 2 - float(t[steps // 2]) ** 2)
    return slope, pred, disp, free


def ball_on_sphere(offset, steps=3000, dt=1e-4):
    """Final x offset of a ball dropped onto a sphere collider at x offset ``offset``."""
    sphere = C.Sphere(0.12, position=[0.5, 0.3])
    h = DX / 2
    r = 0.05
    i, j = np.meshgrid(np.arange(-20, 21), np.arange(-20, 21), indexing="ij")
    p = np.stack(((i + 0.5) * h, (j + 0.5) * h), -1).reshape(-1, 2)
    p = p[np.hypot(p[:, 0], p[:, 1]) < r] + np.array([0.5 + offset, 0.3 + 0.12 + r + 0.01])
    xs, _ = _run(torch.tensor(p, dtype=D64), [sphere], steps, dt, record_every=100)
    return float(xs[-1, 0] - 0.5)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer cases and steps")
    args = ap.parse_args()
    steps = 1200 if args.quick else 2500
    angles = (20.0, 35.0) if args.quick else (15.0, 25.0, 35.0, 45.0)
    coeffs = (0.0, 0.3) if args.quick else (0.0, 0.1, 0.3, 0.5)
    rows, ratios, ok = [], [], True
    for deg in angles:
        th = math.radians(deg)
        for c in coeffs:
            a, pred, disp, free = incline(th, c, steps)
            if pred > 0:
                err = abs(a - pred) / pred
                ratios.append(a / pred)
                passed = err <= 0.03
                rows.append(f"| {deg:g} | {c:g} | {pred:.4f} | {a:.4f} | {100 * err:.2f}% | {'ok' if passed else 'FAIL'} |")
            else:
                passed = abs(disp) < 0.01 * free
                rows.append(f"| {deg:g} | {c:g} | 0 (holds) | {a:.2e} (moved {disp / free:.1e} of a frictionless "
                            f"slide) | - | {'ok' if passed else 'FAIL'} |")
            ok &= passed
    print(f"Incline, 2D, grid {R}, dt 1e-4, {steps} steps (a from the second half), E={E:g}, nu={NU:g}\n")
    print("| theta (deg) | c | g (sin - c cos) | measured a | error | |")
    print("|---|---|---|---|---|---|")
    print("\n".join(rows))
    a, _, disp, free = incline(math.radians(35.0), float("inf"), steps)
    sticky_ok = abs(disp) < 0.01 * free
    print(f"\nSticky incline (35 deg): over the second half it moved {disp / free:.2e} of what a frictionless "
          f"block slides: {'ok' if sticky_ok else 'FAIL'}")
    sides = {off: ball_on_sphere(off, steps=1500 if args.quick else 3000) for off in (-0.01, 0.01)}
    ball_ok = sides[-0.01] < -0.01 and sides[0.01] > 0.01
    print(f"Ball on a sphere: placed at x offset -0.01 / +0.01, final offset {sides[-0.01]:+.4f} / "
          f"{sides[0.01]:+.4f}: {'ok' if ball_ok else 'FAIL'}")
    plot_loss_curve(ratios, os.path.join(HERE, "physics_colliders.png"), title="Incline: measured / predicted a",
                    xlabel="sliding case (angle-major)", ylabel="a / g(sin - c cos)")
    print("\nall passed" if ok and sticky_ok and ball_ok else "\nSOME FAILED")


if __name__ == "__main__":
    main()
