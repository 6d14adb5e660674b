"""The CUDA backend against the CPU backend (the CPU one is the float64-gradchecked
reference). Skipped without a GPU or without the CUDA kernels compiled in.

Tolerances were calibrated with the CPU emulation of the CUDA kernels
(.ci/cuda_emu), which sum P2G in another order than the CPU: float64 states
agreed to ~7e-14 after 50 steps, float32 to ~4e-6 after 5, float64 gradients
of a 10-step loss to ~1e-14 (the GPU's fused multiply-adds add rounding of the
same order).
"""
import math
import os

import pytest
import torch

import torchmpm
from helpers import MATERIALS, random_inputs, relative_error, step_kwargs

pytestmark = pytest.mark.skipif(
    not (torch.cuda.is_available() and torchmpm.built_with_cuda()),
    reason="needs a CUDA device and torchmpm built with its CUDA kernels")

STATE = ("x", "v", "C", "F")
PARAMS = ("mass", "volume", "mu", "lam", "actuation")
R = 16
DX = 1.0 / R


def scene(dim: int, *, B: int = 2, N: int = 300, act: bool = False, seed: int = 0, lo: float = 0.2,
          hi: float = 0.7) -> dict:
    """float64 CPU particles of realistic size ((dx/2)^dim, rho ~ 1, E 300..1000) with random motion.

    lo = 0.2 puts stencils on the wall nodes (bound 3 of a 16-node grid).
    """
    g = torch.Generator().manual_seed(seed)

    def r(*s):
        return torch.rand(*s, generator=g, dtype=torch.float64)

    def n(*s):
        return torch.randn(*s, generator=g, dtype=torch.float64)

    V = (DX / 2) ** dim * (0.8 + 0.4 * r(B, N))
    E, nu = 300 + 700 * r(B, N), 0.3
    return dict(x=lo + (hi - lo) * r(B, N, dim), v=0.3 * n(B, N, dim), C=0.3 * n(B, N, dim, dim),
                F=torch.eye(dim, dtype=torch.float64) + 0.05 * n(B, N, dim, dim), mass=V * (0.8 + 0.4 * r(B, N)),
                volume=V, mu=E / (2 * (1 + nu)), lam=E * nu / ((1 + nu) * (1 - 2 * nu)),
                actuation=10 * n(B, N, dim, dim) if act else None)


def config(dim: int, material: str = "neo_hookean", friction: float = 0.5) -> dict:
    return dict(dx=DX, dt=5e-4, grid_res=R, gravity=(0.0, -9.8, 0.0)[:dim], bound=3, friction=friction,
                material=material)


def to(d: dict, device, dtype=torch.float64) -> dict:
    return {k: None if t is None else t.to(device=device, dtype=dtype) for k, t in d.items()}


def rollout(d: dict, kw: dict, steps: int) -> tuple:
    state = tuple(d[k] for k in STATE)
    params = {k: d[k] for k in PARAMS}
    for _ in range(steps):
        state = torchmpm.mpm_step(*state, **params, **kw)
    return state


def assert_close(got, want, tol, what=""):
    for name, a, b in zip(STATE, got, want):
        assert a.device.type == "cuda"
        assert torch.isfinite(a).all(), f"{what} {name}: non-finite"
        err = relative_error(a.cpu().to(b.dtype), b)
        assert err <= tol, f"{what} {name}: relative error {err:.3g} > {tol:g}"


@pytest.mark.parametrize("act", [False, True])
@pytest.mark.parametrize("material", MATERIALS)
@pytest.mark.parametrize("dim", [2, 3])
def test_forward_float64_matches_cpu_50_steps(dim, material, act):
    d = scene(dim, N=300 if dim == 2 else 400, act=act, seed=dim)
    kw = config(dim, material)
    want = rollout(d, kw, 50)
    got = rollout(to(d, "cuda"), kw, 50)
    assert_close(got, want, 1e-12, f"dim={dim} {material} act={act}")


@pytest.mark.parametrize("material", MATERIALS)
@pytest.mark.parametrize("dim", [2, 3])
def test_forward_float32_matches_cpu(dim, material):
    d = scene(dim, N=300 if dim == 2 else 400, act=True, seed=dim)
    kw = config(dim, material)
    # 5 steps: any two float32 implementations of this lively scene drift apart by
    # ~4e-6 in C after 5 steps (float32 CPU vs float64 too), ~9e-6 after 10.
    want = rollout(to(d, "cpu", torch.float32), kw, 5)
    got = rollout(to(d, "cuda", torch.float32), kw, 5)
    for a in got:
        assert a.dtype == torch.float32
    assert_close(got, want, 1e-5, f"float32 dim={dim} {material}")


