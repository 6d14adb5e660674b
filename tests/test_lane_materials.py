"""The CPU kernels' SIMD-lane material paths against the reference, branch by branch.

The CPU step runs the stress and the return map of a batch of consecutive particles on
SIMD lanes: a batch whose particles share one model runs that model on the lanes (its
SVD or polar decomposition included), a batch of mixed models shares the lane-computed
factorizations and evaluates each particle's model on its own lane. These tests build
deformation gradients that put particles on every branch of every return map (sand in
tension, on the cone and inside it; snow clamped above and below and inside the clamp;
von Mises yielding and not; fluid), in batches of one model and in batches where the
models alternate particle by particle, and compare one step's state and the gradients
of every input with the reference (float64, 1e-12 / 1e-10 relative).
"""
import math

import pytest
import torch

import torchmpm
from torchmpm.materials import MATERIALS, PLASTIC
from torchmpm.reference.plasticity import return_map
from helpers import relative_error

f64 = torch.float64
N = 96  # a multiple of every lane width (4 doubles / 8 floats on AVX2, 8 / 16 on AVX-512), plus odd tails below
DT = 1e-7  # the step's F update is (I + dt C) F ~ F, so the branches are those of the F built here
PLASTIC_VALUES = dict(yield_stress=0.15, friction_angle=30.0, theta_c=0.025, theta_s=0.0075, xi=10.0)


def _rotations(n: int, dim: int, g: torch.Generator) -> torch.Tensor:
    Q, _ = torch.linalg.qr(torch.randn(n, dim, dim, generator=g, dtype=f64))
    Q[:, :, 0] *= torch.linalg.det(Q).sign()[:, None]
    return Q


