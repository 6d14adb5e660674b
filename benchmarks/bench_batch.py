"""Batched rollouts: what B environments in one call cost per environment, against B = 1.

The scene is the walker at the README's size (``torchmpm.tasks.walker_simulator()``:
2,976 particles, grid 128^2, float32) under DiffTaichi's open-loop sinusoid
controller. For each B (default 1, 2, 4, ..., 64) and each thread setting
(default: 1 thread, then torch's default), the median over ``--repeats`` of

- forward: ``sim.rollout`` of ``--steps`` steps without gradients,
- forward+backward: the same rollout recorded, then ``loss.backward()``,

as ms per step, ms per step per environment, and that per-environment cost
relative to B = 1 (the issue's target: at most 0.5 at B = 16 on the CPU).
Repeats go round-robin over B and the thread settings, so a load spike on the
shared machine hits every configuration alike.

``--load K`` runs the table beside K background training processes (those of
``bench_load.py``, part 1's: each trains a cube3d-8k rollout with torch's default
threads), started before and stopped after it: what a user gets who runs a few
training runs side by side.

Before and after the table it measures what the machine's cores give: the
walker's B = 1 forward rollout on one thread in one process alone, then in two
processes side by side; their summed throughput over the one alone is the most
that two threads can give (2.0 on two free cores; a shared VM's second vCPU can
give much less), so B = 16 at two threads cannot cost much less per environment
than 1 / that of B = 1.

``--breakdown`` also splits one step into where its time goes, at B = 1 and
B = 16: the whole forward ``Simulator.rollout`` step, the public
``torchmpm.mpm_step`` (validation + op), the registered op
``torch.ops.torchmpm.mpm_step_forward`` alone (the kernel), the kernel on a
grid cut to the rows the walker uses (128 x 40 instead of 128 x 128: the same
particles, 31% of the nodes), which shows how much of the kernel's time
scales with the grid rather than with the particles, and one
``mpm_step`` forward+backward on both grids.

    python benchmarks/bench_batch.py                       # the table, 1 thread and the default
    python benchmarks/bench_batch.py --breakdown --markdown
    python benchmarks/bench_batch.py --batches 1,16 --load 2 --markdown   # beside two trainers
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from typing import Callable, Dict, List, Sequence

import torch

import torchmpm
from torchmpm.controllers import SinusoidController
from torchmpm.simulator import Simulator
from torchmpm.tasks import walker_simulator


def walker_and_controller():
    """The benchmark's scene and its open-loop sinusoid controller (fixed seed)."""
    sim = walker_simulator()
    ctrl = SinusoidController(sim.n_actuators, dt=sim.dt, n_sin=4, omega=20.0, init_scale=0.01,
                              generator=torch.Generator().manual_seed(0))
    return sim, ctrl


def batch_state(sim: Simulator, B: int):
    """``B`` different rest states: each element gets its own small initial velocity."""
    gen = torch.Generator().manual_seed(B)
    v = 0.05 * torch.randn(B, 1, sim.dim, generator=gen, dtype=torch.float32).expand(B, sim.n_particles, sim.dim)
    return sim.initial_state(B, velocity=v)


def time_rollouts(sim: Simulator, ctrl, batches: Sequence[int], threads: Sequence[int], steps: int,
                  repeats: int) -> Dict[int, Dict[int, dict]]:
    """Median seconds of a forward and a forward+backward rollout per thread count and B.

    Each repeat runs every (thread count, B) once, round-robin, so that the shared
    machine's speed changes (2-3x over minutes here) hit every configuration alike.
    """
    keys = [(n, B) for n in threads for B in batches]
    fwd: Dict[tuple, List[float]] = {k: [] for k in keys}
    both: Dict[tuple, List[float]] = {k: [] for k in keys}
    states = {B: batch_state(sim, B) for B in batches}
    for r in range(repeats + 1):  # round 0 warms up (workspaces, allocator, the adaptive thread choice)
        for n, B in keys:
            torch.set_num_threads(n)
            t0 = time.perf_counter()
            with torch.no_grad():
                sim.rollout(states[B], steps, ctrl)
            t1 = time.perf_counter()
            ctrl.zero_grad()
            loss = -sim.rollout(states[B], steps, ctrl).state.x[..., 0].mean()
            loss.backward()
            t2 = time.perf_counter()
            if r:
                fwd[(n, B)].append(t1 - t0)
                both[(n, B)].append(t2 - t1)
    return {n: {B: {"forward_s": statistics.median(fwd[(n, B)]),
                    "forward_backward_s": statistics.median(both[(n, B)]),
                    "forward_all": fwd[(n, B)], "forward_backward_all": both[(n, B)]} for B in batches}
            for n in threads}


