"""Multi-field contact in the kernels (docs/physics.md, "Multi-field contact"; csrc/include/torchmpm/multi_field.h).

Checked here, through :func:`torchmpm.mpm_step` on the CPU kernels: the forward state after 50 steps
of bodies sliding into each other against the reference (two and three fields, three meeting at a
node, sticky and finite friction, with and without the gap criterion, batched); float64 gradcheck
through a few steps with respect to the particle velocities, the positions and the pair coefficients
(a number and a [K, K] matrix); the kernels' gradients against the reference's autograd (every
input, colliders and their impulses included); bitwise results for every thread count and element
split; one field is the step without fields, bitwise; a prepared step with fields is mpm_step's,
bitwise; bad arguments are refused naming them.
"""
from __future__ import annotations

import contextlib

import pytest
import torch

import torchmpm
from torchmpm import reference
from torchmpm.colliders import Sphere
from torchmpm.ops.field_args import normalize_fields
from torchmpm.step import prepare_step
from helpers import across_thread_counts

pytestmark = pytest.mark.skipif(not torchmpm.available(), reason="needs the compiled extension")

f64 = torch.float64
INF = float("inf")


def lattice(lo, hi, h):
    """Points at the centres of a lattice of spacing ``h`` filling the box [lo, hi]."""
    axes = [torch.arange(a + h / 2, b - 1e-12, h, dtype=f64) for a, b in zip(lo, hi)]
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(lo))


def _boxes(dim: int, K: int):
    """K boxes half a cell apart (dx = 1/16): two side by side, a third on top across the seam."""
    lo3, hi3 = 0.36, 0.56  # the third axis, in 3D
    boxes = [((0.25, 0.25), (0.45, 0.40)), ((0.48, 0.25), (0.68, 0.40)), ((0.36, 0.43), (0.56, 0.56))][:K]
    if dim == 3:
        boxes = [(lo + (lo3,), hi + (hi3,)) for lo, hi in boxes]
    return boxes


def contact_scene(dim: int, K: int, *, B: int = 2, h: float = 1 / 32, dtype=f64, seed: int = 0):
    """``(state, params, field)``: K elastic boxes (:func:`_boxes`) moving into each other and sliding
    along their faces; each batch element with its own velocities; ``field [N]``."""
    pts = [lattice(lo, hi, h) for lo, hi in _boxes(dim, K)]
    x = torch.cat(pts).unsqueeze(0).expand(B, -1, -1).contiguous()
    N = x.shape[1]
    field = torch.cat([torch.full((len(p),), k, dtype=torch.long) for k, p in enumerate(pts)])
    base = torch.tensor([[1.0, 0.3, 0.2], [-1.0, -0.2, 0.1], [0.2, -1.0, -0.3]], dtype=f64)[:K, :dim]
    g = torch.Generator().manual_seed(seed)
    vel = base.unsqueeze(0) * (1 + 0.2 * torch.rand(B, K, 1, generator=g, dtype=f64))
    v = vel[:, field] + 0.05 * torch.randn(B, N, dim, generator=g, dtype=f64)
    C = 0.2 * torch.randn(B, N, dim, dim, generator=g, dtype=f64)
    F = torch.eye(dim, dtype=f64) + 0.02 * torch.randn(B, N, dim, dim, generator=g, dtype=f64)
    E, nu = 50.0, 0.3
    mu, lam = E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))
    vol = h ** dim
    params = dict(mass=torch.full((N,), vol, dtype=f64) * (1 + 0.5 * (field == 1)),
                  volume=torch.full((N,), vol, dtype=f64), mu=mu, lam=lam, dx=1 / 16, dt=2e-3, grid_res=16,
                  gravity=(0.0, -9.8, 0.0)[:dim], bound=2, friction=0.3)
    state = tuple(t.to(dtype) for t in (x, v, C, F))
    params = {k: (t.to(dtype) if isinstance(t, torch.Tensor) else t) for k, t in params.items()}
    return state, params, field


def rollout(step, state, params, steps, **kw):
    for _ in range(steps):
        state = step(*state, **params, **kw)
    return state


