"""Seconds per iteration of ``examples/walker2d.py``, and how much of it the step kernels take.

One iteration is the example's training loop body (``examples/_common.py``,
``train_forward``): ``zero_grad``, a rollout of ``--steps`` steps of the walker
(``torchmpm.tasks.walker_simulator()``, 2,976 particles, grid 128^2, float32)
under DiffTaichi's open-loop sinusoid controller, the loss (minus the mean x),
``backward`` and an SGD step (lr 0.1), from the example's seed 0.

Times are CPU seconds of the measuring process (``time.process_time``) on one
thread, which a shared machine's load disturbs far less than wall time. For
each iteration the script also replays the step kernels alone: every
``torchmpm::mpm_step_forward`` and ``torchmpm::mpm_step_backward`` call the
iteration made, recorded with their arguments by a ``TorchDispatchMode``, run
again without autograd or any Python around them. Where the rollout is the
fused open-loop node, its two calls (``torchmpm::open_loop_rollout`` and
``_backward``, C++ loops over the step and actuation-stress kernels) are what
is recorded and replayed, so there the kernels include the actuation stress.
``python = iteration - kernels`` is then everything else: the controller,
actuation-stress assembly (outside the fused node), argument checks, the rollout
loop and autograd's bookkeeping.

Each child also times one ``torchmpm.mpm_step`` call on a tiny scene (16
particles, grid 16^2, float32, so the kernels take little) with inputs that
need gradients: CPU microseconds per call for the forward and for forward
plus backward, against the kernels alone, medians over 5 x 200 calls: the
fixed host cost of a step outside a rollout.

``--profile`` adds one iteration under ``torch.profiler`` (this tree): the
kernels' self time (``torchmpm::mpm_step_forward`` / ``_backward``) as a share of
the profiled total, and the biggest other entries. The profiler's own
per-op cost inflates the many small operations, so this share is lower than
the replay's.

``--baseline DIR`` runs the same measurement on another checkout (e.g. a
``git worktree`` of an older commit with its extension built in place) in
child processes, alternating with this tree round by round so that a load
spike hits both alike, and checks that both give the same losses bitwise.

    python benchmarks/walker_iteration.py                              # 1,024 steps, this tree
    python benchmarks/walker_iteration.py --baseline /tmp/wt-base --iters 3 --rounds 3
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
REPO = os.path.dirname(HERE)


def kernel_calls(fn) -> List[tuple]:
    """Run ``fn()`` and return every step-kernel call it made, ``(op, args)``, to replay with :func:`replay`."""
    import torch
    from torch.utils._python_dispatch import TorchDispatchMode

    ops = torch.ops.torchmpm
    # The fused open-loop rollout's two ops loop over the step and actuation kernels in C++
    # (csrc/cpu/open_loop_cpu.cpp), where this mode does not see the calls: replayed whole.
    kernel_ops = [ops.mpm_step_forward.default, ops.mpm_step_backward.default]
    if hasattr(ops, "open_loop_rollout"):
        kernel_ops += [ops.open_loop_rollout.default, ops.open_loop_rollout_backward.default]

    class Record(TorchDispatchMode):
        def __init__(self) -> None:
            super().__init__()
            self.calls: List[tuple] = []

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            if func in kernel_ops:
                self.calls.append((func, tuple(a.detach() if isinstance(a, torch.Tensor) else a for a in args)))
            return func(*args, **(kwargs or {}))

    with Record() as rec:
        fn()
    return rec.calls


def replay(calls: List[tuple]) -> float:
    """CPU seconds of the recorded kernel calls alone (no autograd, no Python around them)."""
    import torch

    # Below the autograd key, as the rollout calls them: above it, even under
    # no_grad, each call would also run torch.library's Python autograd wrapper.
    with torch.no_grad(), torch._C._AutoDispatchBelowAutograd():
        c = time.process_time()
        for func, args in calls:
            func(*args)
        return time.process_time() - c


def measure(steps: int, iters: int, replay_kernels: bool) -> Dict[str, object]:
    """``iters`` training iterations from the seed-0 controller: CPU seconds and loss of each, kernel replays."""
    import torch

    import torchmpm
    from torchmpm.controllers import SinusoidController
    from torchmpm.tasks import walker_simulator

    torch.set_num_threads(1)
    torch.manual_seed(0)
    sim = walker_simulator()
    ctrl = SinusoidController(sim.n_actuators, dt=sim.dt, n_sin=4, omega=20.0, init_scale=0.01,
                              generator=torch.Generator().manual_seed(0))
    opt = torch.optim.SGD(ctrl.parameters(), lr=0.1)

    def iteration():
        opt.zero_grad()
        loss = -sim.rollout(None, steps, ctrl).state.x[0, :, 0].mean()
        loss.backward()
        return loss

    cpu, kernels, losses = [], [], []
    for _ in range(iters):
        # The calls this iteration will make (same parameters, deterministic kernels).
        calls = kernel_calls(iteration) if replay_kernels else []
        c = time.process_time()
        loss = iteration()
        opt.step()
        cpu.append(time.process_time() - c)
        losses.append(float(loss.detach()))
        if replay_kernels:
            kernels.append(replay(calls))
    return {"torchmpm": os.path.dirname(torchmpm.__file__), "cpu": cpu, "kernels": kernels, "losses": losses,
            "threads": torch.get_num_threads()}


def step_call_cost(calls: int = 200, repeats: int = 5) -> Dict[str, float]:
    """CPU microseconds per ``torchmpm.mpm_step`` call (tiny scene), forward and forward+backward, and the kernels'."""
    import torch

    import torchmpm

    gen = torch.Generator().manual_seed(0)
    N = 16
    x = (0.4 + 0.2 * torch.rand(1, N, 2, generator=gen)).requires_grad_()
    v, C = torch.zeros(1, N, 2), torch.zeros(1, N, 2, 2)
    F = torch.eye(2).expand(1, N, 2, 2).contiguous()
    S = (0.1 * torch.randn(1, N, 2, 2, generator=gen)).requires_grad_()
    ones = torch.ones(N)
    kw = dict(mass=ones, volume=ones, mu=10 * ones, lam=10 * ones, dx=1 / 16, dt=1e-4, grid_res=16,
              gravity=(0.0, -9.8), bound=2, friction=0.0, material="neo_hookean")

    def forward():
        return torchmpm.mpm_step(x, v, C, F, actuation=S, **kw)

    def forward_backward():
        forward()[0].sum().backward()

    recorded = kernel_calls(forward_backward)

    def per_call(fn) -> float:
        fn()
        runs = []
        for _ in range(repeats):
            c = time.process_time()
            for _ in range(calls):
                fn()
            runs.append((time.process_time() - c) / calls * 1e6)
        return statistics.median(runs)

    return {"forward_us": per_call(forward), "forward_backward_us": per_call(forward_backward),
            "kernels_us": per_call(lambda: replay(recorded))}


