"""Operator registration, determinism, edge sizes, extension loading."""
import pytest
import torch

import torchmpm
from torchmpm.ops import build_config, extension
from torchmpm.materials import MATERIALS
from helpers import across_thread_counts, devices, random_inputs, step_kwargs


def _op_args(inp, kw, material=0, material_id=None, plastic=None, Jp=None):
    B, N, dim = inp["x"].shape
    per = [inp[k].expand(B, N).contiguous() for k in ("mass", "volume", "mu", "lam")]
    res = [kw["grid_res"]] * dim
    return [inp["x"], inp["v"], inp["C"], inp["F"], *per, inp["actuation"], kw["dx"], kw["dt"], res,
            list(kw["gravity"]), kw["bound"], kw["friction"], material, None, None, material_id, plastic, Jp]


def _mixed_op_args(inp, kw):
    # Every model once or more, per-particle plastic parameters and Jp.
    B, N, _ = inp["x"].shape
    ids = (torch.arange(B * N, dtype=torch.int32) % len(MATERIALS)).reshape(B, N).to(inp["x"].device)
    plastic = torch.tensor([0.3, 30.0, 0.025, 0.0075, 10.0], dtype=inp["x"].dtype,
                           device=inp["x"].device).expand(B, N, 5).contiguous()
    Jp = torch.full((B, N), 0.98, dtype=inp["x"].dtype, device=inp["x"].device)
    return _op_args(inp, kw, -1, ids, plastic, Jp)


def _backward_args(fwd_args, grads, needs):
    # The forward's F_trial (its sixth output) and a cotangent of its Jp come back.
    out = torch.ops.torchmpm.mpm_step_forward(*fwd_args)
    Jp = fwd_args[-1]
    grad_Jp = None if Jp is None else torch.cos(torch.arange(Jp.numel(), dtype=Jp.dtype)).reshape(Jp.shape).to(Jp)
    F_trial = out[5] if out[5].numel() else None
    return grads + fwd_args + [F_trial, grad_Jp, needs]


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("mixed", [False, True])
def test_opcheck(device, dim, mixed):
    inp = random_inputs(dim, N=8, device=device, lo=0.35, hi=0.6)
    kw = step_kwargs(dim, grid=12)
    args = _mixed_op_args(inp, kw) if mixed else _op_args(inp, kw)
    torch.library.opcheck(torch.ops.torchmpm.mpm_step_forward.default, args)
    grads = [torch.randn_like(t) for t in args[:4]]
    torch.library.opcheck(torch.ops.torchmpm.mpm_step_backward.default, _backward_args(args, grads, [True] * 13))
    torch.library.opcheck(torch.ops.torchmpm.mpm_step_backward.default,
                          _backward_args(args, grads, [True, False, False, True, False, False, True, False, True,
                                                       False, False, True, False]))


@pytest.mark.parametrize("mixed", [False, True])
def test_backward_computes_only_what_is_asked(mixed):
    inp = random_inputs(3, N=8, lo=0.35, hi=0.6)
    kw = step_kwargs(3, grid=12)
    args = _mixed_op_args(inp, kw) if mixed else _op_args(inp, kw)
    grads = [torch.randn_like(t) for t in args[:4]]
    need = [False, True, False, False, False, False, True, False, False, False, mixed, False, False]
    out = torch.ops.torchmpm.mpm_step_backward(*_backward_args(args, grads, need))
    assert [t.numel() > 0 for t in out] == need
    full = torch.ops.torchmpm.mpm_step_backward(*_backward_args(args, grads, [True] * 9 + [False, True, True, False]))
    assert torch.equal(out[1], full[1]) and torch.equal(out[6], full[6])
    if mixed:
        assert torch.equal(out[10], full[10])


def _forward_backward(inp, kw):
    leaves = {k: (t.clone().requires_grad_() if t is not None else None) for k, t in inp.items()}
    out = torchmpm.mpm_step(leaves["x"], leaves["v"], leaves["C"], leaves["F"], mass=leaves["mass"],
                            volume=leaves["volume"], mu=leaves["mu"], lam=leaves["lam"],
                            actuation=leaves["actuation"], **kw)
    sum((o * o).sum() for o in out).backward()
    return list(out) + [leaves[k].grad for k in sorted(leaves)]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("dim,N", [(3, 2000), (3, 30001), (2, 40001)])
def test_bitwise_deterministic_across_runs_and_threads(dtype, dim, N):
    # The larger sizes run the parallel paths (chunked scatter, lane batches).
    inp = random_inputs(dim, B=2, N=N, dtype=dtype, lo=0.2, hi=0.8, seed=4)
    kw = step_kwargs(dim, grid=32, dt=1e-4, bound=3, friction=0.5)
    runs = across_thread_counts(lambda: _forward_backward(inp, kw))
    for run in runs[1:]:
        for a, b in zip(runs[0], run):
            assert torch.equal(a, b)