@contextlib.contextmanager
def one_thread():
    """The reference's many small tensor operations on one thread: on the 2-core test machines
    several times faster than split over threads (the kernels choose their own)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def reference_rollout(state, params, steps, **kw):
    with one_thread():
        return rollout(reference.mpm_step, state, params, steps, **kw)


def rel(a: torch.Tensor, b: torch.Tensor) -> float:
    a, b = a.detach(), b.detach()
    return float((a - b).norm() / b.norm().clamp_min(1e-300))


def shared_nodes(x: torch.Tensor, field: torch.Tensor, dx: float, K: int) -> int:
    """How many grid nodes the stencils of all K fields reach (x: [N, dim])."""
    dim = x.shape[-1]
    base = torch.floor(x / dx - 0.5).long()
    offsets = torch.stack(torch.meshgrid(*[torch.arange(3)] * dim, indexing="ij"), -1).reshape(-1, dim)
    sets = []
    for k in range(K):
        nodes = (base[field == k].unsqueeze(1) + offsets).reshape(-1, dim)
        sets.append({tuple(n) for n in nodes.tolist()})
    return len(set.intersection(*sets))


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("K", [2, 3])
@pytest.mark.parametrize("c, h", [(0.4, None), (INF, None), (0.4, INF), (INF, INF)])
def test_forward_matches_the_reference_over_50_steps(dim, K, c, h):
    state, params, field = contact_scene(dim, K)
    kw = dict(field=field, field_friction=c, field_contact_distance=h)
    want = reference_rollout(state, params, 50, **kw)
    got = rollout(torchmpm.mpm_step, state, params, 50, **kw)
    alone = rollout(torchmpm.mpm_step, state, params, 50)
    for name, a, b in zip("xvCF", got, want):
        assert rel(a, b) < 1e-10, (name, rel(a, b))
    assert rel(alone[1], want[1]) > 1e-3  # the fields did meet: one grid gives other velocities
    if h is None:  # and the gap criterion acted: without it, other velocities again
        no_gap = rollout(torchmpm.mpm_step, state, params, 50, **dict(kw, field_contact_distance=INF))
        assert rel(no_gap[1], want[1]) > 1e-3
    if K == 3:
        assert shared_nodes(want[0][0], field, params["dx"], K) > 0  # nodes of three fields


@pytest.mark.parametrize("dim", [2, 3])
def test_float32_follows_the_float64_reference(dim):
    state, params, field = contact_scene(dim, 3, dtype=torch.float32)
    kw = dict(field=field, field_friction=0.4)
    got = rollout(torchmpm.mpm_step, state, params, 10, **kw)
    ref_params = {k: (t.double() if isinstance(t, torch.Tensor) else t) for k, t in params.items()}
    want = reference_rollout(tuple(t.double() for t in state), ref_params, 10, **kw)
    for name, a, b in zip("xvCF", got, want):
        assert rel(a.double(), b) < 1e-4, (name, rel(a.double(), b))


def _loss(out, seed=3):
    g = torch.Generator().manual_seed(seed)
    return sum((o * torch.randn(o.shape, generator=g, dtype=o.dtype)).sum() for o in out)


def _grads(step, state, params, field, friction, steps, colliders=None, h=None):
    """Gradients of a random linear loss of the state after ``steps`` steps with respect to the
    state, the mass, mu, lam and the friction matrix ([K, K], when it requires a gradient)."""
    leaves = [t.clone().requires_grad_() for t in state]
    p = dict(params)
    for k in ("mass", "mu", "lam"):
        p[k] = torch.as_tensor(params[k], dtype=f64).expand(state[0].shape[1]).clone().requires_grad_()
    st = tuple(leaves)
    for _ in range(steps):
        st = step(*st, **p, field=field, field_friction=friction, field_contact_distance=h, colliders=colliders)
    wrt = leaves + [p["mass"], p["mu"], p["lam"]] + ([friction] if friction.requires_grad else [])
    return torch.autograd.grad(_loss(st), wrt)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("K", [2, 3])
@pytest.mark.parametrize("sticky", [False, True])
def test_gradients_match_the_reference_autograd(dim, K, sticky):
    state, params, field = contact_scene(dim, K)
    state = reference_rollout(state, params, 12, field=field, field_friction=0.4)  # in contact
    c = torch.tensor([[0.0, 0.3, 0.5], [0.3, 0.0, INF if sticky else 0.7], [0.5, INF if sticky else 0.7, 0.0]],
                     dtype=f64)[:K, :K]
    friction = c.clone().requires_grad_(not sticky)
    with one_thread():
        want = _grads(reference.mpm_step, state, params, field, friction, 3)
    got = _grads(torchmpm.mpm_step, state, params, field, friction, 3)
    for i, (a, b) in enumerate(zip(got, want)):
        assert rel(a, b) < 1e-9, (i, rel(a, b))
    if not sticky:
        assert float(want[-1].abs().max()) > 1e-6  # the coefficients act
        assert float(got[-1].tril().abs().max()) == 0.0  # only the entries k < l are read


def test_gradients_with_a_collider_and_its_impulses_match_the_reference():
    dim, K = 2, 2
    state, params, field = contact_scene(dim, K, B=1)
    state = reference_rollout(state, params, 10, field=field, field_friction=0.4)
    position = torch.tensor([0.47, 0.2], dtype=f64, requires_grad=True)
    ball = Sphere(0.08, position=position, friction=0.5, velocity=torch.tensor([0.0, 0.5], dtype=f64))
    friction = torch.tensor(0.4, dtype=f64, requires_grad=True)
    leaves = [t.clone().requires_grad_() for t in state]

    def run(step):
        out = step(*leaves, **params, field=field, field_friction=friction, colliders=[ball])
        return torch.autograd.grad(_loss(out), leaves + [position, friction])

    for a, b in zip(run(torchmpm.mpm_step), run(reference.mpm_step)):
        assert rel(a, b) < 1e-10
    # The impulses the collider receives, summed over both fields, and their cotangent (a prepared step).
    step = prepare_step(*leaves, **params, field=field, field_friction=friction)
    out = step(*leaves, colliders=[ball], impulses=True)
    ref = reference.mpm_step(*leaves, **params, field=field, field_friction=friction, colliders=[ball],
                             impulses=True)
    assert rel(out[4], ref[4]) < 1e-12 and float(ref[4][..., 6].detach().min()) > 0
    wrt = leaves + [position, friction]
    weights = torch.arange(8, dtype=f64)
    g_kernel = torch.autograd.grad((out[4] * weights).sum() + _loss(out[:4]), wrt)
    g_ref = torch.autograd.grad((ref[4] * weights).sum() + _loss(ref[:4]), wrt)
    for a, b in zip(g_kernel, g_ref):
        assert rel(a, b) < 1e-10


def test_a_prepared_step_with_fields_is_mpm_step_bitwise():
    state, params, field = contact_scene(3, 3)
    friction = torch.tensor(0.4, dtype=f64, requires_grad=True)
    kw = dict(field=field, field_friction=friction, field_contact_distance=1 / 20)
    step = prepare_step(*state, **params, **kw)

    def run(fn):
        leaves = [t.clone().requires_grad_() for t in state]
        st = tuple(leaves)
        for _ in range(3):
            st = fn(st)
        return [o.detach() for o in st] + list(torch.autograd.grad(_loss(st), leaves + [friction]))

    for a, b in zip(run(lambda st: step(*st)), run(lambda st: torchmpm.mpm_step(*st, **params, **kw))):
        assert torch.equal(a, b)


@pytest.mark.parametrize("dim", [2, 3])
def test_gradcheck_velocities_and_a_pair_coefficient(dim):
    state, params, field = contact_scene(dim, 2, B=1, h=1 / 16)
    state = reference_rollout(state, params, 10, field=field, field_friction=0.4)
    x, v, C, F = state

    def f(v, c):
        st = rollout(torchmpm.mpm_step, (x, v, C, F), params, 3, field=field, field_friction=c)
        return st[0], st[1]

    c = torch.tensor(0.4, dtype=f64, requires_grad=True)
    assert torch.autograd.gradcheck(f, (v.clone().requires_grad_(), c), eps=1e-6, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("dim", [2, 3])
def test_gradcheck_positions_and_the_friction_matrix(dim):
    state, params, field = contact_scene(dim, 3, B=1, h=1 / 16)
    state = reference_rollout(state, params, 10, field=field, field_friction=0.4)
    x, v, C, F = state
    pairs = torch.triu_indices(3, 3, 1)

    def f(x, upper):
        c = torch.zeros(3, 3, dtype=f64).index_put((pairs[0], pairs[1]), upper)
        st = rollout(torchmpm.mpm_step, (x, v, C, F), params, 2, field=field, field_friction=c + c.T,
                     field_contact_distance=INF)
        return st[0], st[1]

    upper = torch.tensor([0.3, 0.5, 0.7], dtype=f64, requires_grad=True)
    assert torch.autograd.gradcheck(f, (x.clone().requires_grad_(), upper), eps=1e-6, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("dim, per_axis", [(2, 50), (3, 14)])
@pytest.mark.parametrize("B", [1, 2])
def test_bitwise_identical_across_thread_counts(dim, per_axis, B):
    # Big enough to split every pass over threads (and, B = 2, to run element by element).
    h = 1 / 256 if dim == 2 else 1 / 128
    lo, hi = 0.3, 0.3 + per_axis * h
    gap = 0.5 / 64
    second = ([hi + gap] + [lo] * (dim - 1), [2 * hi - lo + gap] + [hi] * (dim - 1))
    pts = [lattice([lo] * dim, [hi] * dim, h), lattice(*second, h)]
    x = torch.cat(pts).unsqueeze(0).expand(B, -1, -1).contiguous()
    N = x.shape[1]
    field = torch.cat([torch.full((len(p),), k, dtype=torch.long) for k, p in enumerate(pts)])
    v = torch.zeros_like(x)
    v[:, :len(pts[0]), 0], v[:, len(pts[0]):, 0] = 1.0, -1.0
    v[:, :, 1] = 0.3 * (2 * field - 1)
    C = torch.zeros(B, N, dim, dim, dtype=f64)
    F = torch.eye(dim, dtype=f64).expand(B, N, dim, dim).contiguous()
    kw = dict(mass=h ** dim, volume=h ** dim, mu=30.0, lam=40.0, dx=1 / 64, dt=1e-4, grid_res=64,
              gravity=(0.0, -9.8, 0.0)[:dim], field=field, field_friction=0.5)

    def run():
        leaves = [t.clone().requires_grad_() for t in (x, v, C, F)]
        c = torch.tensor(0.5, dtype=f64, requires_grad=True)
        out = torchmpm.mpm_step(*leaves, **dict(kw, field_friction=c))
        grads = torch.autograd.grad(_loss(out), leaves + [c])
        return [o.detach() for o in out] + list(grads)

    runs = across_thread_counts(run)
    assert float(runs[0][-1].abs()) > 0  # the pair coefficient acts
    for r in runs[1:]:
        assert all(torch.equal(a, b) for a, b in zip(runs[0], r))


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("friction", [0.7, torch.zeros(1, 1, dtype=f64)])
def test_one_field_is_the_step_without_fields_bitwise(dim, friction):
    state, params, _ = contact_scene(dim, 2)
    field = torch.zeros(state[0].shape[1], dtype=torch.long)

    def run(**kw):
        leaves = [t.clone().requires_grad_() for t in state]
        out = torchmpm.mpm_step(*leaves, **params, **kw)
        return [o.detach() for o in out] + list(torch.autograd.grad(_loss(out), leaves))

    for a, b in zip(run(), run(field=field, field_friction=friction)):
        assert torch.equal(a, b)


def test_the_op_checks_with_fields():
    state, params, field = contact_scene(2, 3, B=1)
    fi = normalize_fields(field, 0.4, None, state[0], params["dx"])
    N = state[0].shape[1]
    per = [torch.as_tensor(params[k], dtype=f64).expand(1, N).contiguous() for k in ("mass", "volume", "mu", "lam")]
    args = [*state, *per, None, params["dx"], params["dt"], [16, 16], list(params["gravity"]), params["bound"],
            params["friction"], 0, None, None, None, None, None, None, False, fi.field, fi.friction, fi.distance]
    torch.library.opcheck(torch.ops.torchmpm.mpm_step_forward.default, args)


def _bad(**kw):
    state, params, _ = contact_scene(2, 2, B=1)
    torchmpm.mpm_step(*state, **params, **kw)


N_SCENE = contact_scene(2, 2, B=1)[0][0].shape[1]


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(field=torch.zeros(N_SCENE)), TypeError, "field must be an integer tensor"),
    (dict(field=torch.zeros(N_SCENE - 1, dtype=torch.long)), ValueError, rf"field must have shape \[{N_SCENE}\]"),
    (dict(field=-torch.ones(N_SCENE, dtype=torch.long)), ValueError, "indices >= 0"),
    (dict(field=torch.ones(N_SCENE, dtype=torch.long), field_friction=torch.zeros(1, 1, dtype=f64)), ValueError,
     r"field holds index 1 but field_friction is \[1, 1\]"),
    (dict(field=torch.ones(N_SCENE, dtype=torch.long), field_friction=-0.5), ValueError, "coefficients >= 0"),
    (dict(field=torch.ones(N_SCENE, dtype=torch.long), field_friction=torch.tensor([[0, 1], [2, 0]], dtype=f64)),
     ValueError, "symmetric"),
    (dict(field=torch.ones(N_SCENE, dtype=torch.long), field_friction=torch.zeros(2, 2)), TypeError,
     "field_friction has dtype torch.float32 but x has torch.float64"),
    (dict(field=torch.ones(N_SCENE, dtype=torch.long), field_friction=torch.zeros(3, dtype=f64)), ValueError,
     r"\[K, K\]"),
    (dict(field=torch.arange(N_SCENE) % 17), ValueError, "at most 16"),
    (dict(field_friction=0.3), ValueError, "need field"),
    (dict(field_contact_distance=0.1), ValueError, "need field"),
    (dict(field=torch.ones(N_SCENE, dtype=torch.long), field_contact_distance=-1.0), ValueError,
     "field_contact_distance must be a length >= 0"),
    (dict(field=torch.ones(N_SCENE, dtype=torch.long), field_contact_distance="far"), TypeError,
     "field_contact_distance must be a number"),
])
def test_bad_field_arguments_are_refused_naming_them(kwargs, error, match):
    with pytest.raises(error, match=match):
        _bad(**kwargs)


def test_fields_changed_in_place_are_checked_again():
    # The checks are cached per tensor version (torchmpm/ops/field_args.py): a change is seen.
    state, params, field = contact_scene(2, 2, B=1)
    field = field.clone()
    c = torch.tensor(0.4, dtype=f64)
    torchmpm.mpm_step(*state, **params, field=field, field_friction=c)
    field[0] = -1
    with pytest.raises(ValueError, match="indices >= 0"):
        torchmpm.mpm_step(*state, **params, field=field, field_friction=c)
    field[0] = 0
    c.fill_(-1.0)
    with pytest.raises(ValueError, match="coefficients >= 0"):
        torchmpm.mpm_step(*state, **params, field=field, field_friction=c)


def test_the_op_refuses_bad_fields_naming_them():
    state, params, field = contact_scene(2, 2, B=1)
    N = state[0].shape[1]
    per = [torch.as_tensor(params[k], dtype=f64).expand(1, N).contiguous() for k in ("mass", "volume", "mu", "lam")]
    args = [*state, *per, None, params["dx"], params["dt"], [16, 16], list(params["gravity"]), params["bound"],
            params["friction"], 0, None, None, None, None, None, None, False]
    op = torch.ops.torchmpm.mpm_step_forward
    c2 = torch.zeros(2, 2, dtype=f64)
    cases = [((field[None], c2, None), "field must be a contiguous int32 tensor"),
             ((field[None].int(), None, None), "field needs field_friction"),
             ((field[None].int() * 2, c2, None), r"field holds indices in \[0, 2\].*\[0, 2\)"),
             ((field[None].int(), -c2 - 1, None), r"field_friction\[0, 1\] must be a coefficient >= 0"),
             ((field[None].int(), c2, -1.0), "field_contact_distance must be a length >= 0"),
             ((None, c2, None), "need field")]
    for extra, match in cases:
        with pytest.raises(ValueError, match=match):
            op(*args, *extra)