def profile(steps: int, top: int = 12) -> None:
    """One profiled iteration: the kernels' self time and the largest other self times."""
    import torch
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as torch_profile

    from torchmpm.controllers import SinusoidController
    from torchmpm.tasks import walker_simulator

    torch.set_num_threads(1)
    sim = walker_simulator()
    ctrl = SinusoidController(sim.n_actuators, dt=sim.dt, generator=torch.Generator().manual_seed(0))

    def iteration() -> None:
        ctrl.zero_grad()
        (-sim.rollout(None, steps, ctrl).state.x[0, :, 0].mean()).backward()

    iteration()
    with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
        iteration()
    events = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)
    total = sum(e.self_cpu_time_total for e in events)
    kernels = {"torchmpm::mpm_step_forward", "torchmpm::mpm_step_backward"}
    k = sum(e.self_cpu_time_total for e in events if e.key in kernels)
    print(f"profiled iteration ({steps} steps): {total / 1e6:.3f} s self CPU in all, kernels' self time "
          f"{k / 1e6:.3f} s ({100 * k / total:.0f}%)")
    for e in events[:top]:
        print(f"  {e.key[:58]:58s} {e.self_cpu_time_total / 1e3:9.1f} ms {100 * e.self_cpu_time_total / total:5.1f}% "
              f"{e.count:6d} calls")


def child(tree: str, steps: int, iters: int, replay: bool) -> Dict[str, object]:
    env = dict(os.environ, PYTHONPATH=tree + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, os.path.abspath(__file__), "--child", "--steps", str(steps), "--iters", str(iters)]
    out = subprocess.run(cmd + ([] if replay else ["--no-replay"]), env=env, cwd=tree, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=1024, help="steps per rollout (default 1024, the example's)")
    p.add_argument("--iters", type=int, default=3, help="training iterations per round (default 3)")
    p.add_argument("--rounds", type=int, default=2, help="rounds (default 2); each runs every tree once")
    p.add_argument("--baseline", default=None, help="another checkout to measure alongside, e.g. /tmp/wt-base")
    p.add_argument("--no-replay", action="store_true", help="skip the kernel replays")
    p.add_argument("--profile", action="store_true", help="also profile one iteration of this tree")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        print(json.dumps(dict(measure(args.steps, args.iters, not args.no_replay), step_call=step_call_cost())))
        return
    trees = {"this tree": REPO} if args.baseline is None else {"baseline": os.path.abspath(args.baseline),
                                                                "this tree": REPO}
    runs: Dict[str, List[dict]] = {name: [] for name in trees}
    for _ in range(args.rounds):
        for name, tree in trees.items():
            runs[name].append(child(tree, args.steps, args.iters, not args.no_replay))
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    print(f"walker, {args.steps} steps per iteration, {args.rounds} rounds x {args.iters} iterations, "
          f"1 thread, CPU seconds (load average {load:.1f} on {os.cpu_count()} CPUs at the end)")
    medians = {}
    for name, rs in runs.items():
        cpu = [c for r in rs for c in r["cpu"]]
        ker = [k for r in rs for k in r["kernels"]]
        losses = rs[0]["losses"]
        same = all(r["losses"] == losses for r in rs)
        medians[name] = statistics.median(cpu)
        line = f"  {name:9s} ({rs[0]['torchmpm']}): {medians[name]:.3f} s/iteration (median of {len(cpu)}, " \
               f"min {min(cpu):.3f})"
        if ker:
            k = statistics.median(ker)
            line += f"; kernels alone {k:.3f} s ({100 * k / medians[name]:.0f}%), python {medians[name] - k:.3f} s"
        print(line)
        print(f"            losses of iterations 0..{len(losses) - 1}: {[f'{x:.6f}' for x in losses]} "
              f"({'same in every round' if same else 'DIFFER between rounds'})")
        call = {k: statistics.median(r["step_call"][k] for r in rs) for k in rs[0]["step_call"]}
        print(f"            one mpm_step call (16 particles): forward {call['forward_us']:.0f} us, forward+backward "
              f"{call['forward_backward_us']:.0f} us, kernels alone {call['kernels_us']:.0f} us")
    if args.baseline is not None:
        same = runs["baseline"][0]["losses"] == runs["this tree"][0]["losses"]
        print(f"  this tree / baseline: {medians['this tree'] / medians['baseline']:.2f}; losses bitwise "
              f"{'equal' if same else 'DIFFERENT'}")
    if args.profile:
        profile(args.steps)


if __name__ == "__main__":
    main()
