"""CPU seconds per training iteration of DiffTaichi's own 2D walker, in Taichi 1.7.4, beside torchmpm's.

The DiffTaichi side is ``examples/diffmpm.py`` of https://github.com/yuanming-hu/difftaichi
(commit ef9640030ad3b636fb3eff56959c23fb32912670, 2021-05-04), ported to Taichi 1.7.4 with API
changes only. Its physics (kernels ``p2g``, ``grid_op``, ``g2p``), scene (``robot``: 2,976 particles),
controller (``compute_actuation``: 4 sines, omega 20, weights 0.01 N(0, 1), bias 0), loss (minus the
mean x of the solid particles at ``x[steps - 1]``) and gradient step (SGD, lr 0.1 on weights and bias)
are the original's. What changed:

- ``@ti.layout def place()`` -> ``place()`` called after ``ti.init`` and the scene (Taichi 1.x needs
  the runtime before fields are declared, so the fields are declared there, as module globals that
  the kernels read when they compile); ``ti.root.dense(ti.l, max_steps).dense(ti.k, n_particles)``
  -> ``ti.root.dense(ti.i, max_steps).dense(ti.j, n_particles)`` (the same nesting, the same
  ``x[f, p]`` indexing; Taichi 1.x no longer pads dense sizes to powers of two);
- ``ti.complex_kernel`` / ``ti.complex_kernel_grad`` -> ``ti.ad.grad_replaced`` / ``ti.ad.grad_for``;
  ``ti.Tape(loss)`` -> ``ti.ad.Tape(loss=loss)``;
- old element syntax: ``w[i](0)`` -> ``w[i][0]``, ``base(0)`` -> ``base[0]``, ``v_out(0).val = 0``
  -> ``v_out[0] = 0``, ``(v_out.transpose() @ normal)(0)`` -> ``v_out.dot(normal)``,
  ``x_avg[None].atomic_add(...)`` -> ``x_avg[None] += ...`` (atomic in a parallel loop);
- ``ti.init(arch=ti.cuda, flatten_if=True)`` -> ``ti.init(arch=ti.cpu, cpu_max_num_threads=--threads)``
  (``flatten_if`` is gone from Taichi 1.x), ``log_level=ti.ERROR`` (see ``setup``);
- ``steps`` (default 1,024, the original's: ``forward`` runs ``steps - 1`` = 1,023 steps) comes from
  ``--steps`` to allow short checks; ``forward``'s default ``total_steps=steps`` is read at call time
  so that the flag reaches it; ``max_steps`` stays 2,048, so the fields (and the Tape's clearing of
  all gradients on every iteration) are the original's size whatever ``--steps``;
- ``np.random.seed(--seed)`` (default 0) before the weights are drawn (the original does not seed);
- no GUI, visualisation (``forward(1500)`` every 10 iterations), per-iteration print or loss plot.

One iteration is the body of diffmpm.py's optimisation loop: ``forward()`` under the Tape, its
backward (run when the Tape exits), reading the loss and the SGD update of weights and bias in Python
scope. The first iteration compiles Taichi's kernels and is not timed (its loss is iteration 0's);
then ``--iters`` iterations are timed in CPU seconds of the process (``time.process_time``, with
``ti.sync()`` before each clock read).

``--vs-torchmpm`` runs ``--rounds`` rounds; each round runs both sides, each in a fresh process, the
order alternating round by round: DiffTaichi as above, and torchmpm's iteration of
``examples/walker2d.py`` as ``benchmarks/walker_iteration.py`` times it (its ``measure``, 1 thread,
seed 0, 1,024 steps by default), with one untimed warm-up iteration on both sides. It prints a
markdown table of the medians and ratios, and the iteration-0 losses, particle and step counts of both
as a check that they compute comparable things.

Taichi reads the kernels' type annotations at run time, so this file does not use
``from __future__ import annotations``.

    python benchmarks/difftaichi_walker.py                                # DiffTaichi alone, 1,024 steps
    python benchmarks/difftaichi_walker.py --vs-torchmpm                  # 5 rounds x 3 iterations, both
    python benchmarks/difftaichi_walker.py --vs-torchmpm --steps 64 --iters 1 --rounds 1   # smoke test
"""
import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from typing import Dict, List, Optional

