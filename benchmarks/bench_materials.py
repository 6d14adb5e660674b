"""Cost of the materials beyond elasticity against neo-Hookean: ms per step of the CPU kernels on
one falling-cube scene of docs/benchmarks.md (scenes) with every particle of one model, forward (no recording) and
backward (loss = x_final.mean() after --steps recorded steps). All models run in the same process, repeats
interleaved, so the ratios compare like with like. Targets: fluid <= 1.3x, sand and von Mises <= 2x.

    python benchmarks/bench_materials.py                      # cube3d-64k
    python benchmarks/bench_materials.py --scene cube3d-8k --steps 20
    python benchmarks/bench_materials.py --threads 1 --cpu-time   # on a loaded machine: CPU time, one thread
    python benchmarks/bench_materials.py --models neo_hookean fixed_corotated linear   # any models
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from typing import Callable, Dict, List, Sequence, Tuple

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import torchmpm  # noqa: E402
from torchmpm.materials import MATERIALS  # noqa: E402
from scenes import falling_cube  # noqa: E402

TARGETS = {"fluid": 1.3, "sand": 2.0, "von_mises": 2.0}
MODELS = ("neo_hookean", "fluid", "snow", "sand", "von_mises", "mixed")  # the default
ALL_MODELS = MATERIALS + ("mixed",)  # every model, and all of them mixed per particle


def material_kwargs(name: str, n: int) -> dict:
    """The step arguments of model `name` for n particles (parameters that make the cube yield as it lands)."""
    if name == "mixed":  # every model, interleaved particle by particle
        kw = dict(material=torch.arange(n) % len(MATERIALS))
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


def run(scene, kw: dict, steps: int, record: bool, clock: Callable[[], float] = time.perf_counter) -> float:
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


def measure(scene, models: Sequence[str], steps: int, repeats: int,
            clock: Callable[[], float] = time.perf_counter) -> Dict[str, Tuple[float, float]]:
    """model -> (forward, backward) ms/step, medians of ``repeats`` runs interleaved model by model."""
    n = scene.n_particles
    kws = {m: material_kwargs(m, n) for m in models}
    fwd: Dict[str, List[float]] = {m: [] for m in models}
    bwd: Dict[str, List[float]] = {m: [] for m in models}
    for m in models:  # warm-up
        run(scene, kws[m], 2, False, clock)
        run(scene, kws[m], 2, True, clock)
    for _ in range(repeats):
        for m in models:
            fwd[m].append(run(scene, kws[m], steps, False, clock))
            bwd[m].append(run(scene, kws[m], steps, True, clock))
    return {m: (statistics.median(fwd[m]), statistics.median(bwd[m])) for m in models}


def print_table(results: Dict[str, Tuple[float, float]]) -> None:
    """The markdown table of :func:`measure`'s results, each model against neo_hookean."""
    base_f, base_b = results["neo_hookean"]
    print("| model | forward ms/step | x neo-Hookean | backward ms/step | x neo-Hookean | target |")
    print("|---|---|---|---|---|---|")
    for m, (f, b) in results.items():
        target = f"<= {TARGETS[m]}x" if m in TARGETS else ""
        label = f"mixed (ids 0-{len(MATERIALS) - 1} interleaved)" if m == "mixed" else m
        print(f"| {label} | {f:.2f} | {f / base_f:.2f}x | {b:.2f} | {b / base_b:.2f}x | {target} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="cube3d-64k")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--models", nargs="+", default=list(MODELS), help=f"any of {', '.join(ALL_MODELS)}")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--cpu-time", action="store_true", help="time.process_time instead of wall-clock time")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    models = ["neo_hookean"] + [m for m in args.models if m != "neo_hookean"]
    scene = falling_cube(args.scene)
    results = measure(scene, models, args.steps, args.repeats,
                      time.process_time if args.cpu_time else time.perf_counter)
    print(f"{args.scene}: {scene.n_particles} particles, float32, B=1, {torch.get_num_threads()} threads, "
          f"{'CPU' if args.cpu_time else 'wall-clock'} time; medians of {args.repeats} interleaved runs of "
          f"{args.steps} steps")
    print()
    print_table(results)


if __name__ == "__main__":
    main()
