"""GPU benchmark of torchmpm.mpm_step on the falling-cube scenes of docs/benchmarks.md (scenes).

Per scene (float32, B=1): ms per step of (1) forward without recording, (2)
forward with recording, (3) backward of loss = x_final.mean() after --steps
steps (x0 requires grad, as in bench_cpu.py); peak GPU memory of the recorded
rollout + backward (torch.cuda.max_memory_allocated); a CUDA-graph replay of a
10-step no-grad rollout (the step skips its out-of-grid sync while the stream is
capturing); and a bandwidth floor: bytes a forward step must move at least
(particle state read + written once, the touched grid nodes written and read
once) over the measured device-to-device copy bandwidth. Timed with CUDA events
after a warm-up; medians of --repeats runs.

    python benchmarks/bench_gpu.py
    python benchmarks/bench_gpu.py --scenes cube3d-64k --steps 200 --repeats 9
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import traceback

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import torchmpm  # noqa: E402
from scenes import SCENES, falling_cube  # noqa: E402

PARAMS = ("mass", "volume", "mu", "lam")


def cuda_ms(fn, repeats: int) -> list:
    """Milliseconds of fn() per run, CUDA events around each run."""
    out = []
    for _ in range(repeats):
        a, b = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        a.record()
        fn()
        b.record()
        b.synchronize()
        out.append(a.elapsed_time(b))
    return out


def copy_bandwidth_gbs(nbytes: int = 1 << 30, repeats: int = 10) -> float:
    """Device-to-device copy bandwidth (bytes read + written per second), GB/s."""
    n = nbytes // 4
    a = torch.empty(n, dtype=torch.float32, device="cuda").fill_(1.0)
    b = torch.empty_like(a)
    b.copy_(a)
    ms = statistics.median(cuda_ms(lambda: b.copy_(a), repeats))
    del a, b
    torch.cuda.empty_cache()
    return 2 * nbytes / (ms * 1e-3) / 1e9


def forward_bytes(dim: int, n: int, x: torch.Tensor, dx: float) -> float:
    """Least bytes a float32 forward step moves: particle state in and out, grid nodes once each way."""
    read = 2 * dim + 2 * dim * dim + 4   # x, v, C, F, mass, volume, mu, lam
    write = 2 * dim + 2 * dim * dim      # x, v, C, F
    lo = torch.floor(x.amin(dim=(0, 1)) / dx - 0.5)
    hi = torch.floor(x.amax(dim=(0, 1)) / dx - 0.5) + 2
    nodes = float(torch.prod(hi - lo + 1))
    return 4.0 * (n * (read + write) + 2 * nodes * (dim + 1))


def measure(name: str, steps: int, repeats: int) -> dict:
    sc = falling_cube(name, torch.float32, "cuda")
    N = sc.n_particles
    dim = SCENES[name][0]
    kw = dict(sc.kwargs)
    # [1, N] parameters: mpm_step then reuses them as they are, and its cached CFL
    # check does not re-run (and sync) every step as it would for fresh [N] -> [1, N] views.
    for k in PARAMS:
        kw[k] = kw[k].reshape(1, N).contiguous()

    def roll(state, n):
        for _ in range(n):
            state = torchmpm.mpm_step(*state, **kw)
        return state

    # Warm-up: kernels loaded, allocator pools grown.
    with torch.no_grad():
        roll(sc.state, 3)
    x0 = sc.state[0].clone().requires_grad_()
    roll((x0,) + sc.state[1:], 3)[0].mean().backward()
    torch.cuda.synchronize()

    with torch.no_grad():
        fwd = [ms / steps for ms in cuda_ms(lambda: roll(sc.state, steps), repeats)]

    rec, bwd, peak, peak_inc = [], [], 0, 0
    for r in range(repeats):
        torch.cuda.synchronize()
        base = torch.cuda.memory_allocated()
        torch.cuda.reset_peak_memory_stats()
        x0 = sc.state[0].clone().requires_grad_()
        e0, e1, e2 = (torch.cuda.Event(enable_timing=True) for _ in range(3))
        e0.record()
        out = roll((x0,) + sc.state[1:], steps)
        e1.record()
        out[0].mean().backward()
        e2.record()
        e2.synchronize()
        rec.append(e0.elapsed_time(e1) / steps)
        bwd.append(e1.elapsed_time(e2) / steps)
        peak = max(peak, torch.cuda.max_memory_allocated())
        peak_inc = max(peak_inc, torch.cuda.max_memory_allocated() - base)
        del out, x0

    graph_ms, graph_note = None, ""
    try:
        static = [t.clone() for t in sc.state]
        with torch.no_grad():
            side = torch.cuda.Stream()
            side.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(side):
                roll(static, 10)
            torch.cuda.current_stream().wait_stream(side)
            g = torch.cuda.CUDAGraph()
            with torch.cuda.graph(g):
                graph_out = roll(static, 10)
            g.replay()
            eager = roll(static, 10)
            torch.cuda.synchronize()
            err = max(float((a - b).abs().max()) for a, b in zip(graph_out, eager))
            graph_ms = statistics.median(cuda_ms(g.replay, repeats)) / 10
            graph_note = f"replay matches eager to {err:.1e}"
        del g, graph_out
    except Exception as e:  # report, do not abort the benchmark
        graph_note = f"capture failed: {type(e).__name__}: {str(e).splitlines()[0][:120]}"

    return dict(scene=name, n=N, steps=steps, fwd=statistics.median(fwd), rec=statistics.median(rec),
                bwd=statistics.median(bwd), peak_mb=peak / 2**20, peak_inc_mb=peak_inc / 2**20, graph=graph_ms,
                graph_note=graph_note, bytes=forward_bytes(dim, N, sc.state[0], kw["dx"]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=list(SCENES))
    ap.add_argument("--steps", type=int, default=100, help="rollout length")
    ap.add_argument("--steps-512k", type=int, default=None, help="rollout length of cube3d-512k (default --steps)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", help="also write the rows here")
    args = ap.parse_args()
    if not torch.cuda.is_available():
        sys.exit("bench_gpu: no CUDA device")
    if not torchmpm.built_with_cuda():
        sys.exit("bench_gpu: torchmpm was built without its CUDA kernels (TORCHMPM_WITH_CUDA=1 pip install ...)")

    bw = copy_bandwidth_gbs()
    rows = []
    for name in args.scenes:
        steps = args.steps_512k if (name == "cube3d-512k" and args.steps_512k) else args.steps
        try:
            rows.append(measure(name, steps, args.repeats))
        except Exception as e:
            traceback.print_exc()
            rows.append(dict(scene=name, error=f"{type(e).__name__}: {str(e).splitlines()[0][:160]}"))
        torch.cuda.empty_cache()
        print(f"# done {name}", file=sys.stderr, flush=True)

    dev = torch.cuda.get_device_properties(0)
    print(f"GPU: {torch.cuda.get_device_name(0)} ({dev.multi_processor_count} SMs, {dev.total_memory / 2**30:.0f} GiB), "
          f"torch {torch.__version__}, CUDA {torch.version.cuda}; float32, B=1; "
          f"device-to-device copy {bw:.0f} GB/s")
    print()
    print("| scene | particles | steps | forward ms/step | forward+record ms/step | backward ms/step | peak MB "
          "(increase) | graph forward ms/step | forward MB/step (least) | bandwidth floor ms/step | forward / floor |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['scene']} | error: {r['error']} |||||||||")
            continue
        floor = r["bytes"] / (bw * 1e9) * 1e3
        graph = f"{r['graph']:.4f}" if r["graph"] is not None else "n/a"
        print(f"| {r['scene']} | {r['n']:,} | {r['steps']} | {r['fwd']:.4f} | {r['rec']:.4f} | {r['bwd']:.4f} "
              f"| {r['peak_mb']:.0f} ({r['peak_inc_mb']:.0f}) | {graph} | {r['bytes'] / 1e6:.1f} | {floor:.4f} "
              f"| {r['fwd'] / floor:.0f}x |")
    print()
    for r in rows:
        if "graph_note" in r:
            print(f"- {r['scene']}: CUDA graph: {r['graph_note']}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dict(gpu=torch.cuda.get_device_name(0), copy_gbs=bw, rows=rows), f, indent=1)


if __name__ == "__main__":
    main()
