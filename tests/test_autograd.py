"""The step's autograd lives on the op: every path into the graph is right or raises.

Covers the raw op with inputs that require grad, the public mpm_step, double
backward (raises), torch.compile (fullgraph, same numbers as eager, also a
compiled rollout with a controller) and opcheck of every material in 2D and 3D.
"""
import pytest
import torch

import torchmpm
from torchmpm.materials import MATERIAL_IDS
from helpers import MATERIALS, random_inputs, step_kwargs

PARAMS = ("mass", "volume", "mu", "lam")


def _leaves(inp):
    return {k: (None if t is None else t.clone().requires_grad_()) for k, t in inp.items()}


def _op_args(inp, kw):
    B, N, dim = inp["x"].shape
    per = [inp[k].expand(B, N) if inp[k].dim() == 1 else inp[k] for k in PARAMS]
    return [inp["x"], inp["v"], inp["C"], inp["F"], *per, inp["actuation"], kw["dx"], kw["dt"],
            [kw["grid_res"]] * dim, list(kw["gravity"]), kw["bound"], kw["friction"], MATERIAL_IDS[kw["material"]]]


def _public(inp, kw):
    return torchmpm.mpm_step(inp["x"], inp["v"], inp["C"], inp["F"], mass=inp["mass"], volume=inp["volume"],
                             mu=inp["mu"], lam=inp["lam"], actuation=inp["actuation"], **kw)


def _loss(out):
    return sum((o * torch.linspace(-1, 1, o.numel(), dtype=o.dtype).view(o.shape)).sum() for o in out)


@pytest.mark.parametrize("dim", [2, 3])
def test_raw_op_gradients_equal_mpm_step(dim):
    inp = random_inputs(dim, N=12, lo=0.35, hi=0.6)
    for k in PARAMS:
        inp[k] = inp[k].expand(2, -1).contiguous()
    kw = step_kwargs(dim, grid=12, friction=0.5)
    a, b = _leaves(inp), _leaves(inp)
    _loss(torch.ops.torchmpm.mpm_step_forward(*_op_args(a, kw))).backward()
    _loss(_public(b, kw)).backward()
    for k in inp:
        assert a[k].grad is not None, f"raw op dropped the gradient of {k}"
        assert torch.equal(a[k].grad, b[k].grad), k


def test_raw_op_gradcheck():
    inp = random_inputs(2, N=6, lo=0.35, hi=0.6)
    for k in PARAMS:
        inp[k] = inp[k].expand(2, -1).contiguous()
    kw = step_kwargs(2, grid=12, friction=0.5)
    names = ["x", "v", "C", "F", *PARAMS, "actuation"]
    tensors = [inp[k].clone().requires_grad_() for k in names]
    scalars = _op_args(inp, kw)[len(names):]
    assert torch.autograd.gradcheck(lambda *t: torch.ops.torchmpm.mpm_step_forward(*t, *scalars), tensors)


def test_double_backward_raises():
    inp = _leaves(random_inputs(2, N=10, lo=0.35, hi=0.6))
    kw = step_kwargs(2, grid=12)
    loss = _loss(_public(inp, kw))
    (gx,) = torch.autograd.grad(loss, inp["x"], create_graph=True)
    assert gx.requires_grad  # the graph of the gradient exists ...
    with pytest.raises(RuntimeError, match="no second derivative"):
        gx.pow(2).sum().backward()  # ... and differentiating it raises, never returns zeros


def test_first_order_grad_with_create_graph_is_still_right():
    base = random_inputs(2, N=10, lo=0.35, hi=0.6)
    kw = step_kwargs(2, grid=12)
    a, b = _leaves(base), _leaves(base)
    (g1,) = torch.autograd.grad(_loss(_public(a, kw)), a["v"], create_graph=True)
    (g2,) = torch.autograd.grad(_loss(_public(b, kw)), b["v"])
    assert torch.equal(g1.detach(), g2)


def test_backward_op_called_directly_with_grad_raises_on_differentiation():
    inp = random_inputs(2, N=8, lo=0.35, hi=0.6)
    for k in PARAMS:
        inp[k] = inp[k].expand(2, -1).contiguous()
    args = _op_args(inp, step_kwargs(2, grid=12))
    cot = [torch.randn_like(t).requires_grad_() for t in args[:4]]
    out = torch.ops.torchmpm.mpm_step_backward(*cot, *args, None, None, None, None, None, None, None,
                                               [True] * 9 + [False] * 4)
    with pytest.raises(RuntimeError, match="no second derivative"):
        out[0].sum().backward()


