"""Whole steps of a single particle whose outcome is known by hand (docs/physics.md steps 1-7),
for the compiled kernels and the reference.

With one particle the grid velocity at a stencil node i is v + G dpos_i / m + dt g
(docs/physics.md steps 3-5), and the quadratic B-spline's moments
sum N = 1, sum N dpos = 0, sum N dpos dpos^T = dx^2 / 4 I give
v' = v + dt g, C' = G / m, F' = (I + dt C') F, x' = x + dt v'.
"""
import pytest
import torch

from helpers import MATERIALS
from single_particle import DT, MID, STEPS, position, step_one

G2 = (0.0, -8.0)  # dt g = -1/128: exact in binary
G3 = (2.0, -8.0, 4.0)


@pytest.mark.parametrize("step", ["kernel", "reference"])
@pytest.mark.parametrize("material", MATERIALS)
@pytest.mark.parametrize("dim", [2, 3])
def test_at_rest_in_free_space_falls_by_dt_g_exactly(step, material, dim):
    # At a node (weights 1/8, 3/4, 1/8 exact in binary), F = I (no stress), v = 0:
    # every stencil node gets v_i = dt g exactly, so v' = dt g, C' = 0, F' = F bit for bit.
    g = G2 if dim == 2 else G3
    x = position([MID] * dim)
    x1, v1, C1, F1 = step_one(STEPS[step], x, gravity=g, material=material)
    dtg = DT * torch.tensor(g, dtype=torch.float64)
    assert torch.equal(v1, dtg)
    assert torch.equal(C1, torch.zeros(dim, dim, dtype=torch.float64))
    assert torch.equal(F1, torch.eye(dim, dtype=torch.float64))
    assert torch.equal(x1, x + DT * dtg)


@pytest.mark.parametrize("step", ["kernel", "reference"])
@pytest.mark.parametrize("dim", [2, 3])
def test_affine_motion_is_kept(step, dim):
    # Anywhere in a cell (fx not dyadic), F = I: G = m C, so C' = C (APIC keeps an
    # affine velocity field exactly, up to rounding), v' = v + dt g, F' = I + dt C.
    gen = torch.Generator().manual_seed(dim)
    g = G2 if dim == 2 else G3
    for _ in range(5):
        x = position((MID + torch.rand(dim, generator=gen, dtype=torch.float64)).tolist())
        v = torch.randn(dim, generator=gen, dtype=torch.float64)
        C = torch.randn(dim, dim, generator=gen, dtype=torch.float64)
        x1, v1, C1, F1 = step_one(STEPS[step], x, v, C, gravity=g)
        want_v = v + DT * torch.tensor(g, dtype=torch.float64)
        torch.testing.assert_close(v1, want_v, rtol=0, atol=1e-14)
        torch.testing.assert_close(C1, C, rtol=0, atol=1e-13)
        torch.testing.assert_close(F1, torch.eye(dim, dtype=torch.float64) + DT * C, rtol=0, atol=1e-15)
        torch.testing.assert_close(x1, x + DT * want_v, rtol=0, atol=1e-15)


@pytest.mark.parametrize("step", ["kernel", "reference"])
@pytest.mark.parametrize("dim", [2, 3])
def test_stressed_particle(step, dim):
    # Linear material, F = I + E with E symmetric: P = 2 mu E + lam tr(E) I; with
    # single_particle's constants C' = C - P F^T and F' = (I + dt C') F.
    gen = torch.Generator().manual_seed(10 + dim)
    A = 0.1 * torch.randn(dim, dim, generator=gen, dtype=torch.float64)
    E = A + A.mT
    F = torch.eye(dim, dtype=torch.float64) + E
    C = torch.randn(dim, dim, generator=gen, dtype=torch.float64)
    mu, lam = 3.0, 2.0
    P = 2 * mu * E + lam * torch.trace(E) * torch.eye(dim, dtype=torch.float64)
    x = position((MID + torch.rand(dim, generator=gen, dtype=torch.float64)).tolist())
    x1, v1, C1, F1 = step_one(STEPS[step], x, C=C, F=F, mu=mu, lam=lam, material="linear")
    want_C = C - P @ F.mT
    torch.testing.assert_close(C1, want_C, rtol=0, atol=1e-13)
    torch.testing.assert_close(v1, torch.zeros(dim, dtype=torch.float64), rtol=0, atol=1e-14)
    torch.testing.assert_close(F1, (torch.eye(dim, dtype=torch.float64) + DT * want_C) @ F, rtol=0, atol=1e-15)