def _median_call(fn: Callable[[], object], calls: int, repeats: int) -> float:
    fn()
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(calls):
            fn()
        runs.append((time.perf_counter() - t) / calls)
    return statistics.median(runs)


def breakdown(sim: Simulator, ctrl, B: int, calls: int, repeats: int) -> Dict[str, float]:
    """Seconds of one forward step at batch ``B``: rollout step, public step, raw op, raw op on a cut grid."""
    state = batch_state(sim, B)
    with torch.no_grad():
        a = ctrl(0, state.x.new_zeros(B, 0))
        act = sim.actuation_stress(a).contiguous()
        p = {k: v.unsqueeze(0).expand(B, -1).contiguous() for k, v in sim.step_kwargs().items()}
        sk = sim.scene_kwargs()
        x, v, C, F = (t.contiguous() for t in state)
        op = torch.ops.torchmpm.mpm_step_forward
        mat = torchmpm.ops.validate.normalize_step(x, v, C, F, p["mass"], p["volume"], p["mu"], p["lam"], act,
                                                   **sk)[0].material_id  # what mpm_step hands the op

        def raw(res):
            return lambda: op(x, v, C, F, p["mass"], p["volume"], p["mu"], p["lam"], act, sk["dx"], sk["dt"],
                              list(res), list(sk["gravity"]), sk["bound"], sk["friction"], mat)

        # The walker's particles stay below y = 0.3: 40 rows cover their stencils and the top wall.
        cut = (sim.grid_res[0], 40)
        out = {
            "rollout_step_s": _median_call(lambda: sim.rollout(state, calls, ctrl), 1, repeats) / calls,
            "mpm_step_s": _median_call(lambda: torchmpm.mpm_step(x, v, C, F, **p, actuation=act, **sk), calls,
                                       repeats),
            "op_s": _median_call(raw(sim.grid_res), calls, repeats),
            "op_cut_grid_s": _median_call(raw(cut), calls, repeats),
        }
    xg = x.clone().requires_grad_()

    def step_and_backward(res):
        kw = dict(sk, grid_res=res)
        return lambda: torch.autograd.grad(torchmpm.mpm_step(xg, v, C, F, **p, actuation=act, **kw)[0].sum(), xg)

    out["mpm_step_fwd_bwd_s"] = _median_call(step_and_backward(sim.grid_res), calls, repeats)
    out["mpm_step_fwd_bwd_cut_grid_s"] = _median_call(step_and_backward(cut), calls, repeats)
    return out


def run(args) -> dict:
    batches = [int(b) for b in args.batches.split(",")]
    threads = [int(t) for t in args.threads.split(",")]
    default_threads = torch.get_num_threads()
    sim, ctrl = walker_and_controller()
    result = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
              "torch": torch.__version__, "steps": args.steps, "repeats": args.repeats,
              "n_particles": sim.n_particles, "grid_res": list(sim.grid_res),
              "load_average_start": os.getloadavg()[0], "tables": {}, "breakdown": {},
              "actuation": args.actuation, "rollout": args.rollout}
    counts = [th or default_threads for th in threads]
    result["cores_before"] = core_throughput()
    torch.set_num_threads(default_threads)
    result["tables"] = time_rollouts(sim, ctrl, batches, counts, args.steps, args.repeats)
    result["cores_after"] = core_throughput()
    print("tables done", file=sys.stderr, flush=True)
    for n in counts:
        torch.set_num_threads(n)
        if args.breakdown:
            result["breakdown"][n] = {B: breakdown(sim, ctrl, B, args.steps, args.repeats) for B in (1, 16, 64)
                                      if B in batches}
        if args.json:  # after each thread setting, so a long run leaves what it measured
            with open(args.json, "w") as f:
                json.dump(result, f, indent=1)
    result["load_average_end"] = os.getloadavg()[0]
    return result