def test_cpu_thread_policy_is_checked_and_reported():
    with pytest.raises(ValueError, match=r"policy must be one of .*got 'fast'"):
        torchmpm.set_cpu_thread_policy("fast")
    assert torchmpm.cpu_thread_policy() == "adaptive"


@pytest.mark.parametrize("dim", [2, 3])
def test_empty_and_single_batch(dim):
    inp = random_inputs(dim, B=1, N=0)
    kw = step_kwargs(dim, grid=8)
    out = torchmpm.mpm_step(inp["x"], inp["v"], inp["C"], inp["F"], mass=inp["mass"], volume=inp["volume"],
                            mu=inp["mu"], lam=inp["lam"], **kw)
    assert [tuple(o.shape) for o in out] == [(1, 0, dim), (1, 0, dim), (1, 0, dim, dim), (1, 0, dim, dim)]
    x = inp["x"].clone().requires_grad_()
    out = torchmpm.mpm_step(x, inp["v"], inp["C"], inp["F"], mass=inp["mass"], volume=inp["volume"],
                            mu=inp["mu"], lam=inp["lam"], **kw)
    out[0].sum().backward()
    assert x.grad.shape == x.shape


@pytest.mark.parametrize("dim,N,dtype", [(2, 30, torch.float64), (3, 30, torch.float32), (2, 40001, torch.float32),
                                         (3, 30001, torch.float64)])
def test_batch_elements_are_independent_bitwise(dim, N, dtype):
    # A batch element's outputs and gradients are the same bits whatever the other
    # elements are. The large sizes run the parallel paths (P2G chunks, lane batches).
    inp = random_inputs(dim, B=3, N=N, dtype=dtype, lo=0.2, hi=0.8, seed=5)
    for k in ("mass", "volume", "mu", "lam"):  # [B, N], so that their gradients are per element too
        inp[k] = inp[k].expand(3, N).contiguous()
    kw = step_kwargs(dim, grid=32, dt=1e-4, bound=3, friction=0.5)
    full = _forward_backward(inp, kw)
    one = _forward_backward({k: t[1:2] for k, t in inp.items()}, kw)
    for a, b in zip(full, one):
        assert torch.equal(a[1:2], b)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dim,dtype", [(2, torch.float64), (3, torch.float32)])
def test_per_particle_parameters_of_any_strides_are_the_dense_ones(device, dim, dtype):
    # The op takes mass, volume, mu and lam [B, N] as views of any strides (mpm_step passes an [N]
    # parameter expanded over the batch, stride 0, a number as a [1, N] fill expanded) and makes them
    # dense itself (csrc/step_host.h, dense_per_particle): outputs and gradients bitwise those of
    # dense copies.
    B, N = 3, 40
    inp = random_inputs(dim, B=B, N=N, dtype=dtype, device=device, lo=0.3, hi=0.7, seed=8)
    kw = step_kwargs(dim, grid=12, dt=1e-3, bound=2, friction=0.5)
    dense = _op_args(inp, kw)
    wide = {k: torch.rand(N, 2 * B, dtype=dtype, device=device) + 0.5 for k in ("mass", "volume", "mu", "lam")}
    views = {
        "broadcast": [inp[k].expand(B, N) for k in ("mass", "volume", "mu", "lam")],  # stride (0, 1)
        "number": [torch.full((1, N), 0.7, dtype=dtype, device=device).expand(B, N)] * 4,  # stride (0, 1)
        "transposed": [wide[k][:, ::2].t() for k in ("mass", "volume", "mu", "lam")],  # stride (2, 2B)
    }
    for name, per in views.items():
        assert not any(t.is_contiguous() for t in per), name
        strided = dense[:4] + per + dense[8:]
        plain = dense[:4] + [t.contiguous() for t in per] + dense[8:]
        out_s = torch.ops.torchmpm.mpm_step_forward(*strided)
        out_p = torch.ops.torchmpm.mpm_step_forward(*plain)
        for a, b in zip(out_s, out_p):
            assert torch.equal(a, b), name
        grads = [torch.randn_like(t) for t in strided[:4]]
        g_s = torch.ops.torchmpm.mpm_step_backward(*_backward_args(strided, grads, [True] * 13))
        g_p = torch.ops.torchmpm.mpm_step_backward(*_backward_args(plain, grads, [True] * 13))
        for a, b in zip(g_s, g_p):
            assert a.is_contiguous() and torch.equal(a, b), name