def _loss_grads(d: dict, kw: dict, steps: int, weights: list) -> list:
    leaves = {k: t.detach().clone().requires_grad_() for k, t in d.items() if t is not None}
    out = rollout({k: leaves.get(k) for k in d}, kw, steps)
    loss = sum((o * w.to(o)).sum() for o, w in zip(out, weights))
    loss.backward()
    return [leaves[k].grad for k in STATE + PARAMS if k in leaves]


@pytest.mark.parametrize("act", [False, True])
@pytest.mark.parametrize("material", MATERIALS)
@pytest.mark.parametrize("dim", [2, 3])
def test_gradients_match_cpu(dim, material, act):
    d = scene(dim, N=200 if dim == 2 else 300, act=act, seed=10 + dim)
    kw = config(dim, material)
    g = torch.Generator().manual_seed(3)
    weights = [torch.randn(d[k].shape, generator=g, dtype=torch.float64) for k in STATE]
    want = _loss_grads(d, kw, 10, weights)
    got = _loss_grads(to(d, "cuda"), kw, 10, weights)
    names = [k for k in STATE + PARAMS if d[k] is not None]
    assert len(got) == len(want) == len(names)
    for name, a, b in zip(names, got, want):
        assert a is not None and a.device.type == "cuda", name
        err = relative_error(a.cpu(), b)
        assert err <= 1e-9, f"grad {name}: relative error {err:.3g}"


def _gradcheck(inp: dict, kw: dict) -> bool:
    names = [k for k in STATE + PARAMS if inp[k] is not None]
    leaves = [inp[k].detach().clone().requires_grad_() for k in names]

    def f(*ts):
        d = dict(inp)
        d.update(zip(names, ts))
        return torchmpm.mpm_step(*(d[k] for k in STATE), **{k: d[k] for k in PARAMS}, **kw)

    # nondet_tol stays 0: the CUDA kernels are deterministic (no atomics in P2G).
    return torch.autograd.gradcheck(f, leaves, eps=1e-6, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("friction", [0.0, 0.5, math.inf])
@pytest.mark.parametrize("material", MATERIALS)
@pytest.mark.parametrize("dim", [2, 3])
def test_gradcheck_cuda(dim, material, friction):
    # Positions in [0.15, 0.6] of an 8-node grid with bound 2: stencils reach the
    # low walls, whose projection branches (into / away from the wall) are taken.
    inp = random_inputs(dim, B=2, N=20 if dim == 2 else 12, device="cuda", lo=0.15, hi=0.6, seed=20 + dim)
    kw = step_kwargs(dim, grid=8, dt=1e-2, bound=2, friction=friction, material=material)
    assert _gradcheck(inp, kw)


def _bad_scene(dim):
    d = scene(dim, B=3, N=40, act=False, seed=1)
    d["x"][1, 7, 0] = 0.02  # floor(x/dx - 0.5) = -1
    d["x"][2, 3, dim - 1] = 0.99  # base + 2 > R - 1
    return d


@pytest.mark.parametrize("dim", [2, 3])
def test_out_of_grid_raises_like_cpu(dim):
    d = _bad_scene(dim)
    kw = config(dim)
    with pytest.raises(ValueError, match="stencil outside the grid") as cpu_err:
        rollout(d, kw, 1)
    with pytest.raises(ValueError, match="stencil outside the grid") as cuda_err:
        rollout(to(d, "cuda"), kw, 1)
    assert str(cuda_err.value).split("\n")[0] == str(cpu_err.value).split("\n")[0]
    assert "2 particle(s)" in str(cuda_err.value) and "particle 7 of batch 1" in str(cuda_err.value)
    # The stream is still usable afterwards.
    ok = scene(dim, B=1, N=10, seed=2)
    assert torch.isfinite(rollout(to(ok, "cuda"), kw, 1)[0]).all()


@pytest.mark.parametrize("dim", [2, 3])
def test_skip_grid_check_gives_nan(dim, monkeypatch):
    monkeypatch.setenv("TORCHMPM_CUDA_SKIP_GRID_CHECK", "1")
    d = _bad_scene(dim)
    x, v, C, F = rollout(to(d, "cuda"), config(dim), 1)
    bad = torch.zeros(3, 40, dtype=torch.bool)
    bad[1, 7] = bad[2, 3] = True
    for t in (x, v, C, F):
        t = t.cpu().reshape(3, 40, -1)
        assert torch.isnan(t[bad]).all()
        assert torch.isfinite(t[~bad]).all()


@pytest.mark.parametrize("B", [1, 3])
@pytest.mark.parametrize("dim", [2, 3])
def test_batch_sizes(dim, B):
    d = scene(dim, B=B, N=150, act=True, seed=B)
    kw = config(dim, "fixed_corotated", friction=math.inf)
    assert_close(rollout(to(d, "cuda"), kw, 5), rollout(d, kw, 5), 1e-12, f"B={B}")
    g = torch.Generator().manual_seed(4)
    weights = [torch.randn(d[k].shape, generator=g, dtype=torch.float64) for k in STATE]
    for a, b in zip(_loss_grads(to(d, "cuda"), kw, 3, weights), _loss_grads(d, kw, 3, weights)):
        assert relative_error(a.cpu(), b) <= 1e-9


@pytest.mark.parametrize("dim", [2, 3])
def test_empty(dim):
    d = to(scene(dim, B=2, N=0, act=True), "cuda")
    leaves = {k: t.clone().requires_grad_() for k, t in d.items()}
    out = rollout(leaves, config(dim), 2)
    for o, k in zip(out, STATE):
        assert o.shape == d[k].shape and o.device.type == "cuda"
    sum(o.sum() for o in out).backward()
    assert leaves["x"].grad is not None and leaves["x"].grad.shape == d["x"].shape


def test_broadcast_params_float32_cube():
    # Scalar and [N] parameters broadcast as on the CPU; a falling cube in float32.
    dim, n = 3, 10
    k = torch.stack(torch.meshgrid(*[torch.arange(n, dtype=torch.float64)] * dim, indexing="ij"), -1)
    x = (torch.tensor([0.3, 0.4, 0.3], dtype=torch.float64) + (k.reshape(-1, dim) + 0.5) * DX / 2)[None]
    N = x.shape[1]
    state = dict(x=x, v=torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64).expand(1, N, 3).clone(),
                 C=torch.zeros(1, N, 3, 3, dtype=torch.float64),
                 F=torch.eye(3, dtype=torch.float64).expand(1, N, 3, 3).clone())
    Vp = (DX / 2) ** 3
    kw = dict(dx=DX, dt=1e-4, grid_res=R, gravity=(0.0, -9.8, 0.0), bound=3, friction=0.0, material="neo_hookean")
    outs = []
    for dev in ("cpu", "cuda"):
        s = [state[k].to(dev, torch.float32) for k in STATE]
        for _ in range(20):
            s = torchmpm.mpm_step(*s, mass=Vp, volume=torch.full((N,), Vp, dtype=torch.float32, device=dev),
                                  mu=384.6, lam=576.9, **kw)
        outs.append(s)
    for a, b in zip(outs[1], outs[0]):
        assert (a.cpu() - b).abs().max() <= 1e-5 * max(1.0, float(b.abs().max()))