import numpy as np
import taichi as ti

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)

# ---------------------------------------------------------------------------------------------------
# DiffTaichi examples/diffmpm.py, ported (see the module docstring for what changed).
# ---------------------------------------------------------------------------------------------------

real = ti.f32

dim = 2
n_particles = 8192
n_solid_particles = 0
n_actuators = 0
n_grid = 128
dx = 1 / n_grid
inv_dx = 1 / dx
dt = 1e-3
p_vol = 1
E = 10
# TODO: update
mu = E
la = E
max_steps = 2048
steps = 1024
gravity = 3.8
target = [0.8, 0.2]

n_sin_waves = 4
actuation_omega = 20
act_strength = 4


def place() -> None:
    """Declare and place the fields (the original's ``@ti.layout``), after ``ti.init`` and the scene."""
    global actuator_id, particle_type, x, v, grid_v_in, grid_m_in, grid_v_out, C, F, loss
    global weights, bias, x_avg, actuation

    def scalar():
        return ti.field(dtype=real)

    def vec():
        return ti.Vector.field(dim, dtype=real)

    def mat():
        return ti.Matrix.field(dim, dim, dtype=real)

    actuator_id = ti.field(ti.i32)
    particle_type = ti.field(ti.i32)
    x, v = vec(), vec()
    grid_v_in, grid_m_in = vec(), scalar()
    grid_v_out = vec()
    C, F = mat(), mat()
    loss = scalar()
    weights = scalar()
    bias = scalar()
    x_avg = vec()
    actuation = scalar()

    ti.root.dense(ti.ij, (n_actuators, n_sin_waves)).place(weights)
    ti.root.dense(ti.i, n_actuators).place(bias)

    ti.root.dense(ti.ij, (max_steps, n_actuators)).place(actuation)
    ti.root.dense(ti.i, n_particles).place(actuator_id, particle_type)
    ti.root.dense(ti.i, max_steps).dense(ti.j, n_particles).place(x, v, C, F)
    ti.root.dense(ti.ij, n_grid).place(grid_v_in, grid_m_in, grid_v_out)
    ti.root.place(loss, x_avg)

    ti.root.lazy_grad()


@ti.kernel
def clear_grid():
    for i, j in grid_m_in:
        grid_v_in[i, j] = [0, 0]
        grid_m_in[i, j] = 0
        grid_v_in.grad[i, j] = [0, 0]
        grid_m_in.grad[i, j] = 0
        grid_v_out.grad[i, j] = [0, 0]


@ti.kernel
def clear_particle_grad():
    # for all time steps and all particles
    for f, i in x:
        x.grad[f, i] = [0, 0]
        v.grad[f, i] = [0, 0]
        C.grad[f, i] = [[0, 0], [0, 0]]
        F.grad[f, i] = [[0, 0], [0, 0]]


@ti.kernel
def clear_actuation_grad():
    for t, i in actuation:
        actuation[t, i] = 0.0


