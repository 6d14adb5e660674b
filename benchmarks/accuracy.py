"""Gradient accuracy: the ChainQueen paper's Table III, reproduced with torchmpm.

The paper (section IV.B) measures the relative error of its gradients in four
cases, after 1, 10, 100 and 1,000 steps:

- **A1** (analytic, 3D, float32 in the paper): final position w.r.t. initial
  velocity, with a collision. Here: two elastic cubes (216 particles each) fly
  at each other and collide, no gravity; J = x of the centre of mass after T
  steps, p = the initial x-velocity of the first cube. MLS-MPM conserves
  momentum exactly, so dJ/dp = T dt M1 / M analytically.
- **A2** (analytic, 3D, float32): the same with one collision against a
  frictionless wall. Here: one cube moving down and sideways hits the
  frictionless floor (c = 0) between steps 100 and 1,000 (the paper leaves the
  earlier columns empty: no collision yet); J = x of the centre of mass, p =
  the initial velocity (vx, vy); the wall conserves tangential momentum, so
  dJ/dp = (T dt, 0).
- **B** (numeric, 2D, float64): colliding billiards. Here: disc 1 (80
  particles) hits disc 2 off-centre; J = the final centre of disc 2 (x + y),
  p = disc 1's initial velocity (2 numbers); reference: central finite
  differences. The discs touch between steps 10 and 100 (the paper has no 1-
  and 10-step entries either; before contact the gradient is ~0 and shown as -).
- **C** (numeric, 2D, float64): finger controller. Here: the finger2d robot
  (618 particles, base pinned) driven by the paper's closed-loop controller
  a = tanh(W z + b) with random W, b (22 parameters); J = squared distance of
  the head's centre of mass to a goal; p = (W, b), the controller is applied
  at every step; reference: central finite differences of every parameter.

The relative error is ``|g - g_ref| / |g_ref|`` (Euclidean norms over p) with
``g`` from torchmpm's hand-derived backward through every step. Finite
differences use ``h = 1e-6`` (relative to the parameter scale). They are
limited by rounding when the gradient is tiny (one step) and by the
trajectory's kinks (it is only C^1 where particles cross cells) over long
rollouts, so B and C are also compared with PyTorch autograd through
``torchmpm.reference.mpm_step`` (the same scheme in plain PyTorch ops).

Run: ``python benchmarks/accuracy.py`` (about 35 s); ``--quick`` runs
1 and 10 steps only; ``--markdown`` prints the table as Markdown.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import torch

import torchmpm
from torchmpm.controllers import ClosedLoopController
from torchmpm.physics import lame_parameters
from torchmpm.robot import box, finger2d, sphere
from torchmpm.simulator import Grid, Simulator, Walls

PAPER = {  # Table III, by steps; None = empty in the paper
    "A1": {1: 9.80e-8, 10: 4.74e-8, 100: 1.15e-7, 1000: None},
    "A2": {1: None, 10: None, 100: None, 1000: 2.69e-5},
    "B": {1: None, 10: None, 100: 2.39e-8, 1000: 2.83e-8},
    "C": {1: 5.63e-6, 10: 2.24e-7, 100: 6.97e-7, 1000: 1.76e-6},
}
FD_H = 1e-6


def rel(g: torch.Tensor, ref: torch.Tensor) -> float:
    return float((g - ref).norm() / ref.norm())


def rollout(x, v, mass, volume, mu, lam, steps, step_fn=None, **scene):
    """``steps`` steps from C = 0, F = I; returns the final ``(x, v)``."""
    step_fn = step_fn or torchmpm.mpm_step
    N, dim = x.shape
    x, v = x[None], v[None]
    C = x.new_zeros(1, N, dim, dim)
    F = torch.eye(dim, dtype=x.dtype).expand(1, N, dim, dim).contiguous()
    for _ in range(steps):
        x, v, C, F = step_fn(x, v, C, F, mass=mass, volume=volume, mu=mu, lam=lam, **scene)
    return x[0], v[0]


# ---------------------------------------------------------------- A1, A2 (analytic)

def case_a1(steps: int, dtype: torch.dtype) -> dict:
    dx, dt = 1 / 32, 1e-3
    c1 = box((0.30, 0.45, 0.45), (0.1, 0.1, 0.1), dx=dx)
    c2 = box((0.43, 0.45, 0.45), (0.1, 0.1, 0.1), dx=dx)  # one cell apart: they touch within ~100 steps
    x = torch.cat((c1.positions, c2.positions)).to(dtype)
    n1, N = c1.n_particles, c1.n_particles + c2.n_particles
    vol = torch.full((N,), (dx / 2) ** 3, dtype=dtype)
    mass = vol * 1.0
    mu, lam = (torch.full((N,), t, dtype=dtype) for t in lame_parameters(100.0, 0.3))
    p = torch.tensor(0.15, dtype=dtype, requires_grad=True)
    first = (torch.arange(N) < n1)[:, None]
    v = torch.where(first, torch.stack((p, p * 0, p * 0)), torch.tensor([-0.15, 0.0, 0.0], dtype=dtype))
    xT, vT = rollout(x, v, mass, vol, mu, lam, steps, dx=dx, dt=dt, grid_res=32, gravity=(0.0, 0.0, 0.0),
                     bound=3, friction=0.0)
    J = (mass[:, None] * xT).sum(0)[0] / mass.sum()
    (g,) = torch.autograd.grad(J, p)
    M1 = mass[:n1].sum()
    ref = torch.tensor(steps * dt, dtype=torch.float64) * (M1 / mass.sum()).double()
    com0 = (mass[:, None] * x).sum(0)[0] / mass.sum()
    fwd_ref = com0.double() + steps * dt * float((M1 * 0.15 - mass[n1:].sum() * 0.15) / mass.sum())
    return {"analytic": rel(g.double().reshape(1), ref.reshape(1)),
            "forward": abs(float(J.detach()) - float(fwd_ref)) / abs(float(fwd_ref)),
            "contact": float(vT[:n1, 0].detach().mean()) < 0.99 * 0.15}  # the cubes have exchanged momentum


def case_a2(steps: int, dtype: torch.dtype) -> dict:
    dx, dt = 1 / 32, 1e-3
    c = box((0.25, 0.22, 0.45), (0.1, 0.1, 0.1), dx=dx)
    x = c.positions.to(dtype)
    N = c.n_particles
    vol = torch.full((N,), (dx / 2) ** 3, dtype=dtype)
    mass = vol * 1.0
    mu, lam = (torch.full((N,), t, dtype=dtype) for t in lame_parameters(100.0, 0.3))
    p = torch.tensor([0.3, -0.3], dtype=dtype, requires_grad=True)
    v = torch.cat((p, p[:1] * 0)).expand(N, 3)
    xT, vT = rollout(x, v, mass, vol, mu, lam, steps, dx=dx, dt=dt, grid_res=32, gravity=(0.0, 0.0, 0.0),
                     bound=3, friction=0.0)
    J = (mass[:, None] * xT).sum(0)[0] / mass.sum()
    (g,) = torch.autograd.grad(J, p)
    ref = torch.tensor([steps * dt, 0.0], dtype=torch.float64)
    return {"analytic": rel(g.double(), ref), "contact": float(vT[:, 1].detach().mean()) > -0.99 * 0.3}  # the wall stopped it


# ---------------------------------------------------------------- B (billiards, FD)

def case_b(steps: int, dtype=torch.float64) -> dict:
    dx, dt = 1 / 64, 5e-4
    d1 = sphere((0.30, 0.50), 0.04, dx=dx, E=100.0, nu=0.3)
    d2 = sphere((0.40, 0.52), 0.04, dx=dx, E=100.0, nu=0.3)
    x = torch.cat((d1.positions, d2.positions)).to(dtype)
    n1, N = d1.n_particles, d1.n_particles + d2.n_particles
    vol = torch.full((N,), (dx / 2) ** 2, dtype=dtype)
    mass = vol.clone()
    mu, lam = (torch.full((N,), t, dtype=dtype) for t in lame_parameters(100.0, 0.3))
    first = (torch.arange(N) < n1)[:, None]

    def J(p, step_fn=None):
        v = torch.where(first, p.expand(N, 2), torch.zeros(N, 2, dtype=dtype))
        xT, vT = rollout(x, v, mass, vol, mu, lam, steps, step_fn=step_fn, dx=dx, dt=dt, grid_res=64,
                         gravity=(0.0, 0.0), bound=3, friction=0.0)
        return xT[n1:].mean(0).sum(), vT

    p0 = torch.tensor([1.0, 0.0], dtype=dtype)
    grads = []
    for fn in (None, torchmpm.reference.mpm_step):
        p = p0.clone().requires_grad_()
        val, vT = J(p, fn)
        grads.append(torch.autograd.grad(val, p)[0])
        if fn is None:
            contact = float(vT[n1:].detach().mean(0).norm()) > 0.01  # disc 2 has been set in motion
    g, g_ref = grads
    fd = torch.zeros(2, dtype=dtype)
    with torch.no_grad():
        for i in range(2):
            e = torch.zeros(2, dtype=dtype)
            e[i] = FD_H
            fd[i] = (J(p0 + e)[0] - J(p0 - e)[0]) / (2 * FD_H)
    return {"fd": rel(g, fd), "reference": rel(g, g_ref), "contact": contact}


# ---------------------------------------------------------------- C (finger controller, FD)

def case_c(steps: int, dtype=torch.float64, step_fn=None) -> dict:
    robot = finger2d()
    sim = Simulator.from_robot(robot, grid=Grid(1 / 64, 64), walls=Walls(friction=float("inf")), dt=2.5e-4,
                               gravity=-9.8, strength=100.0, dtype=dtype, step_fn=step_fn)
    head = (robot.group < 0) & ~robot.fixed
    goal = torch.tensor([0.42, 0.40], dtype=dtype)
    ctrl = ClosedLoopController(sim.observation_dim(True), sim.n_actuators, init_scale=0.5,
                                generator=torch.Generator().manual_seed(0), dtype=dtype)
    with torch.no_grad():
        ctrl.bias.copy_(torch.tensor([0.3, -0.2], dtype=dtype))
    params = list(ctrl.parameters())

    def J():
        res = sim.rollout(None, steps, ctrl, target=goal)
        return ((res.state.x[0, head].mean(0) - goal) ** 2).sum()

    val = J()
    g = torch.cat([t.reshape(-1) for t in torch.autograd.grad(val, params)])
    if step_fn is not None:
        return g
    g_ref = case_c(steps, dtype, torchmpm.reference.mpm_step)
    theta = torch.nn.utils.parameters_to_vector(params).detach().clone()
    fd = torch.zeros_like(theta)
    with torch.no_grad():
        for i in range(theta.numel()):
            h = FD_H * max(1.0, abs(float(theta[i])))
            for sgn in (1, -1):
                t = theta.clone()
                t[i] += sgn * h
                torch.nn.utils.vector_to_parameters(t, params)
                fd[i] += sgn * J() / (2 * h)
        torch.nn.utils.vector_to_parameters(theta, params)
    return {"fd": rel(g, fd), "reference": rel(g, g_ref), "contact": True}


# (case, scene, dtype, function, [(result key, what the gradient is compared with), ...])
CASES = [
    ("A1", "3D, two cubes collide", "float32", lambda T: case_a1(T, torch.float32), [("analytic", "analytic")]),
    ("A1", "", "float64", lambda T: case_a1(T, torch.float64), [("analytic", "analytic")]),
    ("A2", "3D, frictionless wall", "float32", lambda T: case_a2(T, torch.float32), [("analytic", "analytic")]),
    ("A2", "", "float64", lambda T: case_a2(T, torch.float64), [("analytic", "analytic")]),
    ("B", "2D, billiards", "float64", case_b, [("fd", "central FD"), ("reference", "reference autograd")]),
    ("C", "2D, finger controller", "float64", case_c, [("fd", "central FD"), ("reference", "reference autograd")]),
]


def fmt(v) -> str:
    return "-" if v is None else f"{v:.2e}"


def table(steps, results, markdown: bool) -> str:
    head = ["case", "scene", "dtype", "compared with"] + [f"{T} steps" for T in steps]
    rows = []
    for case, desc, dtype, _, keys in CASES:
        for k, (key, what) in enumerate(keys):
            cells = []
            for T in steps:
                r = results[(case, dtype, T)]
                v = f"{r[key]:.2e}"
                if case == "B" and not r["contact"]:
                    v = "-"  # before the discs touch, disc 2 does not depend on disc 1: the gradient is ~0
                elif case == "A2" and not r["contact"]:
                    v += "*"  # before the wall contact (the paper leaves these empty)
                cells.append(v)
            rows.append([case if k == 0 else "", desc if k == 0 else "", dtype if k == 0 else "", what] + cells)
    for case in ("A1", "A2", "B", "C"):
        rows.append([f"{case} paper", "ChainQueen Table III", "", "FD / analytic"]
                    + [fmt(PAPER[case].get(T)) for T in steps])
    if markdown:
        out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        out += ["| " + " | ".join(r) + " |" for r in rows]
    else:
        w = [max(len(str(r[i])) for r in rows + [head]) + 2 for i in range(len(head))]
        out = ["".join(str(c).ljust(w[i]) if i < 4 else str(c).rjust(w[i]) for i, c in enumerate(r))
               for r in [head] + rows]
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="1 and 10 steps only (seconds)")
    ap.add_argument("--steps", type=int, nargs="+", default=None, help="step counts (default 1 10 100 1000)")
    ap.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    steps = args.steps or ([1, 10] if args.quick else [1, 10, 100, 1000])
    t0 = time.perf_counter()
    results = {}
    for case, _, dtype, fn, keys in CASES:
        for T in steps:
            r = fn(T)
            results[(case, dtype, T)] = r
            errs = ", ".join(f"vs {what} {r[key]:.3e}" for key, what in keys)
            print(f"  {case} {dtype} {T} steps: {errs} (contact: {r['contact']})", file=sys.stderr, flush=True)
    elapsed = time.perf_counter() - t0
    print(table(steps, results, args.markdown))
    print("* A2 before the cube reaches the wall (the paper leaves these empty); "
          "B '-': the discs have not touched yet, so the gradient is ~0.")
    fwd = max(results[("A1", "float64", T)]["forward"] for T in steps)
    print(f"A1 forward: centre of mass vs the analytic one, max rel. error {fwd:.1e} (float64)")
    print(f"torchmpm {torchmpm.__version__}, torch {torch.__version__}, {torch.get_num_threads()} thread(s); "
          f"{elapsed:.1f} s")
    bad = [v for r in results.values() for k, v in r.items() if isinstance(v, float) and not math.isfinite(v)]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