def test_cuda_graph_capture():
    """A 10-step no-grad rollout captured into a CUDA graph replays the eager result.

    Capture works because the out-of-grid check (the step's only host sync) is
    skipped while the stream is capturing.
    """
    dim = 3
    d = to(scene(dim, B=1, N=300, act=False, seed=7), "cuda", torch.float32)
    kw = config(dim)
    params = {k: d[k] for k in PARAMS}  # [B, N]: the CFL check stays cached, no sync

    def run(x, v, C, F):
        for _ in range(10):
            x, v, C, F = torchmpm.mpm_step(x, v, C, F, **params, **kw)
        return x, v, C, F

    static_in = [d[k].clone() for k in STATE]
    with torch.no_grad():
        eager = run(*static_in)
        side = torch.cuda.Stream()
        side.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(side):
            run(*static_in)
        torch.cuda.current_stream().wait_stream(side)
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            static_out = run(*static_in)
        graph.replay()
        torch.cuda.synchronize()
    for a, b in zip(static_out, eager):
        assert (a - b).abs().max() <= 1e-5 * max(1.0, float(b.abs().max()))


def test_skip_flag_values(monkeypatch):
    # "0" and "" keep the check on.
    d = to(_bad_scene(2), "cuda")
    for value in ("0", ""):
        monkeypatch.setenv("TORCHMPM_CUDA_SKIP_GRID_CHECK", value)
        with pytest.raises(ValueError, match="stencil outside the grid"):
            rollout(d, config(2), 1)
    monkeypatch.delenv("TORCHMPM_CUDA_SKIP_GRID_CHECK")
    assert "TORCHMPM_CUDA_SKIP_GRID_CHECK" not in os.environ


@pytest.mark.parametrize("dim", [2, 3])
def test_bitwise_deterministic(dim):
    """Same inputs, same bits: forward and backward (P2G gathers in a fixed order, no atomics)."""
    d = to(scene(dim, B=2, N=2000, act=True, seed=9, lo=0.2, hi=0.8), "cuda", torch.float32)
    kw = config(dim, "fixed_corotated")
    g = torch.Generator().manual_seed(5)
    weights = [torch.randn(d[k].shape, generator=g, dtype=torch.float64) for k in STATE]
    runs = []
    for _ in range(3):
        with torch.no_grad():
            out = rollout(d, kw, 3)
        runs.append(list(out) + _loss_grads(d, kw, 3, weights))
    for r in runs[1:]:
        for a, b in zip(runs[0], r):
            assert torch.equal(a, b)
