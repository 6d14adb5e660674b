"""CPU benchmark of torchmpm.mpm_step against the pure-PyTorch reference.

Scenes of docs/benchmarks.md (scenes). Per scene and backend, in a fresh subprocess (so
peak memory is that run's): ms per step of (1) forward without recording,
(2) forward with recording, (3) backward, for loss = x_final.mean() after
--steps steps; the memory kept by the recorded rollout (bytes of tensors saved
for backward) and the process's peak RSS increase. Medians of --repeats runs
after a warm-up. Prints a markdown table and the speed-ups.

    python benchmarks/bench_cpu.py                 # all CPU scenes
    python benchmarks/bench_cpu.py --scenes cube3d-64k --steps 100 --ref-steps 3
    python benchmarks/bench_cpu.py --no-reference --threads 1 --checkout /path/to/other/checkout
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def measure(scene_name: str, backend: str, steps: int, repeats: int, checkout: str, threads: int) -> dict:
    """Runs in the child process: times one (scene, backend) with torchmpm from `checkout`."""
    import torch

    if threads:
        torch.set_num_threads(threads)
    sys.path.insert(0, HERE)
    sys.path.insert(0, checkout)
    import torchmpm
    from scenes import falling_cube

    step = torchmpm.mpm_step if backend == "torchmpm" else torchmpm.reference.mpm_step
    sc = falling_cube(scene_name)

    def roll(state, n):
        for _ in range(n):
            state = step(*state, **sc.kwargs)
        return state

    with torch.no_grad():
        roll(sc.state, 1)  # warm-up
    fwd = []
    for _ in range(repeats):
        t = time.perf_counter()
        with torch.no_grad():
            roll(sc.state, steps)
        fwd.append((time.perf_counter() - t) / steps * 1e3)

    saved = [0]

    def pack(t):
        saved[0] += t.numel() * t.element_size()
        return t

    rec, bwd = [], []
    rss0 = _rss_mb()
    peak0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    for r in range(repeats + 1):
        x0 = sc.state[0].clone().requires_grad_()
        saved[0] = 0
        t = time.perf_counter()
        with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
            out = roll((x0,) + sc.state[1:], steps)
        t1 = time.perf_counter()
        out[0].mean().backward()
        t2 = time.perf_counter()
        if r > 0:  # the first recorded run is a warm-up
            rec.append((t1 - t) / steps * 1e3)
            bwd.append((t2 - t1) / steps * 1e3)
        del out, x0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return dict(scene=scene_name, backend=backend, steps=steps, n=sc.n_particles, fwd=statistics.median(fwd),
                rec=statistics.median(rec), bwd=statistics.median(bwd), saved_mb=saved[0] / 2**20,
                peak_rss_mb=max(peak, peak0) - rss0, threads=torch.get_num_threads())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["cube2d-6k", "cube3d-8k", "cube3d-64k"])
    ap.add_argument("--steps", type=int, default=100, help="rollout length for torchmpm")
    ap.add_argument("--ref-steps", type=int, default=3, help="rollout length for the (slow) reference")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ref-repeats", type=int, default=3)
    ap.add_argument("--no-reference", action="store_true")
    ap.add_argument("--json", help="also write the rows here")
    ap.add_argument("--checkout", default=os.path.dirname(HERE), help="whose torchmpm to import (default: this one)")
    ap.add_argument("--threads", type=int, default=0, help="torch.set_num_threads (default: torch's)")
    ap.add_argument("--_child", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._child:
        name, backend, steps, repeats = args._child
        print(json.dumps(measure(name, backend, int(steps), int(repeats), args.checkout, args.threads)))
        return

    rows = []
    for name in args.scenes:
        runs = [("torchmpm", args.steps, args.repeats)]
        if not args.no_reference:
            runs.append(("reference", args.ref_steps, args.ref_repeats))
        for backend, steps, repeats in runs:
            out = subprocess.run([sys.executable, __file__, "--_child", name, backend, str(steps), str(repeats),
                                  "--checkout", args.checkout, "--threads", str(args.threads)],
                                 check=True, capture_output=True, text=True).stdout
            rows.append(json.loads(out.strip().splitlines()[-1]))
            print(f"# done {name} {backend}", file=sys.stderr)

    import torch

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(f"CPU: {cpu}, {os.cpu_count()} cores, torch {torch.__version__}, threads {rows[0]['threads']}, float32, B=1")
    print()
    print("| scene | backend | steps | forward ms/step | forward+record ms/step | backward ms/step "
          "| saved for backward MB | peak RSS increase MB |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scene']} | {r['backend']} | {r['steps']} | {r['fwd']:.3f} | {r['rec']:.3f} | {r['bwd']:.3f} "
              f"| {r['saved_mb']:.1f} | {r['peak_rss_mb']:.1f} |")
    if not args.no_reference:
        print()
        print("| scene | forward speed-up | forward+record speed-up | backward speed-up |")
        print("|---|---|---|---|")
        for name in args.scenes:
            ours = next(r for r in rows if r["scene"] == name and r["backend"] == "torchmpm")
            ref = next(r for r in rows if r["scene"] == name and r["backend"] == "reference")
            print(f"| {name} | {ref['fwd'] / ours['fwd']:.1f}x | {ref['rec'] / ours['rec']:.1f}x "
                  f"| {ref['bwd'] / ours['bwd']:.1f}x |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