def _deformations(n: int, dim: int, seed: int) -> torch.Tensor:
    """F = U diag(s) V^T with log singular values spread over [-0.2, 0.2]: tension and
    compression, inside and outside every yield surface, a few at F = I and with repeated
    singular values (the SVD's degenerate cases: particles DEGENERATE(n))."""
    g = torch.Generator().manual_seed(seed)
    e = 0.4 * torch.rand(n, dim, generator=g, dtype=f64) - 0.2
    e[: n // 8] *= 0.02  # near-identity: inside every yield surface
    e[n // 8: n // 4, 1:] = e[n // 8: n // 4, :1]  # repeated singular values
    F = _rotations(n, dim, g) @ torch.diag_embed(e.exp()) @ _rotations(n, dim, g).mT
    F[-3:] = torch.eye(dim, dtype=f64)  # exactly the identity
    return F


def DEGENERATE(n: int) -> torch.Tensor:
    """The particles of ``_deformations(n, ...)`` with repeated singular values."""
    mask = torch.zeros(n, dtype=torch.bool)
    mask[n // 8: n // 4] = True
    mask[-3:] = True
    return mask


def _inputs(dim: int, ids: torch.Tensor, seed: int = 0) -> tuple:
    g = torch.Generator().manual_seed(seed + 10)
    n = ids.shape[-1]
    x = 0.35 + 0.3 * torch.rand(1, n, dim, generator=g, dtype=f64)
    v = 0.3 * torch.randn(1, n, dim, generator=g, dtype=f64)
    C = 0.3 * torch.randn(1, n, dim, dim, generator=g, dtype=f64)
    F = _deformations(n, dim, seed)[None]
    Jp = 0.9 + 0.2 * torch.rand(1, n, generator=g, dtype=f64)
    params = dict(mass=0.5 + torch.rand(n, generator=g, dtype=f64),
                  volume=0.5 + torch.rand(n, generator=g, dtype=f64),
                  mu=1.0 + torch.rand(n, generator=g, dtype=f64),
                  lam=1.0 + torch.rand(n, generator=g, dtype=f64))
    for k, val in PLASTIC_VALUES.items():
        params[k] = val * (0.9 + 0.2 * torch.rand(n, generator=g, dtype=f64))
    kw = dict(dx=1 / 16, dt=DT, grid_res=16, gravity=(0.0, -9.8, 0.0)[:dim], bound=3, friction=0.0,
              material=ids)
    return (x, v, C, F, Jp), params, kw


def _branches(model: str, F: torch.Tensor, params: dict) -> dict:
    """Which branch of its return map each particle's F takes (the reference's own map)."""
    s = torch.linalg.svdvals(F)
    n = F.shape[0]
    kw = {k: params[k][:n] for k in ("mu", "lam", "yield_stress", "friction_angle", "theta_c", "theta_s")}
    kw["Jp"] = torch.ones(n, dtype=f64)
    Fn, _ = return_map(model, F, **kw)
    changed = ((Fn - F).abs().amax((-1, -2)) > 1e-9)
    if model == "sand":
        tension = s.log().sum(-1) >= 0
        return dict(tension=tension, cone=changed & ~tension, inside=~changed)
    if model == "snow":
        return dict(above=(s > 1 + kw["theta_s"][:, None]).any(-1), below=(s < 1 - kw["theta_c"][:, None]).any(-1),
                    inside=~changed)
    if model == "von_mises":
        return dict(yields=changed, elastic=~changed)
    return dict(changed=changed)


def _step(step, state, params, kw):
    x, v, C, F, Jp = state
    return step(x, v, C, F, Jp=Jp, **params, **kw)


def _compare(state, params, kw):
    with torch.no_grad():
        ours = _step(torchmpm.mpm_step, state, params, kw)
        ref = _step(torchmpm.reference.mpm_step, state, params, kw)
    for name, a, b in zip(("x", "v", "C", "F", "Jp"), ours, ref):
        assert relative_error(a, b) < 1e-12, (name, relative_error(a, b))

    leaves = {"F": state[3], "C": state[2], "v": state[1], "Jp": state[4], "mu": params["mu"], "lam": params["lam"]}
    leaves.update({k: params[k] for k in PLASTIC_VALUES})
    g = torch.Generator().manual_seed(3)
    weights = [torch.randn(t.shape, generator=g, dtype=f64) for t in ours]

    def grads(step):
        st = [t.clone().requires_grad_(True) if i in (1, 2, 3, 4) else t for i, t in enumerate(state)]
        pr = {k: (t.clone().requires_grad_(True) if k in leaves else t) for k, t in params.items()}
        out = _step(step, st, pr, kw)
        loss = sum((w * o).sum() for w, o in zip(weights, out))
        named = {"v": st[1], "C": st[2], "F": st[3], "Jp": st[4]}
        named.update({k: pr[k] for k in leaves if k in pr})
        return dict(zip(named, torch.autograd.grad(loss, list(named.values()), allow_unused=True)))

    gk, gr = grads(torchmpm.mpm_step), grads(torchmpm.reference.mpm_step)
    for name in gr:
        if gr[name] is None:
            assert gk[name] is None or not gk[name].any(), name
            continue
        if name != "F":
            assert relative_error(gk[name], gr[name]) < 1e-10, (name, relative_error(gk[name], gr[name]))
            continue
        # d/dF at repeated singular values is ill-conditioned in every implementation: the
        # reference's own gradient there moves by up to 5e-9 (relative) when F moves by 1e-15.
        # Elsewhere the kernels agree with the reference to 1e-10.
        deg = DEGENERATE(gk[name].shape[1])
        scale = gr[name].abs().max()
        err = (gk[name] - gr[name]).abs().amax((0, -1, -2)) / scale
        assert float(err[~deg].max()) < 1e-10, ("F", float(err[~deg].max()))
        assert float(err[deg].max()) < 1e-7, ("F at repeated singular values", float(err[deg].max()))


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("model", MATERIALS)
def test_one_model_per_batch(model, dim):
    # every particle one model: each lane batch shares it and runs it on the lanes
    ids = torch.full((N + 3,), MATERIALS.index(model), dtype=torch.int64)  # + 3: a partial last batch
    state, params, kw = _inputs(dim, ids)
    if model in PLASTIC:
        branches = _branches(model, state[3][0], params)
        for name, mask in branches.items():
            assert mask.sum() >= 4, (model, name, int(mask.sum()))  # the scene reaches every branch
    _compare(state, params, kw)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("model", PLASTIC)
def test_models_alternate_within_a_batch(model, dim):
    # a plastic model on every other particle, the rest cycling through all models: no lane
    # batch shares one model, so every batch takes the mixed path
    n = N + 5
    ids = torch.arange(n) % len(MATERIALS)
    ids[::2] = MATERIALS.index(model)
    state, params, kw = _inputs(dim, ids, seed=1)
    branches = _branches(model, state[3][0, ::2], {k: t[::2] for k, t in params.items()})
    for name, mask in branches.items():
        assert mask.sum() >= 2, (model, name, int(mask.sum()))
    _compare(state, params, kw)


@pytest.mark.parametrize("n", [N, 2600])  # 2600: several of the blocks the CPU groups models in
@pytest.mark.parametrize("dim", [2, 3])
def test_runs_of_one_model_between_mixed_batches(dim, n):
    # runs of 1 to 13 particles of one model: batches that share a model next to mixed ones
    g = torch.Generator().manual_seed(7)
    runs = []
    while sum(len(r) for r in runs) < n:
        runs.append(torch.full((int(torch.randint(1, 14, (1,), generator=g)),),
                               int(torch.randint(0, len(MATERIALS), (1,), generator=g))))
    ids = torch.cat(runs)
    state, params, kw = _inputs(dim, ids, seed=2)
    _compare(state, params, kw)


def test_lane_paths_are_bitwise_across_thread_counts():
    from helpers import across_thread_counts
    n = 5000  # several blocks of the grouping by model, several pieces per thread
    ids = torch.arange(n) % len(MATERIALS)
    ids[: n // 3] = MATERIALS.index("sand")
    state, params, kw = _inputs(3, ids, seed=4)
    state = [t.float() for t in state]
    params = {k: t.float() for k, t in params.items()}

    def run():
        F = state[3].clone().requires_grad_(True)
        mu = params["mu"].clone().requires_grad_(True)
        friction_angle = params["friction_angle"].clone().requires_grad_(True)
        out = _step(torchmpm.mpm_step, [state[0], state[1], state[2], F, state[4]],
                    {**params, "mu": mu, "friction_angle": friction_angle}, kw)
        loss = sum((o.double() * (1 + torch.arange(o.numel(), dtype=f64).reshape(o.shape) % 5)).sum() for o in out)
        return tuple(t.detach() for t in out) + torch.autograd.grad(loss, [F, mu, friction_angle])

    runs = across_thread_counts(run)
    for other in runs[1:]:
        for a, b in zip(runs[0], other):
            assert torch.equal(a, b)
    assert math.isfinite(float(runs[0][3].abs().max()))
