"""Each material's first Piola-Kirchhoff stress (docs/physics.md "Material models") at
hand-computable F, and its vector-Jacobian product.

Reference: ``torchmpm.reference.pk1`` (autograd differentiates it). Kernel:
``pk1`` / ``pk1_vjp`` in ``csrc/include/torchmpm/materials.h``, through the op:
one particle at rest gives C' = C - P F^T (single_particle.py), so the
kernel's stress is read from C' and its VJP from d<W, C'>/d(F, mu, lam).
"""
import math

import pytest
import torch

import torchmpm
from helpers import MATERIALS
from single_particle import MID, position, step_one

MU, LAM = 3.0, 2.0
LN2 = math.log(2.0)
S = 0.3  # shear


def _d(*xs):
    return torch.diag(torch.tensor(xs, dtype=torch.float64))


def _shear():
    return torch.tensor([[1.0, S], [0.0, 1.0]], dtype=torch.float64)


def _rot(angle=0.4):
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, -s], [s, c]], dtype=torch.float64)


def hand_cases(material: str):
    """(name, F, P) with P derived by hand from docs/physics.md's formulas, mu = 3, lam = 2.

    Neo-Hookean P = mu (F - F^-T) + lam ln J F^-T; fixed corotated
    P = 2 mu (F - R) + lam (J - 1) J F^-T; linear P = mu (F + F^T - 2I) + lam tr(F - I) I.
    """
    mu, lam = MU, LAM
    if material == "neo_hookean":
        # F = diag(2, 1): J = 2, F^-T = diag(1/2, 1)
        yield "diag(2,1)", _d(2, 1), _d(1.5 * mu + 0.5 * lam * LN2, lam * LN2)
        yield "diag(2,1,1)", _d(2, 1, 1), _d(1.5 * mu + 0.5 * lam * LN2, lam * LN2, lam * LN2)
        # J = 1, F^-T = [[1, 0], [-s, 1]]
        yield "shear", _shear(), mu * torch.tensor([[0.0, S], [S, 0.0]], dtype=torch.float64)
        # frame indifference: P(Q F) = Q P(F)
        yield "rotated diag(2,1)", _rot() @ _d(2, 1), _rot() @ _d(1.5 * mu + 0.5 * lam * LN2, lam * LN2)
    elif material == "fixed_corotated":
        # R = I, J F^-T = cof F = diag(1, 2)
        yield "diag(2,1)", _d(2, 1), _d(2 * mu + lam, 2 * lam)
        yield "diag(2,1,1)", _d(2, 1, 1), _d(2 * mu + lam, 2 * lam, 2 * lam)
        yield "rotated diag(2,1)", _rot() @ _d(2, 1), _rot() @ _d(2 * mu + lam, 2 * lam)
        # det F < 0: R = I (the flipped direction has the smallest singular value),
        # J = -2, cof F = diag(2, -1)
        yield "diag(-1,2)", _d(-1, 2), _d(-4 * mu - 6 * lam, 2 * mu + 3 * lam)
        # J = -6, cof F = diag(6, -3, -2)
        yield "diag(-1,2,3)", _d(-1, 2, 3), _d(-4 * mu - 42 * lam, 2 * mu + 21 * lam, 4 * mu + 14 * lam)
    else:
        yield "diag(2,1)", _d(2, 1), _d(2 * mu + lam, lam)
        yield "diag(2,1,1)", _d(2, 1, 1), _d(2 * mu + lam, lam, lam)
        yield "shear", _shear(), mu * torch.tensor([[0.0, S], [S, 0.0]], dtype=torch.float64)
        yield "diag(-1,2)", _d(-1, 2), _d(-4 * mu - lam, 2 * mu - lam)


def _kernel_C(F, material, mu=MU, lam=LAM, C=None):
    _, _, C1, _ = step_one(torchmpm.mpm_step, position([MID] * F.shape[-1]), C=C, F=F, mu=mu, lam=lam,
                           material=material)
    return C1


@pytest.mark.parametrize("material", MATERIALS)
def test_reference_stress_hand_cases(material):
    for name, F, P in hand_cases(material):
        mu = torch.tensor(MU, dtype=torch.float64)
        lam = torch.tensor(LAM, dtype=torch.float64)
        got = torchmpm.reference.pk1(material, F, mu, lam)
        torch.testing.assert_close(got, P, rtol=0, atol=1e-13, msg=name)


@pytest.mark.parametrize("material", MATERIALS)
def test_kernel_stress_hand_cases(material):
    for name, F, P in hand_cases(material):
        C = 0.25 * torch.ones_like(F)
        torch.testing.assert_close(_kernel_C(F, material, C=C), C - P @ F.mT, rtol=0, atol=1e-12, msg=name)


def _random_F(dim, seed, inverted=False):
    g = torch.Generator().manual_seed(seed)
    F = torch.eye(dim, dtype=torch.float64) + 0.3 * torch.randn(dim, dim, generator=g, dtype=torch.float64)
    if (torch.linalg.det(F) < 0) != inverted:
        F[0] *= -1
    return F


def _vjp_cases():
    for material in MATERIALS:
        for dim in (2, 3):
            yield material, dim, False
            if material != "neo_hookean":  # neo-Hookean needs J > 0
                yield material, dim, True


VJP_CASES = list(_vjp_cases())
VJP_IDS = [f"{m}-{d}d{'-inverted' if inv else ''}" for m, d, inv in VJP_CASES]


@pytest.mark.parametrize("material,dim,inverted", VJP_CASES, ids=VJP_IDS)
def test_reference_stress_gradient_against_finite_differences(material, dim, inverted):
    F = _random_F(dim, seed=dim, inverted=inverted).requires_grad_()
    mu = torch.tensor(MU, dtype=torch.float64, requires_grad=True)
    lam = torch.tensor(LAM, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda *a: torchmpm.reference.pk1(material, *a), (F, mu, lam), eps=1e-6,
                                    atol=1e-7, rtol=1e-6)


@pytest.mark.parametrize("material,dim,inverted", VJP_CASES, ids=VJP_IDS)
def test_kernel_stress_vjp(material, dim, inverted):
    F0 = _random_F(dim, seed=20 + dim, inverted=inverted)
    W = torch.randn(dim, dim, dtype=torch.float64, generator=torch.Generator().manual_seed(dim))

    def leaves():
        return (F0.clone().requires_grad_(), torch.tensor([MU], dtype=torch.float64, requires_grad=True),
                torch.tensor([LAM], dtype=torch.float64, requires_grad=True))

    # the kernel's VJP (pk1_vjp) of <W, C'> = -<W, P F^T> + const
    F, mu, lam = leaves()
    got = torch.autograd.grad((W * _kernel_C(F, material, mu, lam)).sum(), (F, mu, lam))
    # autograd through the reference formula
    F, mu, lam = leaves()
    want = torch.autograd.grad(-(W * (torchmpm.reference.pk1(material, F, mu, lam) @ F.mT)).sum(), (F, mu, lam))
    for name, a, b in zip(("F", "mu", "lam"), got, want):
        torch.testing.assert_close(a, b, rtol=1e-11, atol=1e-11, msg=name)
    # float64 central differences of the kernel's forward
    assert torch.autograd.gradcheck(lambda *a: _kernel_C(a[0], material, a[1], a[2]), leaves(), eps=1e-6,
                                    atol=1e-7, rtol=1e-6)
