"""Cost of colliders on the CPU step: cube3d-64k (docs/benchmarks.md (scenes)) with no colliders, four
primitives (half-space floor, sphere, box, capsule, all touching the cube), and one mesh collider
(an icosphere's sampled SDF cutting into the cube).

Per configuration: ms per step of the forward without recording and of forward + backward (loss
= x_final.mean() after --steps steps), as process CPU time (``time.process_time``, which a loaded
shared machine disturbs far less than wall time) and wall time. The configurations are
interleaved within each repeat, so machine load hits them alike; medians over --repeats and the
ratios to no colliders are printed. The issue's targets: four primitives <= +15%, a mesh
collider <= +30%.

    python benchmarks/bench_colliders.py --steps 20 --repeats 7 --threads 1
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
from torchmpm import colliders as C  # noqa: E402
from scenes import falling_cube  # noqa: E402


def configurations(dtype) -> dict:
    """The cube spans x, z in [0.3, 0.61], y in [0.4, 0.71]."""
    import trimesh

    prims = [C.HalfSpace([0.0, 1.0, 0.0], position=[0.0, 0.45, 0.0], friction=0.5),
             C.Sphere(0.08, position=[0.35, 0.6, 0.35]),
             C.Box([0.05, 0.04, 0.05], position=[0.55, 0.65, 0.55], axis_angle=[0.0, 0.4, 0.0], friction=float("inf")),
             C.Capsule([0.0, 0.0, 0.1], 0.03, position=[0.45, 0.7, 0.45], velocity=[0.1, 0.0, 0.0])]
    mesh = C.MeshSDF(trimesh.creation.icosphere(subdivisions=3, radius=0.12), resolution=32,
                     position=[0.45, 0.5, 0.45], friction=0.3)
    return {"none": None, "4 primitives": prims, "mesh": [mesh]}


def time_config(sc, colliders, steps: int, backward: bool) -> tuple:
    def roll(state):
        for _ in range(steps):
            state = torchmpm.mpm_step(*state, **sc.kwargs, colliders=colliders)
        return state

    t, c = time.perf_counter(), time.process_time()
    if backward:
        x0 = sc.state[0].clone().requires_grad_()
        out = roll((x0,) + sc.state[1:])
        out[0].mean().backward()
    else:
        with torch.no_grad():
            roll(sc.state)
    return (time.process_time() - c) / steps * 1e3, (time.perf_counter() - t) / steps * 1e3


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    sc = falling_cube("cube3d-64k")
    configs = configurations(sc.state[0].dtype)
    times = {(name, mode): [] for name in configs for mode in ("forward", "forward+backward")}
    for name, cs in configs.items():  # warm-up
        time_config(sc, cs, 2, False)
        time_config(sc, cs, 2, True)
    for _ in range(args.repeats):
        for mode in ("forward", "forward+backward"):
            for name, cs in configs.items():
                times[(name, mode)].append(time_config(sc, cs, args.steps, mode != "forward"))
    print(f"cube3d-64k, {torch.get_num_threads()} threads, {args.steps} steps x {args.repeats} repeats "
          f"(medians, ms/step; CPU time, then wall time)\n")
    print("| colliders | forward CPU | ratio | fwd+bwd CPU | ratio | forward wall | ratio | fwd+bwd wall | ratio |")
    print("|---|---|---|---|---|---|---|---|---|")
    med = {key: [statistics.median(v[i] for v in vals) for i in (0, 1)] for key, vals in times.items()}
    for name in configs:
        cells = []
        for i in (0, 1):
            for mode in ("forward", "forward+backward"):
                m, b = med[(name, mode)][i], med[("none", mode)][i]
                cells += [f"{m:.2f}", f"{m / b:.3f}"]
        cells = cells[0:2] + cells[2:4] + cells[4:6] + cells[6:8]
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
