"""Taichi's CPU backend against torchmpm on the falling-cube scenes of docs/benchmarks.md (scenes).

The MLS-MPM step of docs/physics.md (quadratic B-splines, Neo-Hookean stress,
grid update, walls of ``bound`` cells with the friction projection, G2P) is
written here the idiomatic Taichi way (mpm88 / mpm3d / DiffTaichi's diffmpm.py):
a P2G kernel that atomically adds into a dense grid, a grid kernel and a G2P
kernel. For the gradient the particle state fields carry a time dimension
(``x[t, p]``, ``v[t, p]``, ``C[t, p]``, ``F[t, p]``, t = 0..steps) so the forward
keeps every step's state; one grid is reused, and the backward loop recomputes
each step's grid and runs the kernels' ``.grad`` in reverse, as diffmpm.py does.

Per scene it
1. checks that Taichi computes the same thing as ``torchmpm.mpm_step``: the max
   relative error of x after ``--steps`` steps, and of d loss / d v0 (v0 the
   initial particle velocities, loss = x_final.mean());
2. times Taichi (float32, ``cpu_max_num_threads=--threads``): forward ms/step
   without gradients (median of ``--repeats`` runs of ``--steps`` steps after a
   warm-up that compiles the kernels, ``ti.sync()`` before each clock read) and
   backward ms/step (the reverse loop only, median of ``--bwd-repeats`` runs);
3. times torchmpm in the same process with ``torch.set_num_threads(--threads)``
   as benchmarks/bench_cpu.py does (no_grad forward; autograd backward of a
   recorded rollout, the forward excluded);
and prints the CPU, the thread count and a markdown table with the ratios
torchmpm / Taichi (above 1: Taichi is faster), then the agreement errors, Taichi's
forward with the rollout kept, the zeroing of its particle grads (not part of
the backward figure) and the bytes of its state fields.

The first run compiles the 3D gradient kernels for about 3 minutes on one core;
Taichi's offline cache (~/.cache/taichi) makes later runs start in seconds. A
full run then takes about 1.5 minutes on the 2-core machine. Taichi reads the
kernels' type annotations at run time, so this file does not use
``from __future__ import annotations``.

    pip install taichi                      # 1.7.4 was used
    python benchmarks/bench_taichi.py       # cube2d-6k, cube3d-8k, cube3d-64k, 2 threads
    python benchmarks/bench_taichi.py --scenes cube3d-64k
"""
import argparse
import os
import platform
import statistics
import sys
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import taichi as ti
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import torchmpm  # noqa: E402
from scenes import Scene, falling_cube  # noqa: E402

EPS_F32 = 1e-20  # the eps of the friction projection in float32 (docs/physics.md step 6)