@pytest.mark.parametrize("device", devices())
def test_material_inputs_of_any_strides_are_the_dense_ones(device):
    # plastic [B, N, 5] as one row expanded over the batch (what mpm_step passes for numbers and
    # [N] parameters, torchmpm/materials/step_args.py) or with a transposed inner layout, material_id
    # and Jp [N] expanded: the dense copies' bits, forward and backward, on the material path
    # (every model).
    inp = random_inputs(3, B=3, N=14, device=device, lo=0.35, hi=0.6, seed=10)
    kw = step_kwargs(3, grid=12)
    dense = _mixed_op_args(inp, kw)
    B, N = inp["x"].shape[:2]
    row = torch.tensor([0.3, 30.0, 0.025, 0.0075, 10.0], dtype=inp["x"].dtype, device=device)
    views = {"broadcast": row.expand(B, N, 5),
             "transposed": row.expand(B, N, 5).clone().transpose(0, 2).contiguous().transpose(0, 2)}
    at = 19  # plastic's place among the forward's arguments (material_id before it, Jp after)
    ids = (torch.arange(N, dtype=torch.int32) % len(MATERIALS)).to(device)
    Jp = torch.linspace(0.95, 1.0, N, dtype=inp["x"].dtype, device=device)
    for name, plastic in views.items():
        assert not plastic.is_contiguous(), name
        strided = dense[:at - 1] + [ids.expand(B, N), plastic, Jp.expand(B, N)]
        plain = dense[:at - 1] + [t.contiguous() for t in strided[at - 1:]]
        for a, b in zip(torch.ops.torchmpm.mpm_step_forward(*strided), torch.ops.torchmpm.mpm_step_forward(*plain)):
            assert torch.equal(a, b), name
        grads = [torch.randn_like(t) for t in strided[:4]]
        g_s = torch.ops.torchmpm.mpm_step_backward(*_backward_args(strided, grads, [True] * 13))
        g_p = torch.ops.torchmpm.mpm_step_backward(*_backward_args(plain, grads, [True] * 13))
        for a, b in zip(g_s, g_p):
            assert torch.equal(a, b), name


