"""torchmpm against Taichi's CPU backend (docs/benchmarks.md, "Against Taichi's CPU backend" and
"Against Taichi: the table"). The Taichi programs are in benchmarks/taichi_mpm.py, the scenes in
benchmarks/scenes.py.

Without ``--table``: the falling-cube scenes (``--scenes``). Per scene it
1. checks that Taichi computes the same thing as ``torchmpm.mpm_step``: the max relative error of x after
   ``--steps`` steps, and of d loss / d v0 (v0 the initial particle velocities, loss = x_final.mean());
2. times, interleaved round by round (a warm-up round that compiles the kernels, then ``--repeats``
   rounds, medians, ``ti.sync()`` before each clock read): Taichi's forward without gradients, Taichi's
   forward keeping every step's state and its backward (DiffTaichi's reverse loop), torchmpm's forward
   under no_grad and its recorded forward and autograd backward (float32, ``cpu_max_num_threads`` and
   ``torch.set_num_threads`` both ``--threads``);
and prints a markdown table with the ratios torchmpm / Taichi (above 1: Taichi is faster), then the
agreement errors, Taichi's forward with the rollout kept, the zeroing of its particle grads (not part of
the backward figure) and the bytes of its state fields.

``--table``: the table of docs/benchmarks.md "Against Taichi: the table", both sides in one run:
- mpm128: Taichi's own example (``python -m taichi.examples.simulation.mpm128``: water, jelly, snow,
  9,000 particles, 128^2) as it is (:class:`taichi_mpm.Mpm128`), against the same scene in torchmpm
  (``scenes.mpm128``); forward, and forward + backward (Taichi: :class:`taichi_mpm.Mpm128Diff`, the
  DiffTaichi restructure of the same substep). Checked first: the centre of mass of each material after
  ``--mpm128-check`` steps (mpm128 as it is, before its clamped hardening departs from torchmpm's) and after
  ``--mpm128-check-hardening`` steps (mpm128 with torchmpm's hardening, snow yielded), and x and
  d loss / d v0 of the restructure after ``--grad-steps`` steps;
- sand3d-32k: 32,768 particles of Drucker-Prager sand landing on the floor of a 64^3 grid, forward,
  checked by the centre of mass after ``--sand-check`` steps;
- cube3d-8k and cube3d-64k (neo-Hookean), forward / backward, checked as above;
then the cost of every torchmpm material model and of all of them mixed per particle against neo-Hookean
(benchmarks/bench_materials.py on ``--materials-scene``, torchmpm only).
Each row's torchmpm and Taichi runs are interleaved round by round. ``--quick``: a smoke test of the whole
table (few steps, one round, short checks, no cube3d-64k row; the figures mean nothing).

The first run compiles Taichi's 3D gradient kernels for a few minutes; Taichi's offline cache
(~/.cache/taichi) makes later runs start in seconds. A full ``--table`` run then takes about 5 minutes on
the 2-core machine.

    pip install taichi==1.7.4
    python benchmarks/bench_taichi.py                       # cube2d-6k, cube3d-8k, cube3d-64k, 2 threads
    python benchmarks/bench_taichi.py --scenes cube3d-64k
    python benchmarks/bench_taichi.py --table               # the table against Taichi, 2 threads
    python benchmarks/bench_taichi.py --table --quick       # the same, a smoke test (about a minute)
"""
import argparse
import os
import platform
import sys
import time
from typing import Callable, Dict

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import bench_materials  # noqa: E402
import taichi_mpm as tm  # noqa: E402
from scenes import Scene, falling_cube, mpm128, rollout, sand_block  # noqa: E402

Timer = Callable[[], Dict[str, float]]


# ---- torchmpm ----------------------------------------------------------------------------------------------------


def torchmpm_forward(scene: Scene, steps: int) -> Timer:
    """A timer of torchmpm's forward under no_grad from the scene's state: {"tm_fwd": ms/step}."""
    def run() -> Dict[str, float]:
        t = time.perf_counter()
        with torch.no_grad():
            rollout(scene, scene.state, steps)
        return {"tm_fwd": (time.perf_counter() - t) / steps * 1e3}
    return run