@ti.kernel
def p2g(f: ti.i32):
    for p in range(n_particles):
        base = ti.cast(x[f, p] * inv_dx - 0.5, ti.i32)
        fx = x[f, p] * inv_dx - ti.cast(base, ti.i32)
        w = [0.5 * (1.5 - fx)**2, 0.75 - (fx - 1)**2, 0.5 * (fx - 0.5)**2]
        new_F = (ti.Matrix.diag(dim=2, val=1) + dt * C[f, p]) @ F[f, p]
        J = (new_F).determinant()
        if particle_type[p] == 0:  # fluid
            sqrtJ = ti.sqrt(J)
            new_F = ti.Matrix([[sqrtJ, 0], [0, sqrtJ]])

        F[f + 1, p] = new_F
        r, s = ti.polar_decompose(new_F)

        act_id = actuator_id[p]

        act = actuation[f, ti.max(0, act_id)] * act_strength
        if act_id == -1:
            act = 0.0
        # ti.print(act)

        A = ti.Matrix([[0.0, 0.0], [0.0, 1.0]]) * act
        cauchy = ti.Matrix([[0.0, 0.0], [0.0, 0.0]])
        mass = 0.0
        if particle_type[p] == 0:
            mass = 4
            cauchy = ti.Matrix([[1.0, 0.0], [0.0, 0.1]]) * (J - 1) * E
        else:
            mass = 1
            cauchy = 2 * mu * (new_F - r) @ new_F.transpose() + \
                ti.Matrix.diag(2, la * (J - 1) * J)
        cauchy += new_F @ A @ new_F.transpose()
        stress = -(dt * p_vol * 4 * inv_dx * inv_dx) * cauchy
        affine = stress + mass * C[f, p]
        for i in ti.static(range(3)):
            for j in ti.static(range(3)):
                offset = ti.Vector([i, j])
                dpos = (ti.cast(ti.Vector([i, j]), real) - fx) * dx
                weight = w[i][0] * w[j][1]
                grid_v_in[base + offset] += weight * (mass * v[f, p] + affine @ dpos)
                grid_m_in[base + offset] += weight * mass


bound = 3
coeff = 0.5


@ti.kernel
def grid_op():
    for i, j in grid_m_in:
        inv_m = 1 / (grid_m_in[i, j] + 1e-10)
        v_out = inv_m * grid_v_in[i, j]
        v_out[1] -= dt * gravity
        if i < bound and v_out[0] < 0:
            v_out[0] = 0
            v_out[1] = 0
        if i > n_grid - bound and v_out[0] > 0:
            v_out[0] = 0
            v_out[1] = 0
        if j < bound and v_out[1] < 0:
            v_out[0] = 0
            v_out[1] = 0
            normal = ti.Vector([0.0, 1.0])
            lsq = (normal**2).sum()
            if lsq > 0.5:
                if ti.static(coeff < 0):
                    v_out[0] = 0
                    v_out[1] = 0
                else:
                    lin = v_out.dot(normal)
                    if lin < 0:
                        vit = v_out - lin * normal
                        lit = vit.norm() + 1e-10
                        if lit + coeff * lin <= 0:
                            v_out[0] = 0
                            v_out[1] = 0
                        else:
                            v_out = (1 + coeff * lin / lit) * vit
        if j > n_grid - bound and v_out[1] > 0:
            v_out[0] = 0
            v_out[1] = 0

        grid_v_out[i, j] = v_out


@ti.kernel
def g2p(f: ti.i32):
    for p in range(n_particles):
        base = ti.cast(x[f, p] * inv_dx - 0.5, ti.i32)
        fx = x[f, p] * inv_dx - ti.cast(base, real)
        w = [0.5 * (1.5 - fx)**2, 0.75 - (fx - 1.0)**2, 0.5 * (fx - 0.5)**2]
        new_v = ti.Vector([0.0, 0.0])
        new_C = ti.Matrix([[0.0, 0.0], [0.0, 0.0]])

        for i in ti.static(range(3)):
            for j in ti.static(range(3)):
                dpos = ti.cast(ti.Vector([i, j]), real) - fx
                g_v = grid_v_out[base[0] + i, base[1] + j]
                weight = w[i][0] * w[j][1]
                new_v += weight * g_v
                new_C += 4 * weight * g_v.outer_product(dpos) * inv_dx

        v[f + 1, p] = new_v
        x[f + 1, p] = x[f, p] + dt * v[f + 1, p]
        C[f + 1, p] = new_C


@ti.kernel
def compute_actuation(t: ti.i32):
    for i in range(n_actuators):
        act = 0.0
        for j in ti.static(range(n_sin_waves)):
            act += weights[i, j] * ti.sin(actuation_omega * t * dt + 2 * math.pi / n_sin_waves * j)
        act += bias[i]
        actuation[t, i] = ti.tanh(act)