def test_mpm_step_with_shared_plastic_parameters_equals_per_element_copies_bitwise():
    # Numbers and [N] plastic parameters go to the op as one stacked row expanded; [B, N] copies
    # as the full stack: the same steps.
    B, N = 3, 30
    inp = random_inputs(2, B=B, N=N, lo=0.3, hi=0.7, seed=11)
    kw = step_kwargs(2, grid=12, dt=1e-3, bound=2, friction=0.5)
    del kw["material"]
    state = [inp[k] for k in ("x", "v", "C", "F")]
    params = {k: inp[k] for k in ("mass", "volume", "mu", "lam")}
    angle = 25.0 + 10 * torch.rand(N, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    shared = torchmpm.mpm_step(*state, **params, material="sand", friction_angle=angle, **kw)
    copies = torchmpm.mpm_step(*state, **params, material="sand", friction_angle=angle.expand(B, N).clone(), **kw)
    for a, b in zip(shared, copies):
        assert torch.equal(a, b)
    ids = torch.arange(N) % len(MATERIALS)
    Jp = torch.full((B, N), 0.98, dtype=torch.float64)
    mixed = dict(material=ids, Jp=Jp, **params, **kw)
    shared = torchmpm.mpm_step(*state, yield_stress=0.3, friction_angle=30.0, **mixed)
    full = lambda v: torch.full((B, N), v, dtype=torch.float64)  # noqa: E731
    copies = torchmpm.mpm_step(*state, yield_stress=full(0.3), friction_angle=full(30.0), **mixed)
    for a, b in zip(shared, copies):
        assert torch.equal(a, b)


def test_shared_inputs_reach_the_op_as_broadcast_views():
    # What keeps a batched step free of PyTorch's [B, N] copies (docs/benchmarks.md, "Threads under load";
    # measured before and after: git show 4eb5757:benchmarks/RESULTS.md, "Per-particle parameters without
    # PyTorch's copy"): numbers and [N] tensors stay stride-0 views over the batch,
    # shared plastic parameters are one stacked row, and the int32 ids are made once per ids tensor.
    from torchmpm.ops import validate
    from torchmpm.materials import step_args as _material_args

    B, N = 4, 6
    x = torch.rand(B, N, 2, dtype=torch.float64)
    for value in (0.5, torch.rand(N, dtype=torch.float64)):
        assert validate.per_particle("mass", value, x).stride(0) == 0
    assert validate.per_particle("mass", torch.rand(B, N, dtype=torch.float64), x).stride(0) == N
    shared = _material_args.normalize_materials("sand", x, validate.per_particle, friction_angle=30.0)
    assert shared.plastic(x).shape == (B, N, 5) and shared.plastic(x).stride(0) == 0
    own = _material_args.normalize_materials("sand", x, validate.per_particle,
                                             friction_angle=torch.full((B, N), 30.0, dtype=torch.float64))
    assert own.plastic(x).is_contiguous()
    ids = torch.arange(N) % len(MATERIALS)
    first = _material_args.normalize_materials(ids, x, validate.per_particle, yield_stress=0.3,
                                               friction_angle=30.0, Jp=torch.ones(N, dtype=torch.float64))
    again = _material_args.normalize_materials(ids, x, validate.per_particle, yield_stress=0.3,
                                               friction_angle=30.0, Jp=torch.ones(N, dtype=torch.float64))
    assert first.ids.dtype == torch.int32 and first.ids.shape == (B, N) and first.ids.stride(0) == 0
    assert first.ids.data_ptr() == again.ids.data_ptr()
    assert torch.equal(first.ids[2], ids.to(torch.int32))


def test_mpm_step_with_shared_parameters_equals_per_element_copies_bitwise():
    # [N] parameters (and numbers) reach the op as broadcast views; the values and the gradients
    # (summed over the batch by autograd) are those of [B, N] copies made by hand.
    B, N = 4, 30
    inp = random_inputs(2, B=B, N=N, lo=0.3, hi=0.7, seed=9)
    kw = step_kwargs(2, grid=12, dt=1e-3, bound=2, friction=0.5)
    shared = {k: inp[k].clone().requires_grad_() for k in ("mass", "volume", "mu", "lam")}
    copies = {k: inp[k].clone().requires_grad_() for k in ("mass", "volume", "mu", "lam")}
    state = [inp[k] for k in ("x", "v", "C", "F")]
    out_a = torchmpm.mpm_step(*state, actuation=inp["actuation"], **shared, **kw)
    out_b = torchmpm.mpm_step(*state, actuation=inp["actuation"],
                              **{k: t.expand(B, N).contiguous() for k, t in copies.items()}, **kw)
    for a, b in zip(out_a, out_b):
        assert torch.equal(a, b)
    sum((o * o).sum() for o in out_a).backward()
    sum((o * o).sum() for o in out_b).backward()
    for k in shared:
        assert torch.equal(shared[k].grad, copies[k].grad), k
    out_n = torchmpm.mpm_step(*state, actuation=inp["actuation"], mass=0.7, volume=0.7, mu=0.7, lam=0.7, **kw)
    full = torch.full((B, N), 0.7, dtype=torch.float64)
    out_f = torchmpm.mpm_step(*state, actuation=inp["actuation"], mass=full, volume=full, mu=full, lam=full, **kw)
    for a, b in zip(out_n, out_f):
        assert torch.equal(a, b)


def test_stale_extension_is_refused(monkeypatch):
    monkeypatch.setattr(build_config, "source_hash", lambda with_cuda, root=None: "0000000000000000")
    with pytest.raises(extension.ExtensionError,
                       match=r"(?s)torchmpm._C is stale.*pip install --no-build-isolation -e ."):
        extension.load()


def test_missing_extension_says_how_to_build(monkeypatch):
    import importlib

    real = importlib.import_module

    def fake(name, *a, **k):
        if name == "torchmpm._C":
            raise ImportError("No module named 'torchmpm._C'")
        return real(name, *a, **k)

    monkeypatch.setattr(importlib, "import_module", fake)
    with pytest.raises(extension.ExtensionError, match=r"(?s)not built.*pip install --no-build-isolation -e ."):
        extension.load()


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_elastic_step_carries_Jp_and_its_gradient_through_unchanged(device, dtype):
    # Off the return-map path Jp' = Jp: the forward copies Jp and the backward copies its cotangent
    # (csrc/step_host.h, copy_on_calling_thread), bitwise.
    inp = random_inputs(2, B=3, N=40, dtype=dtype, device=device, lo=0.3, hi=0.7, seed=5)
    Jp = torch.rand(3, 40, dtype=dtype, device=device).add(0.5).requires_grad_()
    out = torchmpm.mpm_step(inp["x"], inp["v"], inp["C"], inp["F"], mass=inp["mass"], volume=inp["volume"],
                            mu=inp["mu"], lam=inp["lam"], Jp=Jp,
                            **step_kwargs(2, grid=12, dt=1e-3, bound=2, friction=0.5, material="neo_hookean"))
    assert len(out) == 5 and torch.equal(out[4], Jp.detach())
    g = torch.randn(3, 40, dtype=dtype, device=device)
    assert torch.equal(torch.autograd.grad(out[4], Jp, g)[0], g)


def test_the_registered_schema_matches_the_op_wiring_by_name(monkeypatch):
    from torchmpm.ops import step_op

    step_op.check_schema()
    assert step_op.FORWARD_INPUTS[step_op._PLASTIC_AT] == "plastic" and step_op.FORWARD_INPUTS[step_op._JP_AT] == "Jp"
    monkeypatch.setattr(step_op, "FORWARD_INPUTS", step_op.FORWARD_INPUTS[:-1])
    with pytest.raises(extension.ExtensionError, match="mpm_step_forward takes"):
        step_op.check_schema()