def one_core_rate(seconds: float) -> float:
    """Forward B = 1 walker rollouts (32 steps, one thread) per second, for ``seconds``."""
    torch.set_num_threads(1)
    sim, ctrl = walker_and_controller()
    state = batch_state(sim, 1)
    with torch.no_grad():
        sim.rollout(state, 32, ctrl)
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            sim.rollout(state, 32, ctrl)
            n += 1
    return n / (time.perf_counter() - t0)


def core_throughput(seconds: float = 4.0) -> dict:
    """One single-thread process alone, then two side by side: their rates and the pair's sum over one."""
    def start():
        return subprocess.Popen([sys.executable, os.path.abspath(__file__), "--_one_core", str(seconds)],
                                stdout=subprocess.PIPE, text=True)

    def rate(proc) -> float:
        out, _ = proc.communicate()
        return float(out.strip().splitlines()[-1])

    alone = rate(start())
    pair = [start(), start()]
    rates = [rate(p) for p in pair]
    return {"alone_per_s": alone, "pair_per_s": rates, "pair_over_alone": sum(rates) / alone}


def fixed_and_per_env(t: Dict[int, float]):
    """Least-squares ``t(B) = a + b B``: ``(a, b)``, the per-call fixed cost and the cost per environment.

    At B = 16 the per-environment cost relative to B = 1 is ``(a / 16 + b) / (a + b)``,
    at most 0.5 only when ``a >= 0.53 (a + b)``.
    """
    Bs = torch.tensor(sorted(t), dtype=torch.float64)
    ts = torch.tensor([t[int(B)] for B in Bs], dtype=torch.float64)
    A = torch.stack((torch.ones_like(Bs), Bs), 1)
    a, b = torch.linalg.lstsq(A, ts.unsqueeze(1)).solution.flatten().tolist()
    return a, b


