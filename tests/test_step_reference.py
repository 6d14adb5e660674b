"""The kernels agree with the pure-PyTorch reference, forward and backward."""
import pytest
import torch

import torchmpm
from helpers import MATERIALS, devices, random_inputs, relative_error, rollout, step_kwargs

STEPS = 50


def _scene(dim, dtype, device, actuation, material):
    # A deforming block that hits the floor within 50 steps: stress, contact and
    # non-uniform grid velocities all matter.
    inp = random_inputs(dim, B=2, N=60 if dim == 2 else 40, dtype=dtype, device=device, lo=0.25, hi=0.5,
                        speed=0.3, actuation=actuation, seed=dim, deform=0.05)
    inp["C"] = inp["C"] * 0.1
    if inp["actuation"] is not None:
        inp["actuation"] = inp["actuation"] * 0.5
    kw = step_kwargs(dim, grid=16, dt=2e-3, bound=3, friction=0.3, material=material)
    params = {k: inp[k] for k in ("mass", "volume", "mu", "lam", "actuation")}
    state = tuple(inp[k] for k in ("x", "v", "C", "F"))
    return state, params, kw


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("material", MATERIALS)
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("actuation", [False, True])
def test_forward_matches_reference(device, dtype, material, dim, actuation):
    state, params, kw = _scene(dim, dtype, device, actuation, material)
    with torch.no_grad():
        ours = rollout(torchmpm.mpm_step, state, params, kw, STEPS)
        ref = rollout(torchmpm.reference.mpm_step, state, params, kw, STEPS)
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    for name, a, b in zip("xvCF", ours, ref):
        assert relative_error(a, b) < tol, name
    # the scene really moved and deformed
    assert relative_error(ours[0], state[0]) > 1e-3
    assert (ours[3] - state[3]).abs().max() > 1e-3


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("material", MATERIALS)
@pytest.mark.parametrize("dim", [2, 3])
def test_rollout_gradients_match_reference(device, material, dim):
    state, params, kw = _scene(dim, torch.float64, device, True, material)
    weights = [torch.randn(t.shape, dtype=t.dtype, generator=torch.Generator().manual_seed(i)).to(device)
               for i, t in enumerate(state)]

    def grads(step):
        leaves = [t.clone().requires_grad_() for t in state]
        p = {k: v.clone().requires_grad_() for k, v in params.items()}
        out = rollout(step, tuple(leaves), p, kw, STEPS)
        loss = sum((w * o).sum() for w, o in zip(weights, out))
        loss.backward()
        return [t.grad for t in leaves] + [p[k].grad for k in sorted(p)]

    ours, ref = grads(torchmpm.mpm_step), grads(torchmpm.reference.mpm_step)
    for a, b in zip(ours, ref):
        assert torch.isfinite(a).all()
        assert relative_error(a, b) < 1e-8


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("material", MATERIALS)
@pytest.mark.parametrize("dim,N", [(2, 40001), (3, 30001)])
def test_large_scene_matches_reference(device, material, dim, N):
    # Enough particles for the kernels' parallel paths (chunked scatter, SIMD
    # lane batches with a partial last batch), in a cloud dense enough that
    # most cells hold several particles: one step, forward and every gradient.
    inp = random_inputs(dim, B=2, N=N, dtype=torch.float64, device=device, lo=0.3, hi=0.6, speed=0.3,
                        seed=7, deform=0.05)
    inp["C"] = inp["C"] * 0.1
    kw = step_kwargs(dim, grid=32, dt=1e-4, bound=3, friction=0.3, material=material)
    names = ("x", "v", "C", "F", "mass", "volume", "mu", "lam", "actuation")

    def run(step):
        leaves = {k: inp[k].clone().requires_grad_() for k in names}
        out = step(leaves["x"], leaves["v"], leaves["C"], leaves["F"], mass=leaves["mass"],
                   volume=leaves["volume"], mu=leaves["mu"], lam=leaves["lam"], actuation=leaves["actuation"], **kw)
        w = [torch.linspace(-1, 1, o.numel(), dtype=o.dtype, device=o.device).reshape(o.shape) for o in out]
        grads = torch.autograd.grad(sum((o * wi).sum() for o, wi in zip(out, w)), [leaves[k] for k in names])
        return [o.detach() for o in out], grads

    ours, g_ours = run(torchmpm.mpm_step)
    ref, g_ref = run(torchmpm.reference.mpm_step)
    for name, a, b in zip("xvCF", ours, ref):
        assert relative_error(a, b) < 1e-12, name
    for name, a, b in zip(names, g_ours, g_ref):
        assert relative_error(a, b) < 1e-10, name


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dim,res,N", [(2, (18, 27), 50), (3, (20, 13, 24), 40), (2, (40, 23), 40001),
                                       (3, (21, 30, 17), 30001)])
def test_anisotropic_grid_matches_reference(device, dim, res, N):
    # A different node count per axis catches any axis mix-up in the kernels'
    # node indexing, plane chunks and walls; particles reach the walls of the
    # short axes. 20 steps, forward and the gradient of every input.
    # From inside the low walls (3 cells: x < 0.094) to 4 cells below the end of
    # the shortest axis, so wall nodes of every axis get particles.
    inp = random_inputs(dim, B=2, N=N, dtype=torch.float64, device=device, lo=0.08, hi=(min(res) - 4) / 32,
                        speed=1.0, seed=11, deform=0.05)
    inp["C"] = inp["C"] * 0.1
    for k in ("mass", "volume"):  # density about 1 at this dx
        inp[k] = inp[k] * (1 / 32) ** dim
    kw = step_kwargs(dim, grid=32, dt=2e-4, bound=3, friction=0.5)
    kw["grid_res"] = res
    params = {k: inp[k] for k in ("mass", "volume", "mu", "lam", "actuation")}
    state = tuple(inp[k] for k in ("x", "v", "C", "F"))
    steps = 20 if N < 1000 else 3

    def run(step):
        leaves = [t.clone().requires_grad_() for t in state]
        pl = {k: (None if t is None else t.clone().requires_grad_()) for k, t in params.items()}
        out = rollout(step, tuple(leaves), pl, kw, steps)
        loss = sum((o * torch.cos(torch.arange(o.numel(), dtype=o.dtype, device=o.device).reshape(o.shape))).sum()
                   for o in out)
        grads = torch.autograd.grad(loss, leaves + [pl[k] for k in ("mass", "volume", "mu", "lam", "actuation")])
        return [o.detach() for o in out], grads

    ours, g_ours = run(torchmpm.mpm_step)
    ref, g_ref = run(torchmpm.reference.mpm_step)
    for name, a, b in zip("xvCF", ours, ref):
        assert relative_error(a, b) < 1e-12, name
    for i, (a, b) in enumerate(zip(g_ours, g_ref)):
        assert relative_error(a, b) < 1e-9, i
    assert torch.isfinite(ours[0]).all() and relative_error(ours[0], state[0]) > 1e-4
