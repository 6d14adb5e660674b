"""Peak memory and time of a long checkpointed rollout + backward (docs/benchmarks.md (scenes) cube3d-8k), as a user's script gets them.

Scene: 8,000 particles on a 20^3 lattice of spacing dx/2, lowest corner at
(0.3, 0.4, 0.3), grid 64^3, dx 1/64, dt 1e-4, Neo-Hookean E=1000 nu=0.3 rho=1,
v0 = (0, -1, 0), gravity -9.8 on axis 1, bound 3, frictionless. Loss:
``x_final.mean()``, then backward.

The rollout runs in a fresh subprocess that does what a plain user script does
(build the Simulator, roll out, backward; no allocator settings, no sampler
thread; a 2-step rollout first keeps lazy imports out of the figures). Memory
is that process's resident-set high-water mark (``VmHWM`` of
``/proc/self/status``, the kernel's exact peak over the process's life) and its
increase over the resident set just before the rollout; on CUDA,
``torch.cuda.max_memory_allocated``. The peak varies from run to run under
glibc's malloc: --repeats runs several processes.

Examples::

    python benchmarks/checkpoint_memory.py                       # 1,000 steps, kernel
    python benchmarks/checkpoint_memory.py --steps 10000         # the full horizon
    python benchmarks/checkpoint_memory.py --backend reference --steps 50 --checkpoint-every 10
    python benchmarks/checkpoint_memory.py --steps 300 --checkpoint-every 0   # no checkpointing
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

GIB = 1024 ** 3


def cube_positions(n: int = 20, dx: float = 1 / 64, corner=(0.3, 0.4, 0.3)):
    """``[n^3, 3]`` lattice of spacing ``dx/2`` from ``corner`` (docs/benchmarks.md (scenes) falling cube)."""
    import torch

    k = torch.stack(torch.meshgrid(*[torch.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3).double()
    return torch.tensor(corner, dtype=torch.float64) + (k + 0.5) * dx / 2


def _status_bytes(field: str) -> int:
    """A ``kB`` field of ``/proc/self/status`` (VmRSS, VmHWM) in bytes, or 0 where unavailable."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError):
        pass
    return 0


def user_script(args: argparse.Namespace) -> dict:
    """Runs in the child: the rollout as a user writes it; returns times and memory."""
    import torch

    from torchmpm.simulator import Grid, Simulator

    if args.threads:
        torch.set_num_threads(args.threads)
    if args.backend == "reference":
        from torchmpm.reference import mpm_step as step_fn
    else:
        from torchmpm import mpm_step as step_fn
    dx = 1 / 64
    sim = Simulator(cube_positions(args.lattice, dx), grid=Grid(dx, 64), walls=Walls(bound=3, friction=0.0), dt=1e-4,
                    gravity=(0.0, -9.8, 0.0),
                    material="neo_hookean", E=1000.0, nu=0.3, density=1.0,
                    velocity=[0.0, -1.0, 0.0], step_fn=step_fn, dtype=getattr(torch, args.dtype),
                    device=args.device)
    sim.make_parameter("velocity")  # something to differentiate with respect to
    k = args.checkpoint_every or None
    cuda = args.device.startswith("cuda")
    # A 2-step rollout first, so that the lazy imports (torch.utils.checkpoint)
    # and first-call costs stay out of the time and of the pre-rollout baseline.
    sim.rollout(None, 2, checkpoint_every=1 if k else None).state.x.mean().backward()
    sim.raw_velocity.grad = None
    base_rss = _status_bytes("VmRSS")
    t0 = time.perf_counter()
    res = sim.rollout(sim.initial_state(1), args.steps, checkpoint_every=k)
    loss = res.state.x.mean()
    if cuda:
        torch.cuda.synchronize()
    t1 = time.perf_counter()
    loss.backward()
    if cuda:
        torch.cuda.synchronize()
    t2 = time.perf_counter()
    grad = sim.raw_velocity.grad
    return dict(n=sim.n_particles, threads=torch.get_num_threads(), fwd_s=t1 - t0, bwd_s=t2 - t1,
                loss=loss.item(), finite=bool(torch.isfinite(grad).all()), grad_max=float(grad.abs().max()),
                base_rss=base_rss, hwm=_status_bytes("VmHWM"), end_rss=_status_bytes("VmRSS"),
                state_bytes=sum(t.numel() * t.element_size() for t in res.state),
                cuda_peak=torch.cuda.max_memory_allocated() if cuda else 0,
                cuda_name=torch.cuda.get_device_name() if cuda else "")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=1000, help="rollout length (the issue's target: 10000)")
    p.add_argument("--checkpoint-every", type=int, default=100, help="segment length k; 0 disables checkpointing")
    p.add_argument("--backend", choices=("kernel", "reference"), default="kernel")
    p.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    p.add_argument("--device", default="cpu")
    p.add_argument("--lattice", type=int, default=20, help="particles per cube edge (20 -> cube3d-8k)")
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    p.add_argument("--budget-gib", type=float, default=1.0)
    p.add_argument("--repeats", type=int, default=1, help="fresh processes to run (the peak varies run to run)")
    p.add_argument("--checkout", default=os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                   help="the checkout whose torchmpm to import (default: this one)")
    p.add_argument("--_child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args._child:
        sys.path.insert(0, args.checkout)
        print(json.dumps(user_script(args)))
        return 0

    runs = []
    for _ in range(args.repeats):
        out = subprocess.run([sys.executable, os.path.abspath(__file__), "--_child"] + sys.argv[1:],
                             check=True, capture_output=True, text=True).stdout
        runs.append(json.loads(out.strip().splitlines()[-1]))
    k = args.checkpoint_every or None
    n_ckpt = (args.steps + k - 1) // k if k else 0
    r0 = runs[0]
    print(f"scene        : cube3d ({r0['n']} particles, grid 64^3, dt 1e-4), {args.dtype}, "
          f"backend={args.backend}, device={args.device}, checkout {args.checkout}")
    print(f"machine      : {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch threads "
          f"{r0['threads']}" + (f", {r0['cuda_name']}" if r0["cuda_name"] else ""))
    print(f"steps        : {args.steps}, checkpoint_every={k} ({n_ckpt} stored states of "
          f"{r0['state_bytes'] / 2**20:.2f} MiB each)")
    ok = True
    for i, r in enumerate(runs):
        total = r["fwd_s"] + r["bwd_s"]
        peak = max(r["hwm"] - r["base_rss"], r["cuda_peak"])
        ok = ok and r["finite"] and peak <= args.budget_gib * GIB
        print(f"run {i}        : forward {r['fwd_s']:.2f} s, backward (with recomputation) {r['bwd_s']:.2f} s, "
              f"{total / args.steps * 1e3:.2f} ms/step; peak resident {r['hwm'] / 2**20:.1f} MiB = "
              f"+{(r['hwm'] - r['base_rss']) / 2**20:.1f} MiB over the {r['base_rss'] / 2**20:.1f} MiB before the "
              f"rollout (after: {r['end_rss'] / 2**20:.1f} MiB)"
              + (f"; peak CUDA {r['cuda_peak'] / 2**20:.1f} MiB allocated" if r["cuda_name"] else ""))
        print(f"               loss {r['loss']:.6f}; grad wrt v0 finite: {r['finite']}, "
              f"|grad|max = {r['grad_max']:.3e}")
    print(f"fits in {args.budget_gib:g} GiB (every run): {'yes' if ok else 'NO'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