@ti.kernel
def compute_x_avg():
    for i in range(n_particles):
        contrib = 0.0
        if particle_type[i] == 1:
            contrib = 1.0 / n_solid_particles
        x_avg[None] += contrib * x[steps - 1, i]


@ti.kernel
def compute_loss():
    dist = x_avg[None][0]
    loss[None] = -dist


@ti.ad.grad_replaced
def advance(s):
    clear_grid()
    compute_actuation(s)
    p2g(s)
    grid_op()
    g2p(s)


@ti.ad.grad_for(advance)
def advance_grad(s):
    clear_grid()
    p2g(s)
    grid_op()

    g2p.grad(s)
    grid_op.grad()
    p2g.grad(s)
    compute_actuation.grad(s)


def forward(total_steps: Optional[int] = None) -> None:
    """The rollout of ``total_steps - 1`` steps (default ``steps``) and the loss."""
    total_steps = steps if total_steps is None else total_steps
    # simulation
    for s in range(total_steps - 1):
        advance(s)
    x_avg[None] = [0, 0]
    compute_x_avg()
    compute_loss()


class Scene:
    """The original's particle scene builder (rectangles sampled at 2 particles per cell per axis)."""

    def __init__(self):
        self.n_particles = 0
        self.n_solid_particles = 0
        self.x = []
        self.actuator_id = []
        self.particle_type = []
        self.offset_x = 0
        self.offset_y = 0

    def add_rect(self, x, y, w, h, actuation, ptype=1):
        if ptype == 0:
            assert actuation == -1
        global n_particles
        w_count = int(w / dx) * 2
        h_count = int(h / dx) * 2
        real_dx = w / w_count
        real_dy = h / h_count
        for i in range(w_count):
            for j in range(h_count):
                self.x.append([x + (i + 0.5) * real_dx + self.offset_x, y + (j + 0.5) * real_dy + self.offset_y])
                self.actuator_id.append(actuation)
                self.particle_type.append(ptype)
                self.n_particles += 1
                self.n_solid_particles += int(ptype == 1)

    def set_offset(self, x, y):
        self.offset_x = x
        self.offset_y = y

    def finalize(self):
        global n_particles, n_solid_particles
        n_particles = self.n_particles
        n_solid_particles = self.n_solid_particles
        print('n_particles', n_particles)
        print('n_solid', n_solid_particles)

    def set_n_actuators(self, n_act):
        global n_actuators
        n_actuators = n_act


def robot(scene: Scene) -> None:
    """The walker: a body on four actuated legs (the original's ``robot``)."""
    scene.set_offset(0.1, 0.03)
    scene.add_rect(0.0, 0.1, 0.3, 0.1, -1)
    scene.add_rect(0.0, 0.0, 0.05, 0.1, 0)
    scene.add_rect(0.05, 0.0, 0.05, 0.1, 1)
    scene.add_rect(0.2, 0.0, 0.05, 0.1, 2)
    scene.add_rect(0.25, 0.0, 0.05, 0.1, 3)
    scene.set_n_actuators(4)


def setup(n_steps: int = 1024, threads: int = 1, seed: int = 0) -> Scene:
    """``ti.init``, the scene, the fields and the initial state: the original ``main`` before its loop."""
    global steps
    if not 2 <= n_steps <= max_steps:
        raise ValueError(f"steps must be in [2, {max_steps}] (max_steps), got {n_steps}")
    # Before any kernel compiles: compute_x_avg reads `steps` as a compile-time constant.
    steps = n_steps
    # ERROR: hide the "Loading variable ... before anything is stored" warnings that Taichi 1.7 prints
    # while differentiating grid_op and its own polar decomposition (as benchmarks/taichi_mpm.py does).
    ti.init(default_fp=real, arch=ti.cpu, cpu_max_num_threads=threads, log_level=ti.ERROR)
    np.random.seed(seed)

    # initialization
    scene = Scene()
    robot(scene)
    scene.finalize()
    place()

    for i in range(n_actuators):
        for j in range(n_sin_waves):
            weights[i, j] = np.random.randn() * 0.01

    for i in range(scene.n_particles):
        x[0, i] = scene.x[i]
        F[0, i] = [[1, 0], [0, 1]]
        actuator_id[i] = scene.actuator_id[i]
        particle_type[i] = scene.particle_type[i]
    return scene


