"""The compiled actuation-stress op (csrc/cpu/actuation_cpu.cpp) against its reference.

``torchmpm.ops.actuation_op.actuation_stress`` runs ``torch.ops.torchmpm.actuation_stress``
on the CPU and :func:`torchmpm.reference.actuation.actuation_stress` (ATen operations,
the reference) elsewhere. Checked here: values and both gradients against the
reference, float64 gradcheck and gradgradcheck (a double backward takes the
reference path), bitwise batch and thread invariance, the raw op's registered
autograd, and the errors for bad input.
"""
import pytest
import torch

from helpers import across_thread_counts
from torchmpm.ops import actuation_op
from torchmpm.ops.actuation_op import actuation_stress
from torchmpm.actuation import pad_channels
from torchmpm.reference.actuation import actuation_stress as actuation_stress_aten

pytestmark = pytest.mark.skipif(not actuation_op.available(), reason="the compiled extension is not built")

CASES = [(2, 1, 3, 50, 4), (3, 3, 2, 40, 5), (2, 2, 1, 7, 1), (3, 1, 4, 9000, 3)]  # dim, m, B, N, n_act


def _inputs(dim, m, B, N, n_act, dtype, seed=0):
    gen = torch.Generator().manual_seed(seed)
    a = torch.randn(B, n_act, generator=gen, dtype=dtype).requires_grad_()
    channel = pad_channels(torch.randint(-1, n_act, (N, m), generator=gen), n_act)
    basis = torch.randn(N, m, dim, dim, generator=gen, dtype=dtype).requires_grad_()
    return a, channel, basis


def _is_op(S: torch.Tensor) -> bool:
    return S.grad_fn is not None and type(S.grad_fn).__name__.startswith("_ActuationStress")


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("strength", [1.0, 2.5])
def test_op_matches_the_reference(case, dtype, strength):
    a, channel, basis = _inputs(*case, dtype)
    S = actuation_stress(a, channel, basis, strength)
    assert _is_op(S), f"the CPU path did not take the compiled op: {S.grad_fn}"
    R = actuation_stress_aten(a, channel, basis, strength)
    g = torch.randn(S.shape, generator=torch.Generator().manual_seed(1), dtype=dtype)
    got = torch.autograd.grad(S, (a, basis), g)
    want = torch.autograd.grad(R, (a, basis), g)
    # float32: sums of up to N terms in another order (and fused multiply-adds) than ATen's.
    rtol = 2e-4 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(S, R, rtol=rtol, atol=rtol * float(R.detach().abs().max()))
    for name, x, y in zip(("activation", "basis"), got, want):
        torch.testing.assert_close(x, y, rtol=rtol, atol=rtol * float(y.abs().max()), msg=lambda m: f"grad {name}: {m}")
    assert got[0].abs().max() > 0 and got[1].abs().max() > 0  # the comparison is not of zeros


def test_one_slot_unit_strength_is_bitwise_the_reference():
    """The walkers' case (one slot, strength 1): a single product per entry, the same bits as ATen's."""
    a, channel, basis = _inputs(2, 1, 3, 200, 4, torch.float32)
    assert torch.equal(actuation_stress(a, channel, basis, 1.0), actuation_stress_aten(a, channel, basis, 1.0))


@pytest.mark.parametrize("case", CASES[:3])
def test_gradcheck_and_double_backward(case):
    a, channel, basis = _inputs(*case, torch.float64)
    fn = lambda a, b: actuation_stress(a, channel, b, 1.7)  # noqa: E731
    assert _is_op(fn(a, basis))
    assert torch.autograd.gradcheck(fn, (a, basis))
    assert torch.autograd.gradgradcheck(fn, (a, basis))


def test_only_the_gradients_asked_for():
    a, channel, basis = _inputs(2, 2, 2, 30, 3, torch.float64)
    basis = basis.detach()
    S = actuation_stress(a, channel, basis, 1.0)
    assert _is_op(S)
    (ga,) = torch.autograd.grad(S.sum(), (a,))
    torch.testing.assert_close(ga, torch.autograd.grad(actuation_stress_aten(a, channel, basis).sum(), (a,))[0],
                               rtol=1e-12, atol=1e-12)
    with torch.no_grad():
        assert actuation_stress(a, channel, basis).grad_fn is None