@ti.data_oriented
class TaichiMPM:
    """The docs/physics.md step in Taichi, with ``slots`` copies of the particle state.

    ``slots = steps + 1`` keeps a whole rollout for the backward (needs_grad);
    ``slots = 2`` ping-pongs between two states for the gradient-free forward.
    """

    def __init__(self, scene: Scene, slots: int, needs_grad: bool) -> None:
        kw = scene.kwargs
        self.dim = dim = scene.state[0].shape[-1]
        self.n = n = scene.n_particles
        self.res = int(kw["grid_res"])
        self.dx = float(kw["dx"])
        self.inv_dx = 1.0 / self.dx
        self.dt = float(kw["dt"])
        self.gravity = [float(g) for g in kw["gravity"]]
        self.bound = int(kw["bound"])
        self.friction = float(kw["friction"])
        assert kw["material"] == "neo_hookean" and kw.get("actuation") is None
        self.slots = slots
        self.needs_grad = needs_grad

        ng = needs_grad
        self.x = ti.Vector.field(dim, ti.f32, shape=(slots, n), needs_grad=ng)
        self.v = ti.Vector.field(dim, ti.f32, shape=(slots, n), needs_grad=ng)
        self.C = ti.Matrix.field(dim, dim, ti.f32, shape=(slots, n), needs_grad=ng)
        self.F = ti.Matrix.field(dim, dim, ti.f32, shape=(slots, n), needs_grad=ng)
        self.mass = ti.field(ti.f32, shape=n)
        self.volume = ti.field(ti.f32, shape=n)
        self.mu = ti.field(ti.f32, shape=n)
        self.lam = ti.field(ti.f32, shape=n)
        grid = (self.res,) * dim
        self.grid_v_in = ti.Vector.field(dim, ti.f32, shape=grid, needs_grad=ng)
        self.grid_m_in = ti.field(ti.f32, shape=grid, needs_grad=ng)
        self.grid_v_out = ti.Vector.field(dim, ti.f32, shape=grid, needs_grad=ng)
        self.loss = ti.field(ti.f32, shape=(), needs_grad=ng)

        for field, key in ((self.mass, "mass"), (self.volume, "volume"), (self.mu, "mu"), (self.lam, "lam")):
            field.from_numpy(kw[key].numpy().astype(np.float32))
        x0, v0, C0, F0 = (t[0].numpy().astype(np.float32) for t in scene.state)
        self.load(0, x0, v0, C0, F0)

    def state_bytes(self) -> int:
        """Bytes of the particle state fields x, v, C, F (values only; their grads take as much again)."""
        return self.slots * self.n * (2 * self.dim + 2 * self.dim * self.dim) * 4

    # ---- data in and out -------------------------------------------------------------------------------------

    @ti.kernel
    def load(self, t: ti.i32, x: ti.types.ndarray(), v: ti.types.ndarray(), C: ti.types.ndarray(),
             F: ti.types.ndarray()):
        for p in range(self.n):
            for i in ti.static(range(self.dim)):
                self.x[t, p][i] = x[p, i]
                self.v[t, p][i] = v[p, i]
                for j in ti.static(range(self.dim)):
                    self.C[t, p][i, j] = C[p, i, j]
                    self.F[t, p][i, j] = F[p, i, j]

    @ti.kernel
    def _read_vector(self, f: ti.template(), t: ti.i32, out: ti.types.ndarray()):
        for p in range(self.n):
            for i in ti.static(range(self.dim)):
                out[p, i] = f[t, p][i]

    def positions(self, t: int) -> np.ndarray:
        out = np.zeros((self.n, self.dim), np.float32)
        self._read_vector(self.x, t, out)
        return out

    def velocity_grad(self, t: int) -> np.ndarray:
        out = np.zeros((self.n, self.dim), np.float32)
        self._read_vector(self.v.grad, t, out)
        return out

    # ---- the step (docs/physics.md) -------------------------------------------------------------------------------

    @ti.kernel
    def clear_grid(self):
        for I in ti.grouped(self.grid_m_in):
            self.grid_v_in[I] = ti.Vector.zero(ti.f32, self.dim)
            self.grid_m_in[I] = 0.0
            if ti.static(self.needs_grad):
                self.grid_v_in.grad[I] = ti.Vector.zero(ti.f32, self.dim)
                self.grid_m_in.grad[I] = 0.0
                self.grid_v_out.grad[I] = ti.Vector.zero(ti.f32, self.dim)

    @ti.kernel
    def p2g(self, s: ti.i32):
        dim, dx, inv_dx, dt = ti.static(self.dim, self.dx, self.inv_dx, self.dt)
        for p in range(self.n):
            xs = self.x[s, p] * inv_dx
            base = ti.cast(xs - 0.5, ti.i32)  # floor: xs - 0.5 > 0 inside the grid
            fx = xs - ti.cast(base, ti.f32)
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2]
            F = self.F[s, p]
            m = self.mass[p]
            F_inv_T = F.inverse().transpose()
            J = F.determinant()
            P = self.mu[p] * (F - F_inv_T) + self.lam[p] * ti.log(J) * F_inv_T
            G = (-4.0 * inv_dx * inv_dx * dt) * self.volume[p] * (P @ F.transpose()) + m * self.C[s, p]
            mv = m * self.v[s, p]
            for offset in ti.static(ti.grouped(ti.ndrange(*((3,) * dim)))):
                dpos = (offset - fx) * dx
                weight = 1.0
                for d in ti.static(range(dim)):
                    weight *= w[offset[d]][d]
                self.grid_m_in[base + offset] += weight * m
                self.grid_v_in[base + offset] += weight * (mv + G @ dpos)

    @ti.func
    def wall(self, v, n):
        """Friction projection of v against a wall of normal n (docs/physics.md step 6)."""
        l_n = v.dot(n)
        v_t = v - l_n * n
        l_t = ti.sqrt(v_t.dot(v_t) + EPS_F32)
        l_t_star = ti.max(l_t + self.friction * ti.min(l_n, 0.0), 0.0)
        return l_t_star * v_t / l_t + ti.max(l_n, 0.0) * n

    @ti.kernel
    def grid_op(self):
        dim, res, b, dt = ti.static(self.dim, self.res, self.bound, self.dt)
        for I in ti.grouped(self.grid_m_in):
            g = ti.Vector(self.gravity, dt=ti.f32)  # inside the loop: autodiff wants no statement outside it
            m = self.grid_m_in[I]
            v = ti.Vector.zero(ti.f32, dim)
            if m > 0:
                v = self.grid_v_in[I] / m + dt * g
            for d in ti.static(range(dim)):
                if I[d] < b:
                    v = self.wall(v, ti.Vector.unit(dim, d, ti.f32))
                if I[d] > res - 1 - b:
                    v = self.wall(v, -ti.Vector.unit(dim, d, ti.f32))
            self.grid_v_out[I] = v

    @ti.kernel
    def g2p(self, s: ti.i32, t: ti.i32):
        dim, dx, inv_dx, dt = ti.static(self.dim, self.dx, self.inv_dx, self.dt)
        for p in range(self.n):
            xs = self.x[s, p] * inv_dx
            base = ti.cast(xs - 0.5, ti.i32)
            fx = xs - ti.cast(base, ti.f32)
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2]
            new_v = ti.Vector.zero(ti.f32, dim)
            new_C = ti.Matrix.zero(ti.f32, dim, dim)
            for offset in ti.static(ti.grouped(ti.ndrange(*((3,) * dim)))):
                dpos = (offset - fx) * dx
                weight = 1.0
                for d in ti.static(range(dim)):
                    weight *= w[offset[d]][d]
                g_v = self.grid_v_out[base + offset]
                new_v += weight * g_v
                new_C += (4.0 * inv_dx * inv_dx) * weight * g_v.outer_product(dpos)
            self.v[t, p] = new_v
            self.C[t, p] = new_C
            self.F[t, p] = (ti.Matrix.identity(ti.f32, dim) + dt * new_C) @ self.F[s, p]
            self.x[t, p] = self.x[s, p] + dt * new_v

    @ti.kernel
    def compute_loss(self, t: ti.i32):
        for p in range(self.n):
            for d in ti.static(range(self.dim)):
                self.loss[None] += self.x[t, p][d] / (self.n * self.dim)

    @ti.kernel
    def clear_particle_grads(self):
        for t, p in self.x:
            self.x.grad[t, p] = ti.Vector.zero(ti.f32, self.dim)
            self.v.grad[t, p] = ti.Vector.zero(ti.f32, self.dim)
            self.C.grad[t, p] = ti.Matrix.zero(ti.f32, self.dim, self.dim)
            self.F.grad[t, p] = ti.Matrix.zero(ti.f32, self.dim, self.dim)

    # ---- rollouts --------------------------------------------------------------------------------------------

    def step(self, s: int, t: int) -> None:
        """One step from state slot s to slot t."""
        self.clear_grid()
        self.p2g(s)
        self.grid_op()
        self.g2p(s, t)

    def forward(self, steps: int) -> int:
        """``steps`` steps from slot 0; returns the slot of the final state."""
        if self.slots == 2:  # ping-pong
            for k in range(steps):
                self.step(k % 2, (k + 1) % 2)
            return steps % 2
        assert steps < self.slots
        for s in range(steps):
            self.step(s, s + 1)
        return steps

    def backward(self, steps: int) -> None:
        """Gradient of loss = mean(x[steps]) into every slot's .grad (particle grads must be zero)."""
        self.loss[None] = 0.0
        self.loss.grad[None] = 1.0
        self.compute_loss.grad(steps)
        for s in reversed(range(steps)):
            self.clear_grid()
            self.p2g(s)
            self.grid_op()
            self.g2p.grad(s, s + 1)
            self.grid_op.grad()
            self.p2g.grad(s)


