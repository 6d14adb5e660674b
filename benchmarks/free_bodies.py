"""Free rigid bodies against physics and in cost (docs/benchmarks.md, "Free rigid bodies").

    python benchmarks/free_bodies.py archimedes   # a rigid disc floats in water at Archimedes' depth
    python benchmarks/free_bodies.py push         # an elastic block pushes a free box: momentum handed over
    python benchmarks/free_bodies.py cost         # a free sphere falling into cube3d-64k: cost of a step

Each prints a table; ``archimedes`` also writes benchmarks/media/free_bodies_archimedes.png.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from torchmpm.bodies import LightBodyWarning, RigidBodies, RigidBody, coupled_step  # noqa: E402
from torchmpm.colliders import Box, Sphere  # noqa: E402
from torchmpm.step import prepare_step  # noqa: E402


def lattice(lo, hi, h):
    """Points at the centres of a lattice of spacing ``h`` filling the box [lo, hi]."""
    axes = [torch.arange(a + h / 2, b, h, dtype=torch.float64) for a, b in zip(lo, hi)]
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(lo))


def segment_depth(fraction: float, r: float) -> float:
    """Depth ``h`` of a disc of radius ``r`` below a surface whose segment holds ``fraction`` of its area."""
    lo, hi = 0.0, 2 * r
    for _ in range(80):
        h = 0.5 * (lo + hi)
        area = r * r * math.acos((r - h) / r) - (r - h) * math.sqrt(max(2 * r * h - h * h, 0.0))
        lo, hi = (h, hi) if area < fraction * math.pi * r * r else (lo, h)
    return 0.5 * (lo + hi)


def archimedes(args) -> None:
    R = args.res
    dx = 1.0 / R
    h = dx / 2
    bound = 3
    wall = bound * dx
    depth = 0.35
    water = lattice([wall, wall], [1 - wall - dx, wall + depth], h).unsqueeze(0)
    N = water.shape[1]
    rho_w, g = 1.0, 9.8
    c = 10 * math.sqrt(g * depth)
    dt = args.dt
    kw = dict(mass=torch.full((N,), rho_w * h * h, dtype=torch.float64), volume=torch.full((N,), h * h, dtype=torch.float64),
              mu=torch.zeros(N, dtype=torch.float64), lam=torch.full((N,), rho_w * c * c, dtype=torch.float64),
              dx=dx, dt=dt, grid_res=(R, R), gravity=(0.0, -g), bound=bound, friction=0.0, material="fluid",
              viscosity=args.eta)
    r = 0.08
    rows = []
    traces = {}
    for ratio in args.ratios:
        surface0 = wall + depth
        x = water.clone()
        v = torch.zeros_like(x)
        C = torch.zeros(1, N, 2, 2, dtype=torch.float64)
        F = torch.eye(2, dtype=torch.float64).expand(1, N, 2, 2).clone()
        ball = Sphere(r, position=[0.5, surface0 + r + 0.01], friction=0.0)
        bodies = RigidBodies([RigidBody(ball, density=ratio * rho_w)], grid_skin=args.grid_skin)
        bs = bodies.initial_state()
        step = prepare_step(x, v, C, F, **{k: w for k, w in kw.items()})
        s = (x, v, C, F)
        steps = int(round(args.time / dt))
        ys = []
        t0 = time.time()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", LightBodyWarning)
            for k in range(steps):
                s, bs = coupled_step(step, *s, bodies, bs)
                ys.append(float(bs.t[0, 0, 1]))
        light = sum(1 for w in caught if issubclass(w.category, LightBodyWarning))
        wall_s = time.time() - t0
        xp = s[0][0].detach()
        far = (xp[:, 0] - 0.5).abs() > 3 * r
        top = float(torch.quantile(xp[far, 1], 0.995)) + h / 2
        y_end = float(np.mean(ys[-int(0.25 * steps):]))
        measured = top - (y_end - r)
        want = segment_depth(ratio, r)
        rows.append((ratio, want, measured, (measured - want) / want, float(np.std(ys[-int(0.25 * steps):])),
                     light, wall_s))
        traces[ratio] = np.asarray(ys) - top
    print(f"grid {R}^2, {N} fluid particles, dt {dt}, eta {args.eta}, {args.time} s; disc radius {r}; "
          f"grid_skin {args.grid_skin} cells")
    print("| body / water density | Archimedes depth | measured depth | deviation | centre std, last quarter "
          "| light-body warnings | wall s |")
    print("|---|---|---|---|---|---|---|")
    for ratio, want, got, dev, sd, light, ws in rows:
        print(f"| {ratio:g} | {want:.4f} | {got:.4f} | {100 * dev:+.1f}% | {sd:.2e} | {light} | {ws:.0f} |")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.5))
        t = np.arange(1, len(next(iter(traces.values()))) + 1) * dt
        for ratio, tr in traces.items():
            ax.plot(t, tr, label=f"density ratio {ratio:g}")
            ax.axhline(r - segment_depth(ratio, r), ls="--", lw=0.8, color=ax.lines[-1].get_color())
        ax.set_xlabel("t (s)")
        ax.set_ylabel("centre above the surface")
        ax.legend()
        fig.tight_layout()
        out = Path(__file__).resolve().parent / "media" / "free_bodies_archimedes.png"
        out.parent.mkdir(exist_ok=True)
        fig.savefig(out, dpi=120)
        print(f"wrote {out}")
    except ImportError:
        print("(matplotlib missing: no plot)")


def push(args) -> None:
    # No gravity: an elastic block at 1 m/s hits a free box at rest.
    R = 64
    dx = 1.0 / R
    h = dx / 2
    block = lattice([0.15, 0.4], [0.35, 0.6], h).unsqueeze(0)
    N = block.shape[1]
    E, nu, rho = 2000.0, 0.3, 1.0
    mu, lam = E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))
    kw = dict(mass=torch.full((N,), rho * h * h, dtype=torch.float64), volume=torch.full((N,), h * h, dtype=torch.float64),
              mu=torch.full((N,), mu, dtype=torch.float64), lam=torch.full((N,), lam, dtype=torch.float64), dx=dx,
              dt=1e-4, grid_res=(R, R), gravity=(0.0, 0.0), bound=3, friction=0.0)
    x = block
    v = torch.zeros_like(x)
    v[..., 0] = 1.0
    C = torch.zeros(1, N, 2, 2, dtype=torch.float64)
    F = torch.eye(2, dtype=torch.float64).expand(1, N, 2, 2).clone()
    m = kw["mass"].view(1, -1, 1)
    print("| box / block mass | block momentum lost | box momentum gained | difference / lost | box speed |")
    print("|---|---|---|---|---|")
    for ratio in (0.5, 1.0, 4.0):
        box = Box([0.08, 0.08], position=[0.48, 0.5], friction=0.0)
        M_block = float(m.sum())
        bodies = RigidBodies([RigidBody(box, mass=ratio * M_block)], warn_light=False)
        bs = bodies.initial_state()
        step = prepare_step(x, v, C, F, **kw)
        s = (x, v, C, F)
        p0 = (m * s[1]).sum((0, 1))
        for _ in range(3000):
            s, bs = coupled_step(step, *s, bodies, bs)
        p1 = (m * s[1]).sum((0, 1))
        lost = float(p0[0] - p1[0])
        gained = float(ratio * M_block * bs.u[0, 0, 0])
        print(f"| {ratio:g} | {lost:.6f} | {gained:.6f} | {(gained - lost) / lost:.1e} | {float(bs.u[0, 0, 0]):.4f} |")


def cost(args) -> None:
    from scenes import falling_cube

    torch.set_num_threads(args.threads)
    sc = falling_cube("cube3d-64k", dtype=torch.float32)
    x, v, C, F = sc.state
    kw = dict(sc.kwargs)
    step = prepare_step(x, v, C, F, **kw)
    sphere = Sphere(0.1, position=[0.456, 0.82, 0.456], velocity=[0.0, -1.0, 0.0], friction=0.3)
    bodies = RigidBodies([RigidBody(sphere, density=20.0)], warn_light=False)

    def plain(n):
        s = (x, v, C, F)
        t = time.perf_counter()
        for _ in range(n):
            s = step(*s)
        return (time.perf_counter() - t) / n

    def coupled(n):
        s, bs = (x, v, C, F), bodies.initial_state(1, torch.float32)
        t = time.perf_counter()
        for _ in range(n):
            s, bs = coupled_step(step, *s, bodies, bs)
        return (time.perf_counter() - t) / n

    with torch.no_grad():
        plain(20), coupled(20)  # warm-up (thread policy, allocations)
        a, b = [], []
        for _ in range(args.repeats):  # short rounds in turn: the machine's drift hits both sides alike
            a.append(plain(args.steps))
            b.append(coupled(args.steps))
    a, b = np.array(a), np.array(b)
    pa, pb = np.median(a) * 1e3, np.median(b) * 1e3
    print(f"cube3d-64k, float32, {args.threads} threads, forward, {args.repeats} interleaved rounds of {args.steps} "
          f"steps each")
    print("| scene | ms/step (median) | ratio of medians | median of the rounds' ratios |")
    print("|---|---|---|---|")
    print(f"| the cube | {pa:.2f} | 1.00 | 1.00 |")
    print(f"| the cube and a free sphere (r 0.1) falling into it | {pb:.2f} | {pb / pa:.3f} | "
          f"{np.median(b / a):.3f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="what", required=True)
    a = sub.add_parser("archimedes")
    a.add_argument("--res", type=int, default=64)
    a.add_argument("--dt", type=float, default=2e-4)
    a.add_argument("--eta", type=float, default=0.02)
    a.add_argument("--time", type=float, default=2.0)
    a.add_argument("--ratios", type=float, nargs="+", default=[0.3, 0.6])
    a.add_argument("--grid-skin", type=float, default=0.0, help="RigidBodies(grid_skin=...), in cells")
    sub.add_parser("push")
    c = sub.add_parser("cost")
    c.add_argument("--threads", type=int, default=2)
    c.add_argument("--steps", type=int, default=10)
    c.add_argument("--repeats", type=int, default=40)
    args = ap.parse_args()
    torch.set_default_dtype(torch.float64)
    {"archimedes": archimedes, "push": push, "cost": cost}[args.what](args)


if __name__ == "__main__":
    main()
