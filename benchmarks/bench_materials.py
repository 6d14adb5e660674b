"""Cost of the materials beyond elasticity against neo-Hookean (issue 14): ms per step of the CPU kernels on
one falling-cube scene of docs/benchmarks.md (scenes) with every particle of one model, forward (no recording) and
backward (loss = x_final.mean() after --steps recorded steps). All models run in the same process, repeats
interleaved, so the ratios compare like with like. Targets: fluid <= 1.3x, sand and von Mises <= 2x.

    python benchmarks/bench_materials.py                      # cube3d-64k
    python benchmarks/bench_materials.py --scene cube3d-8k --steps 20
    python benchmarks/bench_materials.py --threads 1 --cpu-time   # on a loaded machine: CPU time, one thread
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import torchmpm  # noqa: E402
from scenes import falling_cube  # noqa: E402

TARGETS = {"fluid": 1.3, "sand": 2.0, "von_mises": 2.0}


def material_kwargs(name: str, n: int) -> dict:
    """The step arguments of model `name` for n particles (parameters that make the cube yield as it lands)."""
    if name == "mixed":  # every model, interleaved particle by particle
        kw = dict(material=torch.arange(n) % len(torchmpm.materials.MATERIALS))
        kw.update(yield_stress=20.0, friction_angle=30.0, Jp=torch.ones(n))
        return kw
    kw = dict(material=name)
    if name == "von_mises":
        kw["yield_stress"] = 20.0
    if name == "sand":
        kw["friction_angle"] = 30.0
    if name == "snow":
        kw["Jp"] = torch.ones(n)
    return kw


clock = time.perf_counter


def run(scene, kw: dict, steps: int, record: bool) -> float:
    """ms per step of a rollout (or of its backward, when record)."""
    x, v, C, F = scene.state
    Jp = kw.get("Jp")
    extra = {k: val for k, val in kw.items() if k != "Jp"}
    if record:
        x = x.clone().requires_grad_()
    t = clock()
    with torch.set_grad_enabled(record):
        state = (x, v, C, F)
        for _ in range(steps):
            out = torchmpm.mpm_step(*state, **{**scene.kwargs, **extra}, **({} if Jp is None else {"Jp": Jp}))
            state = out[:4]
            if Jp is not None:
                Jp = out[4]
        if not record:
            return (clock() - t) / steps * 1e3
        t = clock()
        state[0].mean().backward()
    return (clock() - t) / steps * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="cube3d-64k")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--models", nargs="+", default=["neo_hookean", "fluid", "snow", "sand", "von_mises", "mixed"])
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--cpu-time", action="store_true", help="time.process_time instead of wall-clock time")
    args = ap.parse_args()
    global clock
    if args.cpu_time:
        clock = time.process_time
    if args.threads:
        torch.set_num_threads(args.threads)
    scene = falling_cube(args.scene)
    n = scene.n_particles
    kws = {m: material_kwargs(m, n) for m in args.models}
    fwd = {m: [] for m in args.models}
    bwd = {m: [] for m in args.models}
    for m in args.models:  # warm-up
        run(scene, kws[m], 2, False)
        run(scene, kws[m], 2, True)
    for _ in range(args.repeats):
        for m in args.models:
            fwd[m].append(run(scene, kws[m], args.steps, False))
            bwd[m].append(run(scene, kws[m], args.steps, True))
    base_f, base_b = statistics.median(fwd["neo_hookean"]), statistics.median(bwd["neo_hookean"])
    print(f"{args.scene}: {n} particles, float32, B=1, {torch.get_num_threads()} threads, "
          f"{'CPU' if args.cpu_time else 'wall-clock'} time; medians of {args.repeats} interleaved runs of "
          f"{args.steps} steps")
    print()
    print("| model | forward ms/step | x neo-Hookean | backward ms/step | x neo-Hookean | target |")
    print("|---|---|---|---|---|---|")
    for m in args.models:
        f, b = statistics.median(fwd[m]), statistics.median(bwd[m])
        target = f"<= {TARGETS[m]}x" if m in TARGETS else ""
        print(f"| {m} | {f:.2f} | {f / base_f:.2f}x | {b:.2f} | {b / base_b:.2f}x | {target} |")


if __name__ == "__main__":
    main()