def torchmpm_grad(scene: Scene, steps: int) -> Timer:
    """A timer of torchmpm's recorded forward (v0 needs grad) and the backward of loss = x_final.mean():
    {"tm_rec", "tm_bwd", "tm_fb" (the two together)}, ms/step."""
    def run() -> Dict[str, float]:
        v0 = scene.state[1].clone().requires_grad_()
        t0 = time.perf_counter()
        out = rollout(scene, (scene.state[0], v0) + scene.state[2:], steps)
        t1 = time.perf_counter()
        out[0].mean().backward()
        t2 = time.perf_counter()
        return {"tm_rec": (t1 - t0) / steps * 1e3, "tm_bwd": (t2 - t1) / steps * 1e3,
                "tm_fb": (t2 - t0) / steps * 1e3}
    return run


def torchmpm_reference(scene: Scene, steps: int) -> tuple:
    """torchmpm's x after ``steps`` steps and d mean(x_final) / d v0, both [N, dim]."""
    v0 = scene.state[1].clone().requires_grad_()
    out = rollout(scene, (scene.state[0], v0) + scene.state[2:], steps)
    out[0].mean().backward()
    return out[0].detach()[0].numpy(), v0.grad[0].numpy()


# ---- Taichi ------------------------------------------------------------------------------------------------------


def taichi_forward(sim, steps: int) -> Timer:
    """A timer of ``sim.forward(steps)`` from the scene's state (``sim.reset()`` first, untimed): {"ti_fwd"}."""
    def run() -> Dict[str, float]:
        sim.reset()
        return {"ti_fwd": tm.timed(lambda: sim.forward(steps)) / steps * 1e3}
    return run


def taichi_grad(sim, steps: int) -> Timer:
    """A timer of Taichi's forward keeping every state, the zeroing of the particle grads and the reverse loop:
    {"ti_rec", "ti_clear", "ti_bwd", "ti_fb" (forward and reverse loop, without the zeroing)}, ms/step."""
    def run() -> Dict[str, float]:
        rec = tm.timed(lambda: sim.forward(steps))
        clear = tm.timed(lambda: sim.clear_particle_grads(steps))
        bwd = tm.timed(lambda: sim.backward(steps))
        return {"ti_rec": rec / steps * 1e3, "ti_clear": clear / steps * 1e3, "ti_bwd": bwd / steps * 1e3,
                "ti_fb": (rec + bwd) / steps * 1e3}
    return run


# ---- checks ------------------------------------------------------------------------------------------------------


def relative_errors(ti_x: np.ndarray, tm_x: np.ndarray, ti_g: np.ndarray, tm_g: np.ndarray) -> tuple:
    """(max elementwise relative error of x, |g_ti - g_tm| / |g_tm| of d loss / d v0)."""
    x_err = float(np.max(np.abs(ti_x.astype(np.float64) - tm_x) / np.abs(tm_x)))
    g_err = float(np.linalg.norm(ti_g.astype(np.float64) - tm_g) / np.linalg.norm(tm_g))
    return x_err, g_err


def com_error(ti_x: np.ndarray, tm_x: np.ndarray, groups: Dict[str, slice]) -> Dict[str, float]:
    """Per group (all particles without groups): the largest coordinate difference of the centres of mass
    (every particle of a group has the same mass)."""
    groups = groups or {"all": slice(None)}
    return {name: float(np.abs(ti_x[sl].astype(np.float64).mean(0) - tm_x[sl].astype(np.float64).mean(0)).max())
            for name, sl in groups.items()}


def require(ok: bool, what: str) -> None:
    if not ok:
        raise SystemExit(f"bench_taichi.py: check failed: {what}")


def fmt_com(errs: Dict[str, float]) -> str:
    return ", ".join(f"{name} {err:.1e}" for name, err in errs.items())


# ---- rows --------------------------------------------------------------------------------------------------------