def test_each_batch_element_and_thread_count_gives_the_same_bits():
    a, channel, basis = _inputs(2, 2, 5, 9000, 4, torch.float32)
    g = torch.randn(5, 9000, 2, 2, generator=torch.Generator().manual_seed(3))

    def run(a_rows, g_rows):
        a_ = a_rows.detach().requires_grad_()
        S = actuation_stress(a_, channel, basis.detach(), 1.3)
        (ga,) = torch.autograd.grad(S, (a_,), g_rows)
        return S, ga

    whole = run(a, g)
    for b in range(5):
        S_b, ga_b = run(a[b:b + 1], g[b:b + 1])
        assert torch.equal(S_b, whole[0][b:b + 1]) and torch.equal(ga_b, whole[1][b:b + 1]), f"element {b}"
    for S, ga in across_thread_counts(lambda: run(a, g)):
        assert torch.equal(S, whole[0]) and torch.equal(ga, whole[1])


def test_raw_op_is_differentiable():
    a, channel, basis = _inputs(3, 2, 2, 20, 3, torch.float64)
    S = torch.ops.torchmpm.actuation_stress(a, channel, basis, 0.5)
    R = actuation_stress_aten(a, channel, basis, 0.5)
    torch.testing.assert_close(S, R, rtol=1e-12, atol=1e-12)
    for x, y in zip(torch.autograd.grad(S.square().sum(), (a, basis)), torch.autograd.grad(R.square().sum(), (a, basis))):
        torch.testing.assert_close(x, y, rtol=1e-12, atol=1e-12)
    assert torch.autograd.gradcheck(lambda a, b: torch.ops.torchmpm.actuation_stress(a, channel, b, 0.5), (a, basis))


def test_a_tensor_strength_keeps_its_gradient():
    a, channel, basis = _inputs(2, 1, 2, 10, 2, torch.float64)
    strength = torch.tensor(1.5, dtype=torch.float64, requires_grad=True)
    (gs,) = torch.autograd.grad(actuation_stress(a, channel, basis, strength).sum(), (strength,))
    torch.testing.assert_close(gs, actuation_stress(a, channel, basis, 1.0).sum().detach())


@pytest.mark.parametrize("bad, match", [
    (lambda a, ch, b: (a, ch.clone().fill_(7), b), r"channel\[0, 0\] = 7 is outside \[0, n_actuators\] = \[0, 3\]"),
    (lambda a, ch, b: (a, torch.where(ch == ch[4, 1], -1, ch), b), r"channel\[\d+, \d\] = -1 is outside"),
    (lambda a, ch, b: (a, ch.int(), b), "channel must be int64, got Int"),
    (lambda a, ch, b: (a, ch, b[:, :1]), r"basis must have shape \[N, m, dim, dim\] = \[6, 2, dim, dim\]"),
    (lambda a, ch, b: (a, ch, b.float()), "basis has dtype Float but activation has Double"),
    (lambda a, ch, b: (a[0], ch, b), r"activation must have shape \[B, n_actuators\], got \[3\]"),
    (lambda a, ch, b: (a.long(), ch, b.long()), "activation must be float32 or float64, got Long"),
])
def test_bad_input_names_the_argument(bad, match):
    a, channel, basis = _inputs(2, 2, 2, 6, 3, torch.float64)
    args = bad(a.detach(), channel, basis.detach())
    with pytest.raises((ValueError, TypeError, RuntimeError), match=match):
        torch.ops.torchmpm.actuation_stress(*args, 1.0)


def test_backward_checks_the_cotangent():
    a, channel, basis = _inputs(2, 1, 2, 6, 3, torch.float64)
    with pytest.raises(ValueError, match=r"grad_stress must have shape \[2, 6, 2, 2\], got \[2, 6, 2, 3\]"):
        torch.ops.torchmpm.actuation_stress_backward(torch.zeros(2, 6, 2, 3, dtype=torch.float64), a.detach(),
                                                     channel, basis.detach(), 1.0, [True, False])


@pytest.mark.parametrize("case", CASES[:2])
def test_opcheck(case):
    """Schema, fake kernels, the registered autograd and AOT dispatch of both ops (torch.library.opcheck)."""
    a, channel, basis = _inputs(*case, torch.float64)
    torch.library.opcheck(torch.ops.torchmpm.actuation_stress.default, (a, channel, basis, 1.5))
    g = torch.randn(a.shape[0], basis.shape[0], *basis.shape[2:], dtype=torch.float64)
    torch.library.opcheck(torch.ops.torchmpm.actuation_stress_backward.default,
                          (g, a.detach(), channel, basis.detach(), 1.5, [True, True]))