def markdown(res: dict) -> str:
    steps = res["steps"]
    lines = [f"{res['machine']}, torch {res['torch']}, walker {res['n_particles']} particles, grid "
             f"{'x'.join(map(str, res['grid_res']))}, float32, {steps} steps, median of {res['repeats']}, "
             f"actuation stress: {res.get('actuation', 'op')}, rollout: {res.get('rollout', 'loop')}; "
             f"{res.get('background_trainers', 0)} background trainers; "
             f"load average {res['load_average_start']:.1f} -> {res['load_average_end']:.1f}", ""]
    cores = [res[k] for k in ("cores_before", "cores_after") if k in res]
    if cores:
        lines += ["- the cores: two single-thread processes side by side ran "
                  + " and ".join(f"{c['pair_over_alone']:.2f}x" for c in cores)
                  + " the rollouts of one alone (before and after the table; 2.00 = two free cores), so with "
                  "two threads B = 16 per environment cannot go much below "
                  + " / ".join(f"{1 / c['pair_over_alone']:.2f}" for c in cores) + " of B = 1", ""]
    for n, table in res["tables"].items():
        one = table[min(table)]
        f1, b1 = one["forward_s"], one["forward_backward_s"]
        lines += [f"threads {n}:", "",
                  "| B | forward ms/step | per env | per env / B=1 | fwd+bwd ms/step | per env | per env / B=1 |",
                  "|---|---|---|---|---|---|---|"]
        for B, r in table.items():
            f, b = r["forward_s"], r["forward_backward_s"]
            lines.append(f"| {B} | {f / steps * 1e3:.3f} | {f / steps / B * 1e3:.3f} | {f / B / f1:.2f} | "
                         f"{b / steps * 1e3:.3f} | {b / steps / B * 1e3:.3f} | {b / B / b1:.2f} |")
        lines.append("")
        for key, what in (("forward_s", "forward"), ("forward_backward_s", "forward+backward")):
            a, slope = fixed_and_per_env({B: r[key] / steps for B, r in table.items()})
            lines.append(f"- {what}: least-squares fit t(B) = {a * 1e3:.3f} + {slope * 1e3:.3f} B ms per step: "
                         f"the fixed part is {a / (a + slope):.0%} of B = 1 (B = 16 at 0.5x needs at least 53%)")
        lines.append("")
    for n, per_b in res["breakdown"].items():
        lines += [f"one step, threads {n} (ms; per env in brackets):", "",
                  "| B | rollout step (forward) | torchmpm.mpm_step | op (kernel) | op, grid 128x40 "
                  "| mpm_step fwd+bwd | mpm_step fwd+bwd, grid 128x40 |",
                  "|---|---|---|---|---|---|---|"]
        for B, r in per_b.items():
            cells = [f"{r[k] * 1e3:.3f} ({r[k] / B * 1e3:.3f})"
                     for k in ("rollout_step_s", "mpm_step_s", "op_s", "op_cut_grid_s", "mpm_step_fwd_bwd_s",
                               "mpm_step_fwd_bwd_cut_grid_s")]
            lines.append(f"| {B} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("--batches", default="1,2,4,8,16,32,64", help="batch sizes (default 1,2,4,8,16,32,64)")
    p.add_argument("--threads", default="1,0", help="thread counts, 0 = torch's default (default 1,0)")
    p.add_argument("--steps", type=int, default=32, help="steps per rollout (default 32)")
    p.add_argument("--repeats", type=int, default=5, help="timed repeats per B, median reported (default 5)")
    p.add_argument("--breakdown", action="store_true", help="also split one forward step (B = 1 and 16)")
    p.add_argument("--markdown", action="store_true", help="print markdown tables (default: JSON)")
    p.add_argument("--_one_core", type=float, default=None, help=argparse.SUPPRESS)
    p.add_argument("--load", type=int, default=0,
                   help="background training processes beside the table (bench_load.py's; default 0)")
    p.add_argument("--json", default=None, help="also write the full result (every repeat) to this file")
    p.add_argument("--actuation", choices=("op", "aten"), default="op",
                   help="how the rollout forms the actuation stress: the compiled op (default, what users get) or "
                        "the ATen reference torchmpm.reference.actuation.actuation_stress (the path before the op, "
                        "for an A/B with the same kernels; implies --rollout loop)")
    p.add_argument("--rollout", choices=("fused", "loop"), default="fused",
                   help="fused (default, what users get): Simulator.rollout runs the open-loop rollout as one "
                        "autograd node (torchmpm/simulator/open_loop.py); loop: step by step, one autograd node "
                        "per step (the path before it, same kernels)")
    args = p.parse_args(argv)
    if args._one_core is not None:  # a child of core_throughput
        print(one_core_rate(args._one_core))
        return
    if args.actuation == "aten":
        torchmpm.ops.actuation_op.actuation_stress = torchmpm.reference.actuation.actuation_stress
        args.rollout = "loop"  # the fused rollout calls the op itself
    if args.rollout == "loop":
        import torchmpm.simulator.simulator as simulator_module  # noqa: PLC0415

        simulator_module.fused_rollout = lambda *a, **k: None
    if 1 not in [int(b) for b in args.batches.split(",")]:
        sys.exit("--batches must include 1 (the reference for the per-environment ratio)")
    from bench_load import background_trainers  # noqa: PLC0415 (beside this script)

    with background_trainers(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), args.load, 3600.0):
        res = run(args)
    res["background_trainers"] = args.load
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)
    print(markdown(res) if args.markdown else json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
