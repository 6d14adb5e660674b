"""The MLS-MPM steps that benchmarks/bench_taichi.py times in Taichi, and its Taichi helpers.

Three programs, each written the idiomatic Taichi way (mpm88 / mpm128 / mpm3d / DiffTaichi's diffmpm.py):
P2G kernels that atomically add into a dense grid, a grid kernel, a G2P kernel.

- :class:`TaichiMPM`: the step of docs/physics.md (quadratic B-splines, grid update, walls of ``bound``
  cells with the friction projection, G2P) for one model, Neo-Hookean (the falling-cube scenes) or
  Drucker-Prager sand (Hencky stress and the return map of docs/physics.md, "Sand"; sand3d-32k). For the
  gradient the particle state fields carry a time dimension (``x[t, p]``, ``v[t, p]``, ``C[t, p]``,
  ``F[t, p]``, t = 0..steps) so the forward keeps every step's state; one grid is reused, and the
  backward loop recomputes each step's grid and runs the kernels' ``.grad`` in reverse, as diffmpm.py does.
- :class:`Mpm128`: Taichi's own example ``python -m taichi.examples.simulation.mpm128``
  (taichi/examples/simulation/mpm128.py, Taichi 1.7.4): its ``substep`` kernel as it is, in place on one
  particle state, three models by material id (water, jelly, snow), without the mouse attractor.
- :class:`Mpm128Diff`: the DiffTaichi restructure of that substep: the same arithmetic in three kernels
  (P2G with the deformation update and plasticity, grid, G2P) over time-indexed state, and the backward
  as for :class:`TaichiMPM`.

Taichi reads the kernels' type annotations at run time, so this file does not use
``from __future__ import annotations``.
"""
import math
import statistics
import time
from typing import Callable, Dict, List

import numpy as np
import taichi as ti

from scenes import MPM128, Scene

EPS_F32 = 1e-20  # the eps of the friction projection in float32 (docs/physics.md step 6)


def init(threads: int) -> None:
    """A fresh Taichi program on the CPU (it frees the previous program's fields), float32.

    ERROR hides the "Loading variable ... before anything is stored" warnings Taichi 1.7 prints while
    differentiating its own matmul helper; the gradient checks of bench_taichi.py vouch for the results.
    """
    ti.init(arch=ti.cpu, cpu_max_num_threads=threads, default_fp=ti.f32, log_level=ti.ERROR)


def timed(fn: Callable[[], object]) -> float:
    """Seconds that fn takes, with ti.sync() before each clock read."""
    ti.sync()
    t = time.perf_counter()
    fn()
    ti.sync()
    return time.perf_counter() - t


def interleaved(timers: Dict[str, Callable[[], Dict[str, float]]], repeats: int,
                warmup: int = 1) -> Dict[str, float]:
    """Run the timers round by round (``warmup`` rounds dropped, then ``repeats``), medians of each figure.

    Each timer runs once per round and returns its figures (ms/step) by name; a load spike then hits every
    timer of a round alike.
    """
    runs: Dict[str, List[float]] = {}
    for r in range(warmup + repeats):
        for fn in timers.values():
            for key, val in fn().items():
                if r >= warmup:
                    runs.setdefault(key, []).append(val)
    return {key: statistics.median(vals) for key, vals in runs.items()}


def version() -> str:
    return ".".join(map(str, ti.__version__))


def check_in_grid(positions: np.ndarray, inv_dx: float, res: int) -> None:
    """docs/physics.md: a stencil must never leave the grid (the kernels do not check; the scenes stay inside)."""
    base = np.floor(positions * inv_dx - 0.5)
    bad = (base < 0).any(1) | (base + 2 > res - 1).any(1)
    if bad.any():
        raise RuntimeError(f"{int(bad.sum())} particles left the grid, first index {int(np.argmax(bad))}")


@ti.func
def friction_project(v, n, friction):
    """Friction projection of v against a wall of normal n (docs/physics.md step 6)."""
    l_n = v.dot(n)
    v_t = v - l_n * n
    l_t = ti.sqrt(v_t.dot(v_t) + EPS_F32)
    l_t_star = ti.max(l_t + friction * ti.min(l_n, 0.0), 0.0)
    return l_t_star * v_t / l_t + ti.max(l_n, 0.0) * n


def sand_alpha(friction_angle: float, dim: int) -> float:
    """The Drucker-Prager cone coefficient of docs/physics.md ("Sand")."""
    s = math.sin(math.radians(friction_angle))
    return math.sqrt(2 / 3) * 2 * s / (3 - s) if dim == 3 else s / math.sqrt(2)