def iteration(learning_rate: float = 0.1) -> float:
    """One pass of the original's optimisation loop (without its print and visualisation): the loss."""
    with ti.ad.Tape(loss=loss):
        forward()
    l = loss[None]

    for i in range(n_actuators):
        for j in range(n_sin_waves):
            weights[i, j] -= learning_rate * weights.grad[i, j]
        bias[i] -= learning_rate * bias.grad[i]
    return l


# ---------------------------------------------------------------------------------------------------
# Measurement.
# ---------------------------------------------------------------------------------------------------


def measure(n_steps: int, iters: int, threads: int = 1, seed: int = 0) -> Dict[str, object]:
    """One untimed warm-up iteration (it compiles the kernels), then ``iters`` timed ones.

    Returns:
        ``cpu``: CPU seconds of each timed iteration; ``losses``: the loss of every iteration, the
        warm-up's first (iteration 0); the particle count, simulated steps, threads and Taichi version.
    """
    scene = setup(n_steps, threads, seed)
    losses = [iteration()]
    cpu: List[float] = []
    for _ in range(iters):
        ti.sync()
        c = time.process_time()
        losses.append(iteration())
        ti.sync()
        cpu.append(time.process_time() - c)
    return {"cpu": cpu, "losses": losses, "particles": scene.n_particles, "simulated_steps": steps - 1,
            "threads": threads, "taichi": ".".join(map(str, ti.__version__))}


# The torchmpm child: walker_iteration.measure (examples/walker2d.py's iteration on one thread) with
# one more iteration, whose time the parent drops as the warm-up, as on the Taichi side.
TORCHMPM_CHILD = """
import json, sys
sys.path.insert(0, {here!r})
import torch
import walker_iteration
from torchmpm.tasks import walker_simulator
r = walker_iteration.measure({steps}, {iters} + 1, replay_kernels=False)
r.update(cpu=r["cpu"][1:], particles=int(walker_simulator().positions.shape[0]), simulated_steps={steps},
         torch=torch.__version__)
print(json.dumps(r))
"""


