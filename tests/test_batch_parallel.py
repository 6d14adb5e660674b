"""The CPU step run element by element (csrc/cpu/batch_parallel.h) gives bitwise the results
and gradients of the same step run pass by pass in parallel and on the calling thread:
forward, every input's gradient, broadcast [N] parameters, and colliders shared by the batch
([1, K], whose gradient sums over the elements) or one set per element ([B, K])."""
from __future__ import annotations

import multiprocessing
from typing import Callable, List

import pytest
import torch

import torchmpm
from collider_cases import make, pose
from helpers import random_inputs, step_kwargs

STATE = ("x", "v", "C", "F")
PARAMS = ("mass", "volume", "mu", "lam")


def _sphere_and_floor(dim: int, p: dict) -> list:
    return [make("sphere", dim, 0.5, p), make("half_space", dim, float("inf"),
                                               {k: v for k, v in p.items() if k != "rotation"})]


def _colliders(kind: str, dim: int, B: int, dtype) -> Callable[[], tuple]:
    """A builder of (colliders, pose leaves): none, one set shared by the batch, or one per element."""
    def build():
        if kind == "none":
            return None, []
        batch = B if kind == "per_element" else 0
        p = {k: v.to(dtype).requires_grad_() for k, v in pose(dim, True, batch=batch).items()}
        return _sphere_and_floor(dim, p), list(p.values())
    return build


def _step_and_grads(inp: dict, kw: dict, colliders_of) -> List[torch.Tensor]:
    """Two steps; the outputs, then the gradients of a random loss w.r.t. every input and pose leaf."""
    leaves = {k: inp[k].clone().requires_grad_() for k in STATE + PARAMS + ("actuation",)}
    cs, pose_leaves = colliders_of()
    state = tuple(leaves[k] for k in STATE)
    for _ in range(2):
        state = torchmpm.mpm_step(*state, **{k: leaves[k] for k in PARAMS}, actuation=leaves["actuation"],
                                  colliders=cs, **kw)
    g = torch.Generator().manual_seed(1)
    loss = sum((s * torch.randn(s.shape, generator=g, dtype=s.dtype)).sum() for s in state)
    wrt = list(leaves.values()) + pose_leaves
    return [s.detach() for s in state] + list(torch.autograd.grad(loss, wrt))


def _by_element_steps() -> int:
    return sum(r["by_element_steps"] for r in torchmpm.cpu_thread_stats())


def _run(fn, policy: str, threads: int):
    """fn() under a thread policy and count; also the steps that ran element by element."""
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(threads)
        torchmpm.set_cpu_thread_policy(policy)  # also clears the stats
        out = fn()
        return out, _by_element_steps()
    finally:
        torch.set_num_threads(before)
        torchmpm.set_cpu_thread_policy("adaptive")