# ---- torchmpm ----------------------------------------------------------------------------------------------------


def torchmpm_rollout(scene: Scene, state: tuple, steps: int) -> tuple:
    for _ in range(steps):
        state = torchmpm.mpm_step(*state, **scene.kwargs)
    return state


def torchmpm_reference(scene: Scene, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """torchmpm's x after ``steps`` steps and d mean(x_final) / d v0, both [N, dim]."""
    v0 = scene.state[1].clone().requires_grad_()
    out = torchmpm_rollout(scene, (scene.state[0], v0) + scene.state[2:], steps)
    out[0].mean().backward()
    return out[0].detach()[0].numpy(), v0.grad[0].numpy()


def time_torchmpm(scene: Scene, steps: int, repeats: int) -> tuple[float, float]:
    """(forward, backward) ms/step of torchmpm, timed as benchmarks/bench_cpu.py does."""
    with torch.no_grad():
        torchmpm_rollout(scene, scene.state, 1)  # warm-up
    fwd = []
    for _ in range(repeats):
        t = time.perf_counter()
        with torch.no_grad():
            torchmpm_rollout(scene, scene.state, steps)
        fwd.append((time.perf_counter() - t) / steps * 1e3)
    bwd = []
    for r in range(repeats + 1):
        x0 = scene.state[0].clone().requires_grad_()
        out = torchmpm_rollout(scene, (x0,) + scene.state[1:], steps)
        t = time.perf_counter()
        out[0].mean().backward()
        if r > 0:  # the first run is a warm-up
            bwd.append((time.perf_counter() - t) / steps * 1e3)
        del out, x0
    return statistics.median(fwd), statistics.median(bwd)


# ---- Taichi ------------------------------------------------------------------------------------------------------


def timed(fn: Callable[[], object]) -> float:
    """Seconds that fn takes, with ti.sync() before each clock read."""
    ti.sync()
    t = time.perf_counter()
    fn()
    ti.sync()
    return time.perf_counter() - t


def check_in_grid(sim: TaichiMPM, slot: int) -> None:
    """docs/physics.md: a stencil must never leave the grid (the kernels do not check; the scenes stay inside)."""
    base = np.floor(sim.positions(slot) * sim.inv_dx - 0.5)
    bad = (base < 0).any(1) | (base + 2 > sim.res - 1).any(1)
    if bad.any():
        raise RuntimeError(f"{int(bad.sum())} particles left the grid, first index {int(np.argmax(bad))}")


def time_taichi_forward(scene: Scene, steps: int, repeats: int) -> float:
    """Forward ms/step without gradients (ping-pong state, no needs_grad)."""
    sim = TaichiMPM(scene, slots=2, needs_grad=False)
    timed(lambda: sim.forward(2))  # warm-up: compiles the kernels
    runs = []
    for _ in range(repeats):
        runs.append(timed(lambda: sim.forward(steps)) / steps * 1e3)
    check_in_grid(sim, steps % 2)
    return statistics.median(runs)


@dataclass
class TaichiGrad:
    x_final: np.ndarray       # [N, dim] after `steps` steps
    grad_v0: np.ndarray       # [N, dim] d loss / d v0
    record_ms: float          # forward with the rollout kept (median), ms/step
    clear_ms: float           # zeroing the particle grads before a backward (median), ms/step
    backward_ms: float        # the reverse loop only (median), ms/step
    state_bytes: int          # bytes of the x, v, C, F fields of the whole rollout (grads: as much again)


def run_taichi_grad(scene: Scene, steps: int, repeats: int) -> TaichiGrad:
    """Forward keeping all states, then the DiffTaichi-style backward; one warm-up run first."""
    sim = TaichiMPM(scene, slots=steps + 1, needs_grad=True)
    rec, clear, bwd = [], [], []
    for r in range(repeats + 1):
        t_rec = timed(lambda: sim.forward(steps))
        t_clear = timed(sim.clear_particle_grads)
        t_bwd = timed(lambda: sim.backward(steps))
        if r > 0:  # the first run compiles the kernels
            rec.append(t_rec / steps * 1e3)
            clear.append(t_clear / steps * 1e3)
            bwd.append(t_bwd / steps * 1e3)
    check_in_grid(sim, steps)
    return TaichiGrad(sim.positions(steps), sim.velocity_grad(0), statistics.median(rec), statistics.median(clear),
                      statistics.median(bwd), sim.state_bytes())


# ---- report ------------------------------------------------------------------------------------------------------


def relative_errors(ti_x: np.ndarray, tm_x: np.ndarray, ti_g: np.ndarray, tm_g: np.ndarray) -> tuple[float, float]:
    """(max elementwise relative error of x, |g_ti - g_tm| / |g_tm| of d loss / d v0)."""
    x_err = float(np.max(np.abs(ti_x.astype(np.float64) - tm_x) / np.abs(tm_x)))
    g_err = float(np.linalg.norm(ti_g.astype(np.float64) - tm_g) / np.linalg.norm(tm_g))
    return x_err, g_err


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def bench_scene(name: str, args: argparse.Namespace) -> dict:
    scene = falling_cube(name)
    tm_x, tm_g = torchmpm_reference(scene, args.steps)
    grad = run_taichi_grad(scene, args.steps, args.bwd_repeats)
    x_err, g_err = relative_errors(grad.x_final, tm_x, grad.grad_v0, tm_g)
    print(f"# {name}: x rel err {x_err:.2e}, d loss/d v0 rel err {g_err:.2e}", file=sys.stderr)
    if x_err > args.x_tol:
        raise SystemExit(f"{name}: Taichi's x differs from torchmpm's by {x_err:.2e} (> {args.x_tol:g})")
    ti_fwd = time_taichi_forward(scene, args.steps, args.repeats)
    tm_fwd, tm_bwd = time_torchmpm(scene, args.steps, args.repeats)
    return dict(scene=name, n=scene.n_particles, x_err=x_err, g_err=g_err, ti_fwd=ti_fwd, ti_rec=grad.record_ms,
                ti_clear=grad.clear_ms, ti_bwd=grad.backward_ms, state_bytes=grad.state_bytes,
                tm_fwd=tm_fwd, tm_bwd=tm_bwd)


def print_report(rows: list[dict], args: argparse.Namespace) -> None:
    print(f"CPU: {cpu_model()}, {os.cpu_count()} cores; threads {args.threads} (Taichi cpu_max_num_threads, "
          f"torch.set_num_threads); taichi {'.'.join(map(str, ti.__version__))}, torch {torch.__version__}; float32, B=1, "
          f"{args.steps} steps, loss = x_final.mean()")
    print()
    print("| scene | taichi forward ms/step | taichi backward ms/step | torchmpm forward ms/step "
          "| torchmpm backward ms/step | ratio torchmpm/taichi fwd | bwd |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scene']} | {r['ti_fwd']:.3f} | {r['ti_bwd']:.3f} | {r['tm_fwd']:.3f} | {r['tm_bwd']:.3f} "
              f"| {r['tm_fwd'] / r['ti_fwd']:.2f} | {r['tm_bwd'] / r['ti_bwd']:.2f} |")
    print()
    print("| scene | particles | x rel err | d loss/d v0 rel err | taichi forward+record ms/step "
          "| taichi grad zeroing ms/step | taichi state fields bytes (grads as much again) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scene']} | {r['n']} | {r['x_err']:.1e} | {r['g_err']:.1e} | {r['ti_rec']:.3f} "
              f"| {r['ti_clear']:.3f} | {r['state_bytes']} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["cube2d-6k", "cube3d-8k", "cube3d-64k"])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=5, help="forward runs (and torchmpm backward runs)")
    ap.add_argument("--bwd-repeats", type=int, default=3, help="Taichi backward runs")
    ap.add_argument("--x-tol", type=float, default=1e-4, help="largest accepted relative error of x")
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    rows = []
    for name in args.scenes:
        # A fresh Taichi program per scene frees the previous scene's fields. ERROR hides the
        # "Loading variable ... before anything is stored" warnings Taichi 1.7 prints while
        # differentiating its own matmul helper; the gradient check below vouches for the result.
        ti.init(arch=ti.cpu, cpu_max_num_threads=args.threads, default_fp=ti.f32, log_level=ti.ERROR)
        rows.append(bench_scene(name, args))
    print_report(rows, args)


if __name__ == "__main__":
    main()
