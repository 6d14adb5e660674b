"""How fast the first steps of a CPU rollout run under each thread policy.

The adaptive policy (torchmpm.set_cpu_thread_policy, csrc/cpu/adaptive_threads.h) spends its
first steps measuring both modes; this measures what that costs against forcing the faster
mode. Per scene and policy ("adaptive", "parallel", "serial", interleaved), --repeats fresh
processes each run --steps forward steps (no recording) from a fresh start, every step timed, the first one
included (it pays the workspace's first touch in every policy). Prints, per policy, ms per step
over the first 10, 50 and --steps steps (the medians over the repeats), the ratio of the
adaptive policy to the faster forced one over the first 50 steps, and what the adaptive
policy decided (mode, steps until the decision).

    python benchmarks/bench_first_steps.py
    python benchmarks/bench_first_steps.py --scenes cube3d-64k --repeats 5 --threads 4
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from typing import Dict, List

HERE = os.path.dirname(os.path.abspath(__file__))
POLICIES = ("adaptive", "parallel", "serial")
WINDOWS = (10, 50, 300)


def measure(scene_name: str, policy: str, steps: int, threads: int, checkout: str) -> dict:
    """Runs in the child process: per-step times (ms, [steps]) of a fresh rollout, and the adaptive stats."""
    import torch

    if threads:
        torch.set_num_threads(threads)
    sys.path.insert(0, HERE)
    sys.path.insert(0, checkout)
    import torchmpm
    from scenes import falling_cube

    torchmpm.set_cpu_thread_policy(policy)
    sc = falling_cube(scene_name)
    state, times = sc.state, []
    with torch.no_grad():
        for _ in range(steps):
            t = time.perf_counter()
            state = torchmpm.mpm_step(*state, **sc.kwargs)
            times.append((time.perf_counter() - t) * 1e3)
    stats = [{k: r[k] for k in ("pass", "dim", "particles", "threads", "mode", "decided_after")}
             for r in torchmpm.cpu_thread_stats()]
    return dict(times=times, threads=torch.get_num_threads(), stats=stats)


def window_means(times: List[float], windows) -> Dict[int, float]:
    """ms per step over the first w steps, counting from the first, for each window w <= len(times)."""
    return {w: sum(times[:w]) / w for w in windows if w <= len(times)}


def run_child(scene: str, policy: str, steps: int, threads: int, checkout: str) -> dict:
    out = subprocess.run([sys.executable, __file__, "--_child", scene, policy, str(steps), str(threads), checkout],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["cube3d-64k", "cube3d-8k"])
    ap.add_argument("--steps", type=int, default=300, help="steps per rollout (the last window)")
    ap.add_argument("--repeats", type=int, default=3, help="fresh processes per scene and policy")
    ap.add_argument("--threads", type=int, default=0, help="torch.set_num_threads in the children (0: default)")
    ap.add_argument("--checkout", default=os.path.dirname(HERE), help="the torchmpm checkout to import")
    ap.add_argument("--_child", nargs=5, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._child:
        scene, policy, steps, threads, checkout = args._child
        print(json.dumps(measure(scene, policy, int(steps), int(threads), checkout)))
        return
    if args.steps < 1 or args.repeats < 1:
        ap.error(f"--steps and --repeats must be >= 1, got {args.steps} and {args.repeats}")
    windows = sorted({w for w in WINDOWS if w < args.steps} | {args.steps})
    print("| scene | threads | policy | " + " | ".join(f"first {w}" for w in windows) + " | adaptive decided |")
    print("|---|---|---|" + "---|" * len(windows) + "---|")
    for scene in args.scenes:
        # Policies interleaved within each repeat, so that a change of load on shared cores
        # falls on every policy alike; each run is its own fresh process.
        runs: Dict[str, List[dict]] = {p: [] for p in POLICIES}
        for _ in range(args.repeats):
            for policy in POLICIES:
                runs[policy].append(run_child(scene, policy, args.steps, args.threads, args.checkout))
        medians: Dict[str, Dict[int, float]] = {}
        for policy in POLICIES:
            per_run = [window_means(r["times"], windows) for r in runs[policy]]
            medians[policy] = {w: statistics.median(m[w] for m in per_run) for w in windows}
            decided = ""
            if policy == "adaptive":
                modes = [f"{s['mode']} after {s['decided_after']}" for r in runs[policy] for s in r["stats"]
                         if s["pass"] == "forward"]
                decided = "; ".join(f"{modes.count(m)}x {m}" for m in sorted(set(modes)))
            cells = " | ".join(f"{medians[policy][w]:.2f}" for w in windows)
            print(f"| {scene} | {runs[policy][0]['threads']} | {policy} | {cells} | {decided} |", flush=True)
        w = 50 if 50 in windows else windows[0]
        best = min(medians["parallel"][w], medians["serial"][w])
        print(f"| {scene} | | adaptive / best forced, first {w} | {medians['adaptive'][w] / best:.3f} | |",
              flush=True)
    print("\nms per step (mean over the first w steps, from the first step), medians of "
          f"{args.repeats} fresh processes per row.")


if __name__ == "__main__":
    main()