def cube_row(name: str, args: argparse.Namespace) -> dict:
    """A falling-cube scene: the agreement of x and d loss / d v0, then the interleaved timings."""
    scene = falling_cube(name)
    tm.init(args.threads)
    grad_sim = tm.TaichiMPM(scene, slots=args.steps + 1, needs_grad=True)
    fwd_sim = tm.TaichiMPM(scene, slots=2, needs_grad=False)
    tm_x, tm_g = torchmpm_reference(scene, args.steps)
    ti_grad = taichi_grad(grad_sim, args.steps)
    ti_grad()  # compiles the kernels; leaves x[steps] and d loss / d v0
    tm.check_in_grid(grad_sim.positions(args.steps), grad_sim.inv_dx, grad_sim.res)
    x_err, g_err = relative_errors(grad_sim.positions(args.steps), tm_x, grad_sim.velocity_grad(0), tm_g)
    print(f"# {name}: x rel err {x_err:.2e}, d loss/d v0 rel err {g_err:.2e}", file=sys.stderr, flush=True)
    require(x_err <= args.x_tol, f"{name}: Taichi's x differs from torchmpm's by {x_err:.2e} (> {args.x_tol:g})")
    times = tm.interleaved({"tm_fwd": torchmpm_forward(scene, args.steps), "ti_fwd": taichi_forward(fwd_sim, args.steps),
                            "tm_grad": torchmpm_grad(scene, args.steps), "ti_grad": ti_grad}, args.repeats)
    return dict(scene=name, n=scene.n_particles, x_err=x_err, g_err=g_err, state_bytes=grad_sim.state_bytes(args.steps),
                check=f"x after {args.steps} steps: max rel err {x_err:.1e}; d loss/d v0: rel err {g_err:.1e}",
                **times)


def mpm128_rows(args: argparse.Namespace) -> dict:
    """mpm128: agreement (centres of mass, then the restructure's x and gradient), then the timings."""
    scene = mpm128()
    groups = scene.groups
    tm.init(args.threads)
    fused = tm.Mpm128(scene)
    variant = tm.Mpm128(scene, torchmpm_hardening=True)
    n1, n2 = args.mpm128_check, args.mpm128_check_hardening
    assert n1 <= n2
    with torch.no_grad():
        state = rollout(scene, scene.state, n1)
        fused.forward(n1)
        com_plain = com_error(fused.positions(), state[0][0].numpy(), groups)
        jp_plain = (float(state[4].min()), float(state[4].max()))
        state = rollout(scene, state, n2 - n1)
        variant.forward(n2)
        com_hard = com_error(variant.positions(), state[0][0].numpy(), groups)
        jp_hard = (float(state[4].min()), float(state[4].max()))
    print(f"# mpm128 as it is, {n1} steps: centre of mass error {fmt_com(com_plain)} (torchmpm's snow Jp "
          f"{jp_plain[0]:.3f} .. {jp_plain[1]:.3f}); with torchmpm's hardening, {n2} steps: {fmt_com(com_hard)} "
          f"(Jp {jp_hard[0]:.3f} .. {jp_hard[1]:.3f})", file=sys.stderr, flush=True)
    require(max(com_plain.values()) <= args.com_tol, f"mpm128 centres of mass after {n1} steps: {fmt_com(com_plain)}")
    require(max(com_hard.values()) <= args.com_tol,
            f"mpm128 with torchmpm's hardening, centres of mass after {n2} steps: {fmt_com(com_hard)}")
    del variant

    steps, gsteps = args.steps, args.grad_steps
    diff = tm.Mpm128Diff(scene, slots=max(steps, gsteps) + 1)
    tm_x, tm_g = torchmpm_reference(scene, gsteps)
    taichi_grad(diff, gsteps)()
    x_err, g_err = relative_errors(diff.positions(gsteps), tm_x, diff.velocity_grad(0), tm_g)
    com_diff = com_error(diff.positions(gsteps), tm_x, groups)
    print(f"# mpm128, DiffTaichi restructure, {gsteps} steps: centre of mass error {fmt_com(com_diff)}, "
          f"x max rel err {x_err:.2e}, d loss/d v0 rel err {g_err:.2e}", file=sys.stderr, flush=True)
    require(max(com_diff.values()) <= args.com_tol, f"mpm128 restructure after {gsteps} steps: {fmt_com(com_diff)}")

    times = tm.interleaved({"tm_fwd": torchmpm_forward(scene, steps), "ti_fwd": taichi_forward(fused, steps),
                            "tm_grad": torchmpm_grad(scene, steps), "ti_grad": taichi_grad(diff, steps)},
                           args.repeats)
    check_fwd = (f"centre of mass per material, {n1} steps of mpm128 as it is: {fmt_com(com_plain)}; "
                 f"{n2} steps with torchmpm's hardening (snow Jp {jp_hard[0]:.2f} .. {jp_hard[1]:.2f}): "
                 f"{fmt_com(com_hard)}")
    check_grad = (f"after {gsteps} steps: centre of mass {fmt_com(com_diff)}; x max rel err {x_err:.1e}; "
                  f"d loss/d v0 rel err {g_err:.1e}")
    return dict(times=times, check_fwd=check_fwd, check_grad=check_grad, state_bytes=diff.state_bytes(steps))


