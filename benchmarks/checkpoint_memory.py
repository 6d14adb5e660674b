"""Peak memory and time of a long checkpointed rollout + backward (BENCHMARKS.md cube3d-8k).

Scene: 8,000 particles on a 20^3 lattice of spacing dx/2, lowest corner at
(0.3, 0.4, 0.3), grid 64^3, dx 1/64, dt 1e-4, Neo-Hookean E=1000 nu=0.3 rho=1,
v0 = (0, -1, 0), gravity -9.8 on axis 1, bound 3, frictionless. Loss:
``x_final.mean()``, then backward.

Memory is the growth of the process's resident set during rollout + backward:
both the ``getrusage`` high-water mark delta and the peak of a 2 ms sampler of
``/proc/self/statm`` (the latter sees the peak even when the setup already raised
the high-water mark); on CUDA, ``torch.cuda.max_memory_allocated``.

Examples::

    python benchmarks/checkpoint_memory.py                       # 1,000 steps, kernel
    python benchmarks/checkpoint_memory.py --steps 10000         # the full horizon
    python benchmarks/checkpoint_memory.py --backend reference --steps 50 --checkpoint-every 10
    python benchmarks/checkpoint_memory.py --steps 300 --checkpoint-every 0   # no checkpointing
"""
from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import os
import platform
import resource
import sys
import threading
import time

import torch

from torchmpm.simulator import Simulator

GIB = 1024 ** 3


def cube_positions(n: int = 20, dx: float = 1 / 64, corner=(0.3, 0.4, 0.3)) -> torch.Tensor:
    """``[n^3, 3]`` lattice of spacing ``dx/2`` from ``corner`` (BENCHMARKS.md falling cube)."""
    k = torch.stack(torch.meshgrid(*[torch.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3).double()
    return torch.tensor(corner, dtype=torch.float64) + (k + 0.5) * dx / 2


def current_rss() -> int:
    """Resident set size in bytes (Linux), or 0 where unavailable."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):
        return 0


def max_rss() -> int:
    """getrusage high-water mark in bytes (Linux reports KiB, macOS bytes)."""
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r if sys.platform == "darwin" else r * 1024


class PeakSampler:
    """Samples the resident set in a background thread; ``peak`` is the largest seen."""

    def __init__(self, interval: float = 0.002) -> None:
        self.interval = interval
        self.peak = current_rss()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, current_rss())
            time.sleep(self.interval)

    def __enter__(self) -> "PeakSampler":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, current_rss())


def pin_mmap_threshold(nbytes: int = 64 * 1024) -> bool:
    """Make glibc serve allocations >= ``nbytes`` with mmap and return them on free.

    By default glibc raises its mmap threshold after the first large free, and
    later tensors come from the heap, whose freed pages stay resident: the
    resident set then shows the allocator's high-water mark, not the memory the
    rollout needs. Pinning the threshold makes RSS track live tensors.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return bool(libc.mallopt(-3, nbytes))  # M_MMAP_THRESHOLD = -3
    except (OSError, AttributeError):
        return False


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=1000, help="rollout length (the issue's target: 10000)")
    p.add_argument("--checkpoint-every", type=int, default=100, help="segment length k; 0 disables checkpointing")
    p.add_argument("--backend", choices=("kernel", "reference"), default="kernel")
    p.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    p.add_argument("--device", default="cpu")
    p.add_argument("--lattice", type=int, default=20, help="particles per cube edge (20 -> cube3d-8k)")
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    p.add_argument("--budget-gib", type=float, default=1.0)
    p.add_argument("--no-mallopt", action="store_true",
                   help="keep glibc's default mmap threshold (RSS then includes freed heap pages)")
    args = p.parse_args()
    pinned = False if args.no_mallopt else pin_mmap_threshold()
    if args.threads:
        torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    if args.backend == "reference":
        from torchmpm.reference import mpm_step as step_fn
    else:
        try:
            from torchmpm import mpm_step as step_fn
        except Exception as exc:  # the kernels may not be built yet
            print(f"torchmpm.mpm_step is not available ({exc}); use --backend reference", file=sys.stderr)
            return 2
    dx = 1 / 64
    sim = Simulator(cube_positions(args.lattice, dx), dx=dx, dt=1e-4, grid_res=64, gravity=(0.0, -9.8, 0.0),
                    bound=3, friction=0.0, material="neo_hookean", E=1000.0, nu=0.3, density=1.0,
                    velocity=[0.0, -1.0, 0.0], step_fn=step_fn, dtype=dtype, device=args.device)
    sim.make_parameter("velocity")  # something to differentiate with respect to
    k = args.checkpoint_every or None
    cuda = args.device.startswith("cuda")

    # Warm-up (kernel initialisation, checkpoint module import) outside the measurement.
    sim.rollout(None, 2, checkpoint_every=1 if k else None).state.x.mean().backward()
    sim.raw_velocity.grad = None
    if cuda:
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    base_rss, base_max = current_rss(), max_rss()
    state = sim.initial_state(1)
    with PeakSampler() as sampler:
        t0 = time.perf_counter()
        res = sim.rollout(state, args.steps, checkpoint_every=k)
        loss = res.state.x.mean()
        if cuda:
            torch.cuda.synchronize()
        t1 = time.perf_counter()
        loss.backward()
        if cuda:
            torch.cuda.synchronize()
        t2 = time.perf_counter()
    grad = sim.raw_velocity.grad
    finite = bool(torch.isfinite(grad).all())
    peak = max(sampler.peak - base_rss, max_rss() - base_max, 0)
    state_bytes = sum(t.numel() * t.element_size() for t in res.state)
    n_ckpt = (args.steps + k - 1) // k if k else 0

    print(f"scene        : cube3d ({sim.n_particles} particles, grid 64^3, dt 1e-4), {args.dtype}, "
          f"backend={args.backend}, device={args.device}")
    print(f"machine      : {platform.processor() or platform.machine()}, torch threads {torch.get_num_threads()}"
          + (f", {torch.cuda.get_device_name()}" if cuda else ""))
    print(f"steps        : {args.steps}, checkpoint_every={k} ({n_ckpt} stored states of "
          f"{state_bytes / 2**20:.2f} MiB each)")
    print(f"time         : forward {t1 - t0:.2f} s, backward (with recomputation) {t2 - t1:.2f} s, "
          f"total {t2 - t0:.2f} s ({(t2 - t0) / args.steps * 1e3:.2f} ms/step)")
    print(f"loss         : {loss.item():.6f}; grad wrt v0 finite: {finite}, |grad|max = {float(grad.abs().max()):.3e}")
    print(f"peak memory  : +{peak / 2**20:.1f} MiB resident{' (mmap threshold pinned)' if pinned else ''} (sampler +{(sampler.peak - base_rss) / 2**20:.1f} MiB, "
          f"ru_maxrss +{(max_rss() - base_max) / 2**20:.1f} MiB)")
    if cuda:
        print(f"peak CUDA    : {torch.cuda.max_memory_allocated() / 2**20:.1f} MiB allocated")
        peak = max(peak, torch.cuda.max_memory_allocated())
    fits = peak <= args.budget_gib * GIB
    print(f"fits in {args.budget_gib:g} GiB: {'yes' if fits else 'NO'}")
    return 0 if finite else 1


if __name__ == "__main__":
    sys.exit(main())