@pytest.mark.parametrize("material", MATERIALS)
@pytest.mark.parametrize("dim", [2, 3])
def test_opcheck_every_material_with_grad(material, dim):
    inp = random_inputs(dim, N=8, lo=0.35, hi=0.6)
    for k in PARAMS:
        inp[k] = inp[k].expand(2, -1).contiguous()
    inp = _leaves(inp)
    kw = step_kwargs(dim, grid=12, material=material, friction=0.5)
    # opcheck runs the schema, fake-kernel, autograd-registration and AOT-dispatch checks.
    torch.library.opcheck(torch.ops.torchmpm.mpm_step_forward.default, _op_args(inp, kw))


def test_fake_kernel_checks_shapes():
    from torch._subclasses.fake_tensor import FakeTensorMode

    inp = random_inputs(2, N=8, lo=0.35, hi=0.6)
    for k in PARAMS:
        inp[k] = inp[k].expand(2, -1).contiguous()
    args = _op_args(inp, step_kwargs(2, grid=12))
    with FakeTensorMode() as mode:
        fake = [mode.from_tensor(a) if isinstance(a, torch.Tensor) else a for a in args]
        out = torch.ops.torchmpm.mpm_step_forward(*fake)
        assert [tuple(o.shape) for o in out] == [(2, 8, 2), (2, 8, 2), (2, 8, 2, 2), (2, 8, 2, 2), (0,), (0,), (0,)]
        bad = list(fake)
        bad[4] = mode.from_tensor(torch.ones(2, 7, dtype=torch.float64))  # mass of the wrong length
        with pytest.raises(Exception, match=r"mass must have shape \[2, 8\]"):
            torch.ops.torchmpm.mpm_step_forward(*bad)
        bad = list(fake)
        bad[11] = [12, 12, 12]  # grid_res of the wrong length
        with pytest.raises(Exception, match="grid_res must have 2 entries"):
            torch.ops.torchmpm.mpm_step_forward(*bad)


@pytest.fixture
def fresh_dynamo():
    torch._dynamo.reset()
    yield
    torch._dynamo.reset()


def test_compiled_step_fullgraph_matches_eager(fresh_dynamo):
    base = random_inputs(3, N=16, lo=0.35, hi=0.6)
    kw = step_kwargs(3, grid=12, friction=0.5)

    def f(x, v, C, F, mu, actuation):
        return torchmpm.mpm_step(x, v, C, F, mass=base["mass"], volume=base["volume"], mu=mu, lam=base["lam"],
                                 actuation=actuation, **kw)

    compiled = torch.compile(f, fullgraph=True)
    names = ("x", "v", "C", "F", "mu", "actuation")
    a, b = _leaves(base), _leaves(base)
    out_c = compiled(*(a[k] for k in names))
    out_e = f(*(b[k] for k in names))
    for oc, oe in zip(out_c, out_e):
        torch.testing.assert_close(oc, oe, rtol=0, atol=0)
    _loss(out_c).backward()
    _loss(out_e).backward()
    for k in names:
        torch.testing.assert_close(a[k].grad, b[k].grad, rtol=1e-12, atol=1e-12)


def test_compiled_rollout_with_controller_matches_eager(fresh_dynamo):
    torch.manual_seed(0)
    dim, N, steps = 2, 24, 4
    base = random_inputs(dim, B=2, N=N, lo=0.4, hi=0.6, actuation=False, speed=0.1)
    kw = step_kwargs(dim, grid=16, dt=1e-3, friction=0.5)
    ctrl = torch.nn.Sequential(torch.nn.Linear(2 * dim, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1)).double()
    fiber = torch.tensor([0.0, 1.0], dtype=torch.float64)
    basis = fiber[:, None] * fiber[None, :]

    def rollout(x, v, C, F):
        for t in range(steps):
            obs = torch.cat((x.mean(1), v.mean(1)), -1)         # [B, 2 dim]
            a = torch.tanh(ctrl(obs))                          # [B, 1]
            act = 5.0 * a[:, :, None, None] * basis             # [B, 1, dim, dim], all particles one group
            act = act.expand(-1, N, -1, -1).contiguous()
            x, v, C, F = torchmpm.mpm_step(x, v, C, F, mass=base["mass"], volume=base["volume"], mu=base["mu"],
                                           lam=base["lam"], actuation=act, **kw)
        return x[..., 0].mean()

    state = [base[k] for k in ("x", "v", "C", "F")]
    eager = rollout(*state)
    ge = torch.autograd.grad(eager, list(ctrl.parameters()))
    compiled = torch.compile(rollout, fullgraph=True)
    comp = compiled(*state)
    gc = torch.autograd.grad(comp, list(ctrl.parameters()))
    torch.testing.assert_close(comp, eager, rtol=1e-12, atol=1e-14)
    for a, b in zip(gc, ge):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-14)