def sand_yielded(F: torch.Tensor, friction_angle: float, mu: float, lam: float) -> float:
    """The share of particles on the Drucker-Prager cone (compressed, |e'| within 0.1% of -c alpha tr)."""
    dim = F.shape[-1]
    e = torch.log(torch.linalg.svdvals(F.double()))
    tr = e.sum(-1)
    dev = (e - tr[..., None] / dim).norm(dim=-1)
    cone = -(dim * lam + 2 * mu) / (2 * mu) * tr * tm.sand_alpha(friction_angle, dim)
    return float(((tr < 0) & (dev >= 0.999 * cone)).double().mean())


def sand_row(args: argparse.Namespace) -> dict:
    """sand3d-32k: the centre of mass after --sand-check steps, then the interleaved forward timings."""
    scene = sand_block()
    tm.init(args.threads)
    sim = tm.TaichiMPM(scene, slots=2, needs_grad=False)
    n = args.sand_check
    final = sim.forward(n)
    with torch.no_grad():
        state = rollout(scene, scene.state, n)
    ti_x, tm_x = sim.positions(final), state[0][0].numpy()
    tm.check_in_grid(ti_x, sim.inv_dx, sim.res)
    com = com_error(ti_x, tm_x, scene.groups)
    dx_max = float(np.abs(ti_x - tm_x).max())
    kw = scene.kwargs
    yielded = sand_yielded(state[3][0], float(kw["friction_angle"]), float(kw["mu"][0]), float(kw["lam"][0]))
    print(f"# sand3d-32k, {n} steps: centre of mass error {fmt_com(com)}, max |x_ti - x_tm| {dx_max:.1e}, "
          f"{yielded:.0%} of the particles on the yield cone", file=sys.stderr, flush=True)
    require(max(com.values()) <= args.com_tol, f"sand3d-32k centre of mass after {n} steps: {fmt_com(com)}")
    times = tm.interleaved({"tm_fwd": torchmpm_forward(scene, args.steps), "ti_fwd": taichi_forward(sim, args.steps)},
                           args.repeats)
    return dict(times=times, check=f"centre of mass after {n} steps: {com['all']:.1e}; max |x_ti - x_tm| "
                                   f"{dx_max:.1e}; {yielded:.0%} of the particles on the yield cone")


# ---- report ------------------------------------------------------------------------------------------------------


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def header(args: argparse.Namespace) -> str:
    return (f"CPU: {cpu_model()}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}; threads "
            f"{args.threads} (Taichi cpu_max_num_threads, torch.set_num_threads); taichi {tm.version()}, torch "
            f"{torch.__version__}; float32, B=1, {args.steps} steps per run, medians of {args.repeats} interleaved "
            f"rounds")


def print_report(rows: list, args: argparse.Namespace) -> None:
    print(header(args) + ", loss = x_final.mean()")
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


