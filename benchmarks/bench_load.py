"""The cube3d-64k step with 1 thread and torch's default threads, quiet and beside other training processes.

What a user gets who runs a few training runs side by side on one machine. Per
(build, load, threads), in a fresh subprocess: the forward step (under no_grad)
and the backward (``torch.autograd.grad`` of one recorded step), ms per step
(median and mean of the steps, so the adaptive choice's occasional
re-measurements count) and the process's CPU time per step (all its threads),
after warm-up steps that let the adaptive thread choice settle. "load k" runs
k background training processes of the same build beside it: each trains an
initial-velocity offset of the cube3d-8k scene (50-step rollout, loss, backward,
Adam step, repeated) with torch's default threads, started before and killed
after the measurement. ``--batch B`` steps B copies of the scene in one call
(a batch of B at least the thread count runs element by element). Every configuration is measured --repeats times,
interleaved; the table gives the medians over repeats. The machine's 1-minute
load average is printed with each row (other users' work counts too).

    python benchmarks/bench_load.py                                   # this checkout
    python benchmarks/bench_load.py --before /path/to/old/checkout    # before/after in one run
    python benchmarks/bench_load.py --loads 0 2 --repeats 3 --markdown
    python benchmarks/bench_load.py --scene cube3d-8k --batch 8          # a batch of 8 scenes
    python benchmarks/bench_load.py --scene cube3d-8k --batch 8 --material sand
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from contextlib import contextmanager
from typing import Iterator

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def _import_torchmpm(checkout: str):
    sys.path.insert(0, checkout)
    sys.path.insert(1, HERE)
    import torchmpm

    assert os.path.dirname(os.path.dirname(torchmpm.__file__)) == os.path.abspath(checkout), torchmpm.__file__
    return torchmpm


def load_process(checkout: str, seconds: float) -> None:
    """A training-like loop (the background load), until `seconds` pass or the parent exits."""
    import torch

    torchmpm = _import_torchmpm(checkout)
    from scenes import falling_cube

    sc = falling_cube("cube3d-8k")
    x0, v0, C0, F0 = sc.state
    dv = torch.zeros(1, 1, 3, requires_grad=True)
    opt = torch.optim.Adam([dv], lr=1e-2)
    parent, deadline, iters = os.getppid(), time.time() + seconds, 0
    while time.time() < deadline and os.getppid() == parent:
        state = (x0, v0 + dv, C0, F0)
        for _ in range(50):
            state = torchmpm.mpm_step(*state, **sc.kwargs)
        loss = -state[0][..., 0].mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        iters += 1
        if iters == 1:
            print("ready", flush=True)


def measure(checkout: str, threads: str, scene: str, fwd_steps: int, bwd_steps: int, warmup: int,
            batch: int = 1, material: str = "neo_hookean") -> dict:
    """Runs in the child: times the forward and backward of one step of `batch` copies of `scene`."""
    import torch

    torchmpm = _import_torchmpm(checkout)
    from scenes import falling_cube

    if threads != "default":
        torch.set_num_threads(int(threads))
    sc = falling_cube(scene)
    if material != "neo_hookean":
        from bench_materials import material_kwargs

        sc.kwargs.update(material_kwargs(material, sc.state[0].shape[1]))
    sc.state = tuple(t.expand(batch, *t.shape[1:]).contiguous() for t in sc.state)

    def timed(fn, n):
        wall, cpu = [], []
        for _ in range(n):
            t, c = time.perf_counter(), time.process_time()
            fn()
            wall.append((time.perf_counter() - t) * 1e3)
            cpu.append((time.process_time() - c) * 1e3)
        return wall, cpu

    def forward():
        with torch.no_grad():
            torchmpm.mpm_step(*sc.state, **sc.kwargs)

    leaves = [t.clone().requires_grad_() for t in sc.state]
    out = torchmpm.mpm_step(*leaves, **sc.kwargs)
    cot = [torch.randn_like(o) for o in out]

    def backward():
        torch.autograd.grad(out, leaves, cot, retain_graph=True)

    timed(forward, warmup)
    fw, fc = timed(forward, fwd_steps)
    timed(backward, max(warmup // 3, 1))
    bw, bc = timed(backward, bwd_steps)
    stats = torchmpm.cpu_thread_stats() if hasattr(torchmpm, "cpu_thread_stats") else []
    mode = {r["pass"]: ("serial" if r["serial"] else "parallel") for r in stats if r["dim"] == 3}
    return dict(threads=torch.get_num_threads(), fwd=statistics.median(fw), fwd_mean=statistics.mean(fw),
                fwd_cpu=statistics.median(fc), bwd=statistics.median(bw), bwd_mean=statistics.mean(bw),
                bwd_cpu=statistics.median(bc), mode=mode)


def _loadavg() -> float:
    try:
        with open("/proc/loadavg") as f:
            return float(f.read().split()[0])
    except OSError:
        return float("nan")


@contextmanager
def background_trainers(checkout: str, n_load: int, seconds: float) -> Iterator[None]:
    """``n_load`` training processes (load_process) of ``checkout`` running, each past its imports and
    first iteration; stopped on exit. Also the load of ``bench_batch.py --load``."""
    loaders = [subprocess.Popen([sys.executable, os.path.abspath(__file__), "--_load", checkout, str(seconds)],
                                stdout=subprocess.PIPE, text=True) for _ in range(n_load)]
    try:
        for p in loaders:
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError("a background training process failed to start")
        yield
    finally:
        for p in loaders:
            p.kill()
            p.wait()


def run_config(checkout: str, n_load: int, threads_list, args) -> list:
    """Starts n_load background trainers of `checkout`, measures each thread count, stops them."""
    rows = []
    with background_trainers(checkout, n_load, args.load_seconds):
        for threads in threads_list:
            la = _loadavg()
            out = subprocess.run([sys.executable, __file__, "--_measure", checkout, threads, args.scene,
                                  str(args.fwd_steps), str(args.bwd_steps), str(args.warmup), str(args.batch),
                                  args.material],
                                 check=True, capture_output=True, text=True).stdout
            r = json.loads(out.strip().splitlines()[-1])
            r.update(load=n_load, loadavg=la, threads_arg=threads)
            rows.append(r)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--before", help="a checkout (with its extension built in place) to compare against")
    ap.add_argument("--after", default=ROOT, help="the checkout to measure (default: this one)")
    ap.add_argument("--scene", default="cube3d-64k")
    ap.add_argument("--batch", type=int, default=1, help="copies of the scene stepped in one call (default 1)")
    ap.add_argument("--material", default="neo_hookean",
                    help="the measured scene's model, with bench_materials.py's parameters (the load stays elastic)")
    ap.add_argument("--loads", type=int, nargs="+", default=[0, 2], help="background training processes")
    ap.add_argument("--threads", nargs="+", default=["1", "default"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--fwd-steps", type=int, default=40)
    ap.add_argument("--bwd-steps", type=int, default=15)
    ap.add_argument("--warmup", type=int, default=30, help="forward steps before timing (the adaptive choice settles)")
    ap.add_argument("--load-seconds", type=float, default=300, help="upper bound on a background process's life")
    ap.add_argument("--json", help="also write all rows here")
    ap.add_argument("--_load", nargs=2, help=argparse.SUPPRESS)
    ap.add_argument("--_measure", nargs=8, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._load:
        load_process(args._load[0], float(args._load[1]))
        return
    if args._measure:
        c, th, sc, nf, nb, w, b, m = args._measure
        print(json.dumps(measure(c, th, sc, int(nf), int(nb), int(w), int(b), m)))
        return

    builds = ([("before", args.before)] if args.before else []) + [("after", args.after)]
    rows = []
    for rep in range(args.repeats):
        for n_load in args.loads:
            for name, checkout in builds:
                for r in run_config(checkout, n_load, args.threads, args):
                    r.update(build=name, repeat=rep)
                    rows.append(r)
                    print(f"# rep {rep} load {n_load} {name} threads {r['threads_arg']}: fwd {r['fwd']:.2f} ms "
                          f"(cpu {r['fwd_cpu']:.2f}), bwd {r['bwd']:.2f} ms (cpu {r['bwd_cpu']:.2f}) "
                          f"mode {r['mode']} loadavg {r['loadavg']:.1f}", file=sys.stderr, flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)

    import platform

    print(f"{args.scene} ({args.material}), float32, B={args.batch}; {os.cpu_count()} cores "
          f"({platform.machine()}); medians over {args.repeats} repeats of per-step medians "
          f"({args.fwd_steps} forward, {args.bwd_steps} backward steps)")
    print()
    print("| background trainers | build | threads | forward ms | forward mean ms | forward CPU ms | backward ms "
          "| backward mean ms | backward CPU ms | mode (fwd/bwd) | load avg |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for n_load in args.loads:
        for name, _ in builds:
            for th in args.threads:
                sel = [r for r in rows if r["load"] == n_load and r["build"] == name and r["threads_arg"] == th]
                med = lambda k: statistics.median(r[k] for r in sel)  # noqa: E731
                modes = sorted({f"{r['mode'].get('forward', '-')}/{r['mode'].get('backward', '-')}" for r in sel})
                label = f"{sel[0]['threads']}" + (" (default)" if th == "default" else "")
                print(f"| {n_load} | {name} | {label} | {med('fwd'):.2f} | {med('fwd_mean'):.2f} | {med('fwd_cpu'):.2f} "
                      f"| {med('bwd'):.2f} | {med('bwd_mean'):.2f} | {med('bwd_cpu'):.2f} | "
                      f"{', '.join(modes) if any(r['mode'] for r in sel) else '-'} | {med('loadavg'):.1f} |")


if __name__ == "__main__":
    main()
