"""The cost of multi-field contact (docs/benchmarks.md, "Multi-field contact").

    python benchmarks/multi_field.py                 # float32, 30 interleaved repeats
    python benchmarks/multi_field.py --dtype float64 --repeats 50

Two cubes of cube3d-8k (benchmarks/scenes.py: 20^3 particles each, 64^3 grid) side by side,
touching, pressed together at 1 m/s each, stepped once as two fields (``field`` 0 and 1,
``field_friction=0.5``) and once as one body (no ``field``). Each repeat times one forward step
of each (no autograd) and one backward step of each (the hand-derived backward alone, from fixed
cotangents of the step's outputs), the four interleaved, after warm-up steps; the table gives their
medians and the ratio fields / one body.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

import torchmpm  # noqa: E402
from scenes import falling_cube  # noqa: E402


def two_cubes(dtype: torch.dtype):
    """``(state, kwargs, field)``: two cube3d-8k cubes touching along x, approaching each other at 1 m/s."""
    scene = falling_cube("cube3d-8k", dtype)
    x, v, C, F = scene.state
    N = x.shape[1]
    dx = scene.kwargs["dx"]
    shift = torch.zeros(3, dtype=dtype)
    shift[0] = 10 * dx  # the cube's width: 20 particles at dx / 2
    x2 = torch.cat([x, x + shift], 1)
    v2 = torch.zeros_like(x2)
    v2[0, :N, 0], v2[0, N:, 0] = 1.0, -1.0
    state = (x2, v2, torch.cat([C, C], 1), torch.cat([F, F], 1))
    kw = {k: (torch.cat([t, t]) if isinstance(t, torch.Tensor) else t) for k, t in scene.kwargs.items()}
    field = torch.cat([torch.zeros(N, dtype=torch.int64), torch.ones(N, dtype=torch.int64)])
    return state, kw, field


def timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=5)
    args = ap.parse_args()
    dtype = getattr(torch, args.dtype)
    state, kw, field = two_cubes(dtype)
    fields = dict(field=field, field_friction=0.5)
    x, v, C, F = state

    def forward(extra):
        with torch.no_grad():
            torchmpm.mpm_step(x, v, C, F, **kw, **extra)

    leaves = [t.clone().requires_grad_() for t in state]
    cotangents = [torch.randn_like(t) for t in state]
    graphs = {}  # the forward of each, kept: the backward is timed alone

    def backward(name, extra):
        if name not in graphs:
            graphs[name] = torchmpm.mpm_step(*leaves, **kw, **extra)
        torch.autograd.grad(graphs[name], leaves, cotangents, retain_graph=True)

    cases = {"forward, two fields": lambda: forward(fields), "forward, one body": lambda: forward({}),
             "backward, two fields": lambda: backward("fields", fields),
             "backward, one body": lambda: backward("one", {})}
    for fn in cases.values():
        for _ in range(args.warmup):
            fn()
    times = {name: [] for name in cases}
    for _ in range(args.repeats):
        for name, fn in cases.items():
            times[name].append(timed(fn))
    med = {name: statistics.median(t) * 1e3 for name, t in times.items()}
    print(f"two cube3d-8k bodies pressed together, {x.shape[1]} particles, {args.dtype}, "
          f"{torch.get_num_threads()} threads, median of {args.repeats} interleaved repeats")
    print(f"{'step':<32} {'ms':>8}")
    for name, ms in med.items():
        print(f"{name:<32} {ms:8.2f}")
    for what in ("forward", "backward"):
        print(f"{what}: fields / one body = {med[what + ', two fields'] / med[what + ', one body']:.2f}x")


if __name__ == "__main__":
    main()