def table(args: argparse.Namespace) -> None:
    start = header(args)
    m = mpm128_rows(args)
    sand = sand_row(args)
    cubes = [cube_row(name, args) for name in args.cubes]
    materials_scene = falling_cube(args.materials_scene)
    materials = bench_materials.measure(materials_scene, bench_materials.ALL_MODELS, args.materials_steps,
                                        args.repeats)

    ver = tm.version()
    print(start)
    print()
    print(f"| work | torchmpm ms/step | Taichi {ver} | ratio | target |")
    print("|---|---|---|---|---|")
    mt, st = m["times"], sand["times"]
    print(f"| Taichi's own mpm128 scene (water, jelly, snow; 9,000 particles, 128^2), forward | {mt['tm_fwd']:.3f} "
          f"| {mt['ti_fwd']:.3f} | {mt['tm_fwd'] / mt['ti_fwd']:.2f} | 0.3 |")
    print(f"| the same, forward + backward (Taichi: the DiffTaichi restructure of the same substep) "
          f"| {mt['tm_fb']:.3f} | {mt['ti_fb']:.3f} | {mt['tm_fb'] / mt['ti_fb']:.2f} | 0.3 |")
    print(f"| Drucker-Prager sand, 32,768 particles, 64^3, forward | {st['tm_fwd']:.3f} | {st['ti_fwd']:.3f} "
          f"| {st['tm_fwd'] / st['ti_fwd']:.2f} | 0.3 |")
    for r in cubes:
        print(f"| {r['scene']} neo-Hookean, forward / backward | {r['tm_fwd']:.3f} / {r['tm_bwd']:.3f} "
              f"| {r['ti_fwd']:.3f} / {r['ti_bwd']:.3f} | {r['tm_fwd'] / r['ti_fwd']:.2f} / "
              f"{r['tm_bwd'] / r['ti_bwd']:.2f} | 0.25 / 0.15 |")
    print()
    print("Both sides compute the same thing (float32):")
    print()
    print("| work | check |")
    print("|---|---|")
    print(f"| mpm128, forward | {m['check_fwd']} |")
    print(f"| mpm128, DiffTaichi restructure | {m['check_grad']} |")
    print(f"| sand3d-32k | {sand['check']} |")
    for r in cubes:
        print(f"| {r['scene']} | {r['check']} |")
    print()
    print("The parts (ms/step): torchmpm's recorded forward and its backward; Taichi's forward keeping every "
          "step's state, its reverse loop, and the zeroing of its particle grads (outside the figures above):")
    print()
    print("| work | torchmpm forward+record | torchmpm backward | Taichi forward+record | Taichi backward "
          "| Taichi grad zeroing | Taichi state fields, bytes (grads as much again) |")
    print("|---|---|---|---|---|---|---|")
    print(f"| mpm128 | {mt['tm_rec']:.3f} | {mt['tm_bwd']:.3f} | {mt['ti_rec']:.3f} | {mt['ti_bwd']:.3f} "
          f"| {mt['ti_clear']:.3f} | {m['state_bytes']} |")
    for r in cubes:
        print(f"| {r['scene']} | {r['tm_rec']:.3f} | {r['tm_bwd']:.3f} | {r['ti_rec']:.3f} | {r['ti_bwd']:.3f} "
              f"| {r['ti_clear']:.3f} | {r['state_bytes']} |")
    print()
    print(f"torchmpm's material models on {args.materials_scene} ({materials_scene.n_particles} particles, every "
          f"particle of one model; mixed: all models, particle by particle), {args.materials_steps} steps per run, "
          f"medians of {args.repeats} interleaved rounds:")
    print()
    bench_materials.print_table(materials)
    print()
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--table", action="store_true", help="the table against Taichi (see above)")
    ap.add_argument("--quick", action="store_true", help="a smoke test: few steps, one round, short checks")
    ap.add_argument("--scenes", nargs="+", default=["cube2d-6k", "cube3d-8k", "cube3d-64k"],
                    help="without --table: the falling-cube scenes")
    ap.add_argument("--cubes", nargs="+", default=None,
                    help="with --table: the falling-cube rows (default cube3d-8k cube3d-64k)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=None, help="steps per timed run (default 100)")
    ap.add_argument("--repeats", type=int, default=None, help="interleaved rounds after the warm-up (default 5)")
    ap.add_argument("--x-tol", type=float, default=1e-4, help="largest accepted relative error of x (cubes)")
    ap.add_argument("--com-tol", type=float, default=1e-4, help="largest accepted centre-of-mass difference")
    ap.add_argument("--mpm128-check", type=int, default=None, help="steps of mpm128 as it is (default 1600)")
    ap.add_argument("--mpm128-check-hardening", type=int, default=None,
                    help="steps of mpm128 with torchmpm's hardening (default 2000)")
    ap.add_argument("--grad-steps", type=int, default=None, help="steps of the mpm128 gradient check (default 600)")
    ap.add_argument("--sand-check", type=int, default=None, help="steps of the sand check (default 400)")
    ap.add_argument("--materials-scene", default=None, help="default cube3d-64k")
    ap.add_argument("--materials-steps", type=int, default=None, help="default 20")
    args = ap.parse_args()
    quick = args.quick
    defaults = dict(steps=(10, 100), repeats=(1, 5), mpm128_check=(300, 1600), mpm128_check_hardening=(300, 2000),
                    grad_steps=(20, 600), sand_check=(20, 400), materials_scene=("cube3d-8k", "cube3d-64k"),
                    materials_steps=(2, 20), cubes=(["cube3d-8k"], ["cube3d-8k", "cube3d-64k"]))
    for key, (q, full) in defaults.items():
        if getattr(args, key) is None:
            setattr(args, key, q if quick else full)

    torch.set_num_threads(args.threads)
    if args.table:
        table(args)
        return
    rows = [cube_row(name, args) for name in args.scenes]
    print_report(rows, args)


if __name__ == "__main__":
    main()