def child(side: str, n_steps: int, iters: int) -> Dict[str, object]:
    """One side's measurement in a fresh process (this tree's torchmpm on the path); its JSON result."""
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    if side == "torchmpm":
        cmd = [sys.executable, "-c", TORCHMPM_CHILD.format(here=HERE, steps=n_steps, iters=iters)]
    else:
        cmd = [sys.executable, os.path.abspath(__file__), "--child", "--steps", str(n_steps),
               "--iters", str(iters), "--threads", "1"]
    out = subprocess.run(cmd, env=env, cwd=REPO, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def cpu_model() -> str:
    """The CPU's model name (lscpu), else ``platform.processor()``."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    return platform.processor() or platform.machine()


def compare(n_steps: int, iters: int, rounds: int) -> None:
    """``rounds`` rounds of both sides in fresh processes, alternating which goes first; the table."""
    runs: Dict[str, List[dict]] = {"torchmpm": [], "DiffTaichi": []}
    wall = time.perf_counter()
    for r in range(rounds):
        # Alternate the order so that neither side always runs right after the other's load.
        for side in (("torchmpm", "DiffTaichi") if r % 2 == 0 else ("DiffTaichi", "torchmpm")):
            runs[side].append(child(side, n_steps, iters))
    wall = time.perf_counter() - wall
    med = {s: statistics.median(c for run in rs for c in run["cpu"]) for s, rs in runs.items()}
    per_round = [statistics.median(t["cpu"]) / statistics.median(d["cpu"])
                 for t, d in zip(runs["torchmpm"], runs["DiffTaichi"])]
    sim = {s: rs[0]["simulated_steps"] for s, rs in runs.items()}
    t, d = runs["torchmpm"][0], runs["DiffTaichi"][0]
    try:
        load = f"{os.getloadavg()[0]:.1f}"
    except OSError:
        load = "n/a"
    n = rounds * iters
    print(f"walker, one training iteration, CPU seconds (time.process_time), 1 thread each; {rounds} rounds x "
          f"{iters} iterations after a warm-up, each side in a fresh process per round")
    print(f"machine: {cpu_model()}, {os.cpu_count()} CPUs, load average {load} at the end; torch {t['torch']}, "
          f"taichi {d['taichi']}; comparison took {wall:.0f} s wall\n")
    print("| | torchmpm (examples/walker2d.py) | DiffTaichi (diffmpm.py, Taichi) | torchmpm / DiffTaichi |")
    print("|---|---|---|---|")
    print(f"| CPU s/iteration, median of {n} | {med['torchmpm']:.3f} | {med['DiffTaichi']:.3f} | "
          f"{med['torchmpm'] / med['DiffTaichi']:.2f} (ratio of medians) |")
    print(f"| per-round ratio, median of {rounds} | | | {statistics.median(per_round):.2f} "
          f"(range {min(per_round):.2f}-{max(per_round):.2f}) |")
    print(f"| CPU ms per simulated step | {1e3 * med['torchmpm'] / sim['torchmpm']:.2f} | "
          f"{1e3 * med['DiffTaichi'] / sim['DiffTaichi']:.2f} | "
          f"{(med['torchmpm'] / sim['torchmpm']) / (med['DiffTaichi'] / sim['DiffTaichi']):.2f} |")
    print(f"| min CPU s/iteration | {min(c for r in runs['torchmpm'] for c in r['cpu']):.3f} | "
          f"{min(c for r in runs['DiffTaichi'] for c in r['cpu']):.3f} | |\n")
    print("sanity check (same task, different codes, and initial weights drawn by different generators, numpy's "
          "and torch's, both seed 0: the losses need not agree exactly):\n")
    print("| | particles | simulated steps | loss at iteration 0 | loss at the last iteration |")
    print("|---|---|---|---|---|")
    for side, run in (("torchmpm", t), ("DiffTaichi", d)):
        print(f"| {side} | {run['particles']} | {run['simulated_steps']} | {run['losses'][0]:.8f} | "
              f"{run['losses'][-1]:.8f} (iteration {len(run['losses']) - 1}) |")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=steps,
                   help=f"diffmpm.py's `steps` (default {steps}: {steps - 1} simulated steps in DiffTaichi); "
                        "torchmpm's rollout gets this many steps (walker2d.py's 1024 by default)")
    p.add_argument("--iters", type=int, default=3, help="timed iterations per run, after one warm-up (default 3)")
    p.add_argument("--threads", type=int, default=1, help="Taichi cpu_max_num_threads (default 1)")
    p.add_argument("--seed", type=int, default=0, help="numpy seed of DiffTaichi's initial weights (default 0)")
    p.add_argument("--vs-torchmpm", action="store_true", help="compare with torchmpm's walker iteration")
    p.add_argument("--rounds", type=int, default=5, help="rounds of --vs-torchmpm (default 5)")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.iters < 1 or args.rounds < 1:
        sys.exit("--iters and --rounds must be >= 1")
    if args.vs_torchmpm:
        if args.threads != 1:
            sys.exit("--vs-torchmpm compares on one thread (walker_iteration.measure sets one torch thread)")
        compare(args.steps, args.iters, args.rounds)
        return
    r = measure(args.steps, args.iters, args.threads, args.seed)
    if args.child:
        print(json.dumps(r))
        return
    print(f"DiffTaichi diffmpm walker, Taichi {r['taichi']}, {r['particles']} particles, {r['simulated_steps']} "
          f"steps, {r['threads']} thread(s): {statistics.median(r['cpu']):.3f} CPU s/iteration (median of "
          f"{len(r['cpu'])}, min {min(r['cpu']):.3f})")
    print(f"losses of iterations 0..{len(r['losses']) - 1}: {[f'{x:.8f}' for x in r['losses']]}")


if __name__ == "__main__":
    main()
