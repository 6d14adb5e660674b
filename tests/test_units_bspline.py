"""Quadratic B-spline weights (docs/physics.md step 1) against hand-computed values.

Reference: ``torchmpm.reference.bspline_weights``. Kernel: ``bspline_weights`` /
``bspline_dweight`` in ``csrc/include/torchmpm/stencil.h``, read out through the
op with a sticky floor that zeroes exactly the stencil nodes inside the wall.
"""
from fractions import Fraction as Q

import pytest
import torch

import torchmpm
from single_particle import DX, MID, STEPS, position, step_one

# w0 = (3/2 - fx)^2 / 2, w1 = 3/4 - (fx - 1)^2, w2 = (fx - 1/2)^2 / 2, by hand.
EXACT = {
    Q(1, 2): (Q(1, 2), Q(1, 2), Q(0)),
    Q(1): (Q(1, 8), Q(3, 4), Q(1, 8)),
    Q(5, 4): (Q(1, 32), Q(11, 16), Q(9, 32)),
    Q(149, 100): (Q(1, 20000), Q(5099, 10000), Q(9801, 20000)),
}
# d w / d fx: fx - 3/2, -2 (fx - 1), fx - 1/2.
EXACT_DERIVATIVE = {
    Q(1, 2): (Q(-1), Q(1), Q(0)),
    Q(1): (Q(-1, 2), Q(0), Q(1, 2)),
    Q(5, 4): (Q(-1, 4), Q(-1, 2), Q(3, 4)),
    Q(149, 100): (Q(-1, 100), Q(-49, 50), Q(99, 100)),
}


def test_hand_table_partitions_unity():
    for w in EXACT.values():
        assert sum(w) == 1
    for dw in EXACT_DERIVATIVE.values():
        assert sum(dw) == 0


@pytest.mark.parametrize("fx", sorted(EXACT), ids=lambda f: f"fx={float(f)}")
def test_reference_weights_exact(fx):
    w = torchmpm.reference.bspline_weights(torch.tensor([float(fx)], dtype=torch.float64))
    assert w.shape == (3, 1)
    want = torch.tensor([[float(q)] for q in EXACT[fx]], dtype=torch.float64)
    if fx.denominator in (1, 2, 4):  # dyadic fx: every operation is exact in binary
        assert torch.equal(w, want)
    torch.testing.assert_close(w, want, rtol=0, atol=1e-16)


def test_reference_weights_sum_to_one_and_derivative():
    fx = (0.5 + torch.rand(1000, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0)))
    fx.requires_grad_()
    w = torchmpm.reference.bspline_weights(fx)
    assert w.shape == (1000, 3, 3)
    torch.testing.assert_close(w.sum(-2), torch.ones_like(fx), rtol=0, atol=4.5e-16)  # 2 ulp
    assert bool((w >= 0).all())
    f = fx.detach()
    hand = (f - 1.5, -2.0 * (f - 1.0), f - 0.5)
    for o in range(3):
        (g,) = torch.autograd.grad(w[:, o].sum(), fx, retain_graph=True)
        torch.testing.assert_close(g, hand[o], rtol=0, atol=1e-15)


def _floor_readout(step, dim, fx, wall_nodes):
    """v'_y and d v'_y / d x_y of a particle falling at unit speed onto a sticky floor.

    The particle's stencil base on axis 1 is node 2 (the floor layer is nodes
    < bound); the other axes sit at a node (fx = 1, weights sum to 1 exactly).
    A sticky wall zeroes the grid velocity of the ``wall_nodes`` lowest stencil
    rows and leaves the others at v, so v'_y = -(sum of the other rows' weights).
    """
    cells = [MID] * dim
    cells[1] = 2 + float(fx)
    x = position(cells).requires_grad_()
    v = torch.zeros(dim, dtype=torch.float64)
    v[1] = -1.0
    _, v1, _, _ = step_one(step, x, v, bound=2 + wall_nodes, friction=float("inf"))
    (gx,) = torch.autograd.grad(v1[1], x)
    return v1, gx


@pytest.mark.parametrize("step", ["kernel", "reference"])
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("fx", sorted(EXACT), ids=lambda f: f"fx={float(f)}")
def test_weights_through_the_step(step, dim, fx):
    w0, w1, w2 = (float(q) for q in EXACT[fx])
    dw0, dw1, dw2 = (float(q) for q in EXACT_DERIVATIVE[fx])
    # one row in the wall: v'_y = -(w1 + w2); two rows: v'_y = -w2.
    for rows, want, dwant in ((1, w1 + w2, dw1 + dw2), (2, w2, dw2)):
        v1, gx = _floor_readout(STEPS[step], dim, fx, rows)
        torch.testing.assert_close(v1[1], torch.tensor(-want, dtype=torch.float64), rtol=0, atol=1e-15)
        assert bool((v1[torch.arange(dim) != 1] == 0).all())
        # d v'_y / d x_y = -(d want / d fx) / dx; the other axes' weights sum to 1 whatever x.
        torch.testing.assert_close(gx[1], torch.tensor(-dwant / DX, dtype=torch.float64), rtol=0, atol=1e-12)
        torch.testing.assert_close(gx[torch.arange(dim) != 1], torch.zeros(dim - 1, dtype=torch.float64),
                                   rtol=0, atol=1e-12)