@ti.data_oriented
class TaichiMPM:
    """The docs/physics.md step in Taichi, with ``slots`` copies of the particle state.

    ``slots = steps + 1`` keeps a whole rollout for the backward (needs_grad);
    ``slots = 2`` ping-pongs between two states for the gradient-free forward.
    ``scene.kwargs["material"]`` is ``"neo_hookean"`` or ``"sand"`` (one friction angle for all particles).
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
        self.material = kw["material"]
        assert self.material in ("neo_hookean", "sand") and kw.get("actuation") is None
        self.alpha = sand_alpha(float(kw["friction_angle"]), dim) if self.material == "sand" else 0.0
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
        self.initial = tuple(t[0].numpy().astype(np.float32) for t in scene.state[:4])
        self.reset()

    def reset(self) -> None:
        """The scene's initial state into slot 0."""
        self.load(0, *self.initial)

    def state_bytes(self, steps: int) -> int:
        """Bytes of slots 0..steps of the state fields x, v, C, F (values only; their grads take as much again)."""
        return (steps + 1) * self.n * (2 * self.dim + 2 * self.dim * self.dim) * 4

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

    @ti.func
    def kirchhoff(self, F, mu, lam):
        """The model's Kirchhoff stress P F^T (docs/physics.md, "Elastic stresses", "Hencky stress")."""
        tau = ti.Matrix.zero(ti.f32, self.dim, self.dim)
        if ti.static(self.material == "neo_hookean"):
            F_inv_T = F.inverse().transpose()
            P = mu * (F - F_inv_T) + lam * ti.log(F.determinant()) * F_inv_T
            tau = P @ F.transpose()
        else:  # Hencky: P F^T = U diag(2 mu e + lam tr e) U^T
            U, sig, V = ti.svd(F)
            e = ti.Vector([ti.log(sig[d, d]) for d in ti.static(range(self.dim))])
            tr = e.sum()
            for d in ti.static(range(self.dim)):
                tau += (2.0 * mu * e[d] + lam * tr) * U[:, d].outer_product(U[:, d])
        return tau

    @ti.func
    def return_map(self, F, mu, lam):
        """Drucker-Prager without hardening (docs/physics.md, "Sand"); F unchanged inside the cone."""
        out = F
        if ti.static(self.material == "sand"):
            U, sig, V = ti.svd(F)
            e = ti.Vector([ti.log(sig[d, d]) for d in ti.static(range(self.dim))])
            tr = e.sum()
            if tr >= 0.0:  # the grains separate
                out = U @ V.transpose()
            else:
                e_dev = e - (tr / self.dim)
                norm = e_dev.norm()
                dg = norm + (self.dim * lam + 2.0 * mu) / (2.0 * mu) * tr * self.alpha
                if dg > 0.0:
                    e -= dg / norm * e_dev
                    z = ti.Matrix.zero(ti.f32, self.dim, self.dim)
                    for d in ti.static(range(self.dim)):
                        z[d, d] = ti.exp(e[d])
                    out = U @ z @ V.transpose()
        return out

    @ti.kernel
    def p2g(self, s: ti.i32):
        dim, dx, inv_dx, dt = ti.static(self.dim, self.dx, self.inv_dx, self.dt)
        for p in range(self.n):
            xs = self.x[s, p] * inv_dx
            base = ti.cast(xs - 0.5, ti.i32)  # floor: xs - 0.5 > 0 inside the grid
            fx = xs - ti.cast(base, ti.f32)
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2]
            m = self.mass[p]
            tau = self.kirchhoff(self.F[s, p], self.mu[p], self.lam[p])
            G = (-4.0 * inv_dx * inv_dx * dt) * self.volume[p] * tau + m * self.C[s, p]
            mv = m * self.v[s, p]
            for offset in ti.static(ti.grouped(ti.ndrange(*((3,) * dim)))):
                dpos = (offset - fx) * dx
                weight = 1.0
                for d in ti.static(range(dim)):
                    weight *= w[offset[d]][d]
                self.grid_m_in[base + offset] += weight * m
                self.grid_v_in[base + offset] += weight * (mv + G @ dpos)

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
                    v = friction_project(v, ti.Vector.unit(dim, d, ti.f32), self.friction)
                if I[d] > res - 1 - b:
                    v = friction_project(v, -ti.Vector.unit(dim, d, ti.f32), self.friction)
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
            F_trial = (ti.Matrix.identity(ti.f32, dim) + dt * new_C) @ self.F[s, p]
            self.F[t, p] = self.return_map(F_trial, self.mu[p], self.lam[p])
            self.x[t, p] = self.x[s, p] + dt * new_v

    @ti.kernel
    def compute_loss(self, t: ti.i32):
        for p in range(self.n):
            for d in ti.static(range(self.dim)):
                self.loss[None] += self.x[t, p][d] / (self.n * self.dim)

    @ti.kernel
    def clear_particle_grads(self, steps: ti.i32):
        """Zero the particle grads of slots 0..steps."""
        for t, p in ti.ndrange(steps + 1, self.n):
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