@pytest.mark.parametrize("colliders", ["none", "shared", "per_element"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("dim,B,N", [(2, 3, 1500), (3, 5, 900)])
def test_element_by_element_equals_pass_parallel_and_serial(dim, B, N, dtype, colliders):
    # B * N >= 4096 particles: large enough for the parallel modes; B not a multiple of 2.
    inp = random_inputs(dim, B=B, N=N, dtype=dtype, lo=0.25, hi=0.65, seed=3)
    kw = step_kwargs(dim, grid=16, dt=2e-4, bound=2, friction=0.5)
    fn = lambda: _step_and_grads(inp, kw, _colliders(colliders, dim, B, dtype))  # noqa: E731
    by_element, n_elem = _run(fn, "parallel", 2)  # 2 threads <= B: element by element
    pass_parallel, n_pass = _run(fn, "parallel", B + 1)  # more threads than elements: pass by pass
    serial, n_serial = _run(fn, "serial", 2)
    assert n_elem == 4 and n_pass == 0 and n_serial == 0  # 2 forward + 2 backward steps
    if colliders != "none":
        assert float(by_element[-1].abs().max()) > 0  # the colliders are touched
    for a, b, c in zip(by_element, pass_parallel, serial):
        assert torch.equal(a, b) and torch.equal(a, c)


def test_element_by_element_gives_each_element_its_own_step():
    B, N, dim = 4, 1200, 3
    inp = random_inputs(dim, B=B, N=N, lo=0.25, hi=0.65, seed=5)
    kw = step_kwargs(dim, grid=16, dt=2e-4)
    poses = pose(dim, True, batch=B)
    params = {k: inp[k] for k in PARAMS}

    def step(b: slice, p: dict):
        return torchmpm.mpm_step(*(inp[k][b] for k in STATE), **params, actuation=inp["actuation"][b],
                                 colliders=_sphere_and_floor(dim, p), **kw)

    batch, n = _run(lambda: step(slice(None), poses), "parallel", 2)
    assert n == 1
    for b in range(B):
        one = step(slice(b, b + 1), {k: v[b] for k, v in poses.items()})
        for got, want in zip(batch, one):
            assert torch.equal(got[b:b + 1], want)


def _op_args(inp: dict, kw: dict) -> list:
    B, N, dim = inp["x"].shape
    per = [inp[k].expand(B, N).contiguous() for k in PARAMS]
    return [inp[k] for k in STATE] + per + [inp["actuation"], kw["dx"], kw["dt"], [kw["grid_res"]] * dim,
                                            list(kw["gravity"]), kw["bound"], kw["friction"], 0, None, None]


def test_element_by_element_reports_out_of_grid_like_the_whole_batch():
    inp = random_inputs(2, B=3, N=1500, lo=0.25, hi=0.65, seed=6)
    inp["x"][2, 7] = 2.0
    inp["x"][1, 9] = -1.0
    inp["x"][1, 11] = 3.0
    args = _op_args(inp, step_kwargs(2, grid=16, dt=2e-4))

    def message():
        with pytest.raises(ValueError, match="stencil outside") as e:
            torch.ops.torchmpm.mpm_step_forward(*args)
        return str(e.value)

    # The op's own check (the public step checks positions in Python first).
    by_element, _ = _run(message, "parallel", 2)
    serial, _ = _run(message, "serial", 2)
    assert by_element == serial
    assert "3 particle(s)" in serial and "particle 9 of batch 1" in serial


def _forward_in_child(queue, inp: dict, kw: dict) -> None:
    torch.set_num_threads(2)
    torchmpm.set_cpu_thread_policy("parallel")
    out = torchmpm.mpm_step(*(inp[k] for k in STATE), **{k: inp[k] for k in PARAMS}, actuation=inp["actuation"],
                            **kw)
    queue.put((out[0].numpy().tobytes(), _by_element_steps()))  # plain bytes: no tensor sharing


def test_element_by_element_works_in_a_forked_child():
    # The helper threads do not survive fork(); the child must start its own.
    inp = random_inputs(2, B=3, N=1500, lo=0.25, hi=0.65, seed=7)
    kw = step_kwargs(2, grid=16, dt=2e-4)
    step = lambda: torchmpm.mpm_step(*(inp[k] for k in STATE), **{k: inp[k] for k in PARAMS},  # noqa: E731
                                     actuation=inp["actuation"], **kw)[0]
    want, n = _run(step, "parallel", 2)  # the parent's helpers exist before the fork
    assert n == 1
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_forward_in_child, args=(queue, inp, kw))
    child.start()
    got, n_child = queue.get(timeout=120)
    child.join(timeout=60)
    assert child.exitcode == 0 and n_child == 1
    assert got == want.numpy().tobytes()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("dim,B,N", [(2, 3, 1500), (3, 5, 900)])
def test_element_by_element_with_materials_per_particle(dim, B, N, dtype):
    # Every model mixed per particle ([B, N] ids), per-particle plastic parameters and snow's Jp:
    # outputs (Jp included) and the gradients of all of them, bitwise across the three modes.
    inp = random_inputs(dim, B=B, N=N, dtype=dtype, lo=0.25, hi=0.65, seed=8)
    kw = {k: v for k, v in step_kwargs(dim, grid=16, dt=2e-4, bound=2, friction=0.5).items() if k != "material"}
    g = torch.Generator().manual_seed(9)
    ids = torch.randint(0, len(torchmpm.materials.MATERIALS), (B, N), generator=g)
    plastic0 = {"yield_stress": 0.05 + torch.rand(B, N, generator=g, dtype=dtype),
                "friction_angle": 20.0 + 20.0 * torch.rand(B, N, generator=g, dtype=dtype)}
    Jp0 = 0.9 + 0.2 * torch.rand(B, N, generator=g, dtype=dtype)

    def fn():
        leaves = {k: inp[k].clone().requires_grad_() for k in STATE + PARAMS}
        plastic = {k: v.clone().requires_grad_() for k, v in plastic0.items()}
        Jp = Jp0.clone().requires_grad_()
        out = torchmpm.mpm_step(*(leaves[k] for k in STATE), **{k: leaves[k] for k in PARAMS},
                                actuation=inp["actuation"], material=ids, Jp=Jp, **plastic, **kw)
        out = torchmpm.mpm_step(*out[:4], **{k: leaves[k] for k in PARAMS}, actuation=inp["actuation"],
                                material=ids, Jp=out[4], **plastic, **kw)
        r = torch.Generator().manual_seed(1)
        loss = sum((s * torch.randn(s.shape, generator=r, dtype=s.dtype)).sum() for s in out)
        wrt = list(leaves.values()) + list(plastic.values()) + [Jp]
        return [s.detach() for s in out] + list(torch.autograd.grad(loss, wrt))

    by_element, n_elem = _run(fn, "parallel", 2)
    pass_parallel, n_pass = _run(fn, "parallel", B + 1)
    serial, n_serial = _run(fn, "serial", 2)
    assert n_elem == 4 and n_pass == 0 and n_serial == 0
    assert not torch.equal(by_element[4], Jp0)  # snow's Jp changed
    for a, b, c in zip(by_element, pass_parallel, serial):
        assert torch.equal(a, b) and torch.equal(a, c)


def test_adaptive_choice_times_every_step_with_a_parallel_pass():
    """A 2D step of 3,000 particles: its backward has a pass that splits over threads (from 2,048
    particles), so the adaptive choice times it (and may keep it on the calling thread); its
    forward has none (from 4,096), so there is nothing to choose."""
    inp = random_inputs(2, B=1, N=3000, dtype=torch.float32, lo=0.25, hi=0.65, seed=7)
    kw = step_kwargs(2, grid=32, dt=2e-4)
    fn = lambda: [_step_and_grads(inp, kw, _colliders("none", 2, 1, torch.float32)) for _ in range(3)]  # noqa: E731
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        torchmpm.set_cpu_thread_policy("adaptive")
        fn()
        stats = {r["pass"]: r for r in torchmpm.cpu_thread_stats() if r["dim"] == 2}
    finally:
        torch.set_num_threads(before)
        torchmpm.set_cpu_thread_policy("adaptive")
    timed = lambda r: r["parallel_steps"] + r["serial_steps"]  # noqa: E731
    assert "forward" not in stats or timed(stats["forward"]) == 0
    assert timed(stats["backward"]) == 6 - 1  # 3 x 2 backward steps, the first one not counted