def mpm128_constants(scene: Scene) -> dict:
    """mpm128.py's module constants for ``scene`` (scenes.mpm128): n, grid, dx, dt, volume, mass, mu_0, lambda_0."""
    n, res = scene.n_particles, int(scene.kwargs["grid_res"])
    dx = 1.0 / res
    p_vol = (dx * 0.5) ** 2
    E, nu = MPM128["E"], MPM128["nu"]
    return dict(n=n, res=res, dx=dx, inv_dx=float(res), dt=MPM128["dt"], p_vol=p_vol, p_mass=p_vol * 1.0,
                mu_0=E / (2 * (1 + nu)), lambda_0=E * nu / ((1 + nu) * (1 - 2 * nu)),
                gravity=list(MPM128["gravity"]))


@ti.data_oriented
class Mpm128:
    """taichi/examples/simulation/mpm128.py's ``substep``, in place; material ids 0 water, 1 jelly, 2 snow.

    The kernel is the example's, line for line, with its module constants as attributes, ``gravity[None] * 30``
    as the constant ``(0, -30)`` and the mouse attractor (zero without a mouse) left out.
    ``torchmpm_hardening=True`` (for the agreement check only) takes snow's hardening factor as torchmpm does,
    unclamped and from the Jp after the substep's plasticity (mpm128: clamped to [0.1, 5], from the Jp before).
    """

    def __init__(self, scene: Scene, torchmpm_hardening: bool = False) -> None:
        self.torchmpm_hardening = torchmpm_hardening
        for key, val in mpm128_constants(scene).items():
            setattr(self, key, val)
        n, n_grid = self.n, self.res
        self.x = ti.Vector.field(2, dtype=float, shape=n)  # position
        self.v = ti.Vector.field(2, dtype=float, shape=n)  # velocity
        self.C = ti.Matrix.field(2, 2, dtype=float, shape=n)  # affine velocity field
        self.F = ti.Matrix.field(2, 2, dtype=float, shape=n)  # deformation gradient
        self.material = ti.field(dtype=int, shape=n)  # material id
        self.Jp = ti.field(dtype=float, shape=n)  # plastic deformation
        self.grid_v = ti.Vector.field(2, dtype=float, shape=(n_grid, n_grid))  # grid node momentum/velocity
        self.grid_m = ti.field(dtype=float, shape=(n_grid, n_grid))  # grid node mass
        self.x0 = scene.state[0][0].numpy().astype(np.float32)
        self.material_ids = (np.arange(n) // (n // 3)).astype(np.int32)
        self.reset()

    def reset(self) -> None:
        """mpm128's reset() with the scene's positions: v = 0, F = I, Jp = 1, C = 0."""
        self.x.from_numpy(self.x0)
        self.material.from_numpy(self.material_ids)
        self.v.fill(0)
        self.F.from_numpy(np.broadcast_to(np.eye(2, dtype=np.float32), (self.n, 2, 2)).copy())
        self.Jp.fill(1)
        self.C.fill(0)

    @ti.kernel
    def substep(self):
        x, v, C, F, material, Jp, grid_v, grid_m = ti.static(self.x, self.v, self.C, self.F, self.material,
                                                              self.Jp, self.grid_v, self.grid_m)
        n_grid, dx, inv_dx, dt, p_vol, p_mass, mu_0, lambda_0 = ti.static(
            self.res, self.dx, self.inv_dx, self.dt, self.p_vol, self.p_mass, self.mu_0, self.lambda_0)
        for i, j in grid_m:
            grid_v[i, j] = [0, 0]
            grid_m[i, j] = 0
        for p in x:  # Particle state update and scatter to grid (P2G)
            base = (x[p] * inv_dx - 0.5).cast(int)
            fx = x[p] * inv_dx - base.cast(float)
            # Quadratic kernels  [http://mpm.graphics   Eqn. 123, with x=fx, fx-1,fx-2]
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1) ** 2, 0.5 * (fx - 0.5) ** 2]
            # deformation gradient update
            F[p] = (ti.Matrix.identity(float, 2) + dt * C[p]) @ F[p]
            # Hardening coefficient: snow gets harder when compressed
            h = ti.max(0.1, ti.min(5, ti.exp(10 * (1.0 - Jp[p]))))
            if material[p] == 1:  # jelly, make it softer
                h = 0.3
            mu, la = mu_0 * h, lambda_0 * h
            if material[p] == 0:  # liquid
                mu = 0.0
            U, sig, V = ti.svd(F[p])
            J = 1.0
            for d in ti.static(range(2)):
                new_sig = sig[d, d]
                if material[p] == 2:  # Snow
                    new_sig = ti.min(ti.max(sig[d, d], 1 - 2.5e-2), 1 + 4.5e-3)  # Plasticity
                Jp[p] *= sig[d, d] / new_sig
                sig[d, d] = new_sig
                J *= new_sig
            if ti.static(self.torchmpm_hardening):
                h = ti.exp(10 * (1.0 - Jp[p]))
                if material[p] == 1:
                    h = 0.3
                mu, la = mu_0 * h, lambda_0 * h
                if material[p] == 0:
                    mu = 0.0
            if material[p] == 0:
                # Reset deformation gradient to avoid numerical instability
                F[p] = ti.Matrix.identity(float, 2) * ti.sqrt(J)
            elif material[p] == 2:
                # Reconstruct elastic deformation gradient after plasticity
                F[p] = U @ sig @ V.transpose()
            stress = 2 * mu * (F[p] - U @ V.transpose()) @ F[p].transpose() + ti.Matrix.identity(
                float, 2) * la * J * (J - 1)
            stress = (-dt * p_vol * 4 * inv_dx * inv_dx) * stress
            affine = stress + p_mass * C[p]
            for i, j in ti.static(ti.ndrange(3, 3)):
                # Loop over 3x3 grid node neighborhood
                offset = ti.Vector([i, j])
                dpos = (offset.cast(float) - fx) * dx
                weight = w[i][0] * w[j][1]
                grid_v[base + offset] += weight * (p_mass * v[p] + affine @ dpos)
                grid_m[base + offset] += weight * p_mass
        for i, j in grid_m:
            if grid_m[i, j] > 0:  # No need for epsilon here
                # Momentum to velocity
                grid_v[i, j] = (1 / grid_m[i, j]) * grid_v[i, j]
                grid_v[i, j] += dt * ti.Vector(self.gravity)  # gravity (mpm128: gravity[None] * 30)
                if i < 3 and grid_v[i, j][0] < 0:
                    grid_v[i, j][0] = 0  # Boundary conditions
                if i > n_grid - 3 and grid_v[i, j][0] > 0:
                    grid_v[i, j][0] = 0
                if j < 3 and grid_v[i, j][1] < 0:
                    grid_v[i, j][1] = 0
                if j > n_grid - 3 and grid_v[i, j][1] > 0:
                    grid_v[i, j][1] = 0
        for p in x:  # grid to particle (G2P)
            base = (x[p] * inv_dx - 0.5).cast(int)
            fx = x[p] * inv_dx - base.cast(float)
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2]
            new_v = ti.Vector.zero(float, 2)
            new_C = ti.Matrix.zero(float, 2, 2)
            for i, j in ti.static(ti.ndrange(3, 3)):
                # loop over 3x3 grid node neighborhood
                dpos = ti.Vector([i, j]).cast(float) - fx
                g_v = grid_v[base + ti.Vector([i, j])]
                weight = w[i][0] * w[j][1]
                new_v += weight * g_v
                new_C += 4 * inv_dx * weight * g_v.outer_product(dpos)
            v[p], C[p] = new_v, new_C
            x[p] += dt * v[p]  # advection

    def forward(self, steps: int) -> None:
        for _ in range(steps):
            self.substep()

    def positions(self) -> np.ndarray:
        return self.x.to_numpy()

    def plastic_volume(self) -> np.ndarray:
        return self.Jp.to_numpy()


@ti.data_oriented
class Mpm128Diff:
    """The DiffTaichi restructure of :class:`Mpm128`'s substep: state ``x[t, p]`` ... ``Jp[t, p]``, t < slots.

    ``p2g(s)`` does mpm128's deformation update, plasticity and scatter from slot s and writes ``F[s + 1]`` and
    ``Jp[s + 1]`` (diffmpm.py writes ``F[f + 1]`` there too); ``grid_op`` is mpm128's grid loop into a separate
    output grid; ``g2p(s)`` gathers into ``x``, ``v``, ``C`` of slot s + 1. The arithmetic is mpm128's, with its
    in-place updates of locals and fields written as fresh values (``ti.select``), which Taichi's reverse mode
    differentiates.
    """

    def __init__(self, scene: Scene, slots: int) -> None:
        for key, val in mpm128_constants(scene).items():
            setattr(self, key, val)
        n, n_grid = self.n, self.res
        self.slots = slots
        self.x = ti.Vector.field(2, ti.f32, shape=(slots, n), needs_grad=True)
        self.v = ti.Vector.field(2, ti.f32, shape=(slots, n), needs_grad=True)
        self.C = ti.Matrix.field(2, 2, ti.f32, shape=(slots, n), needs_grad=True)
        self.F = ti.Matrix.field(2, 2, ti.f32, shape=(slots, n), needs_grad=True)
        self.Jp = ti.field(ti.f32, shape=(slots, n), needs_grad=True)
        self.material = ti.field(ti.i32, shape=n)
        self.grid_v_in = ti.Vector.field(2, ti.f32, shape=(n_grid, n_grid), needs_grad=True)
        self.grid_m_in = ti.field(ti.f32, shape=(n_grid, n_grid), needs_grad=True)
        self.grid_v_out = ti.Vector.field(2, ti.f32, shape=(n_grid, n_grid), needs_grad=True)
        self.loss = ti.field(ti.f32, shape=(), needs_grad=True)
        self.material.from_numpy((np.arange(n) // (n // 3)).astype(np.int32))
        self.load(scene.state[0][0].numpy().astype(np.float32))

    def state_bytes(self, steps: int) -> int:
        """Bytes of slots 0..steps of x, v, C, F, Jp (values only; their grads take as much again)."""
        return (steps + 1) * self.n * (2 + 2 + 4 + 4 + 1) * 4

    @ti.kernel
    def load(self, x: ti.types.ndarray()):
        for p in range(self.n):
            self.x[0, p] = ti.Vector([x[p, 0], x[p, 1]])
            self.v[0, p] = ti.Vector.zero(ti.f32, 2)
            self.C[0, p] = ti.Matrix.zero(ti.f32, 2, 2)
            self.F[0, p] = ti.Matrix.identity(ti.f32, 2)
            self.Jp[0, p] = 1.0

    @ti.kernel
    def clear_grid(self):
        for i, j in self.grid_m_in:
            self.grid_v_in[i, j] = [0, 0]
            self.grid_m_in[i, j] = 0
            self.grid_v_in.grad[i, j] = [0, 0]
            self.grid_m_in.grad[i, j] = 0
            self.grid_v_out.grad[i, j] = [0, 0]

    @ti.kernel
    def p2g(self, s: ti.i32):
        dx, inv_dx, dt, p_vol, p_mass, mu_0, lambda_0 = ti.static(
            self.dx, self.inv_dx, self.dt, self.p_vol, self.p_mass, self.mu_0, self.lambda_0)
        for p in range(self.n):
            base = (self.x[s, p] * inv_dx - 0.5).cast(int)
            fx = self.x[s, p] * inv_dx - base.cast(float)
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1) ** 2, 0.5 * (fx - 0.5) ** 2]
            mat = self.material[p]
            F = (ti.Matrix.identity(float, 2) + dt * self.C[s, p]) @ self.F[s, p]
            h = ti.select(mat == 1, 0.3, ti.max(0.1, ti.min(5, ti.exp(10 * (1.0 - self.Jp[s, p])))))
            mu = ti.select(mat == 0, 0.0, mu_0 * h)
            la = lambda_0 * h
            U, sig, V = ti.svd(F)
            s0 = ti.select(mat == 2, ti.min(ti.max(sig[0, 0], 1 - 2.5e-2), 1 + 4.5e-3), sig[0, 0])
            s1 = ti.select(mat == 2, ti.min(ti.max(sig[1, 1], 1 - 2.5e-2), 1 + 4.5e-3), sig[1, 1])
            self.Jp[s + 1, p] = self.Jp[s, p] * (sig[0, 0] / s0) * (sig[1, 1] / s1)
            J = s0 * s1
            new_sig = ti.Matrix([[s0, 0.0], [0.0, s1]])
            F_new = ti.select(mat == 0, ti.Matrix.identity(float, 2) * ti.sqrt(J),
                              ti.select(mat == 2, U @ new_sig @ V.transpose(), F))
            self.F[s + 1, p] = F_new
            stress = 2 * mu * (F_new - U @ V.transpose()) @ F_new.transpose() + ti.Matrix.identity(
                float, 2) * la * J * (J - 1)
            stress = (-dt * p_vol * 4 * inv_dx * inv_dx) * stress
            affine = stress + p_mass * self.C[s, p]
            for i, j in ti.static(ti.ndrange(3, 3)):
                offset = ti.Vector([i, j])
                dpos = (offset.cast(float) - fx) * dx
                weight = w[i][0] * w[j][1]
                self.grid_v_in[base + offset] += weight * (p_mass * self.v[s, p] + affine @ dpos)
                self.grid_m_in[base + offset] += weight * p_mass

    @ti.kernel
    def grid_op(self):
        n_grid, dt = ti.static(self.res, self.dt)
        for i, j in self.grid_m_in:
            g = ti.Vector(self.gravity)
            m = self.grid_m_in[i, j]
            v = ti.Vector.zero(float, 2)
            if m > 0:
                v = (1 / m) * self.grid_v_in[i, j] + dt * g
            vx = ti.select((i < 3 and v[0] < 0) or (i > n_grid - 3 and v[0] > 0), 0.0, v[0])
            vy = ti.select((j < 3 and v[1] < 0) or (j > n_grid - 3 and v[1] > 0), 0.0, v[1])
            self.grid_v_out[i, j] = ti.Vector([vx, vy])

    @ti.kernel
    def g2p(self, s: ti.i32):
        inv_dx, dt = ti.static(self.inv_dx, self.dt)
        for p in range(self.n):
            base = (self.x[s, p] * inv_dx - 0.5).cast(int)
            fx = self.x[s, p] * inv_dx - base.cast(float)
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2]
            new_v = ti.Vector.zero(float, 2)
            new_C = ti.Matrix.zero(float, 2, 2)
            for i, j in ti.static(ti.ndrange(3, 3)):
                dpos = ti.Vector([i, j]).cast(float) - fx
                g_v = self.grid_v_out[base + ti.Vector([i, j])]
                weight = w[i][0] * w[j][1]
                new_v += weight * g_v
                new_C += 4 * inv_dx * weight * g_v.outer_product(dpos)
            self.v[s + 1, p] = new_v
            self.C[s + 1, p] = new_C
            self.x[s + 1, p] = self.x[s, p] + dt * new_v

    @ti.kernel
    def compute_loss(self, t: ti.i32):
        for p in range(self.n):
            for d in ti.static(range(2)):
                self.loss[None] += self.x[t, p][d] / (self.n * 2)

    @ti.kernel
    def clear_particle_grads(self, steps: ti.i32):
        """Zero the particle grads of slots 0..steps."""
        for t, p in ti.ndrange(steps + 1, self.n):
            self.x.grad[t, p] = ti.Vector.zero(ti.f32, 2)
            self.v.grad[t, p] = ti.Vector.zero(ti.f32, 2)
            self.C.grad[t, p] = ti.Matrix.zero(ti.f32, 2, 2)
            self.F.grad[t, p] = ti.Matrix.zero(ti.f32, 2, 2)
            self.Jp.grad[t, p] = 0.0

    @ti.kernel
    def _read_vector(self, f: ti.template(), t: ti.i32, out: ti.types.ndarray()):
        for p in range(self.n):
            for i in ti.static(range(2)):
                out[p, i] = f[t, p][i]

    def positions(self, t: int) -> np.ndarray:
        out = np.zeros((self.n, 2), np.float32)
        self._read_vector(self.x, t, out)
        return out

    def velocity_grad(self, t: int) -> np.ndarray:
        out = np.zeros((self.n, 2), np.float32)
        self._read_vector(self.v.grad, t, out)
        return out

    def step(self, s: int) -> None:
        self.clear_grid()
        self.p2g(s)
        self.grid_op()
        self.g2p(s)

    def forward(self, steps: int) -> int:
        assert steps < self.slots
        for s in range(steps):
            self.step(s)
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
            self.g2p.grad(s)
            self.grid_op.grad()
            self.p2g.grad(s)
