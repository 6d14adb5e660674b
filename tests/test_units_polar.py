"""The polar rotation R of F = R S (det R = +1) against an SVD and hand values,
including det F < 0 (docs/physics.md: flip the singular vectors of the smallest
singular value, so that R is the proper rotation closest to F).

Reference: ``torchmpm.reference.polar_rotation``. Kernel: ``polar_rotation`` in
``csrc/include/torchmpm/polar.h``, through the op: fixed corotated with
lam = 0 gives P = 2 mu (F - R), and a single particle's C' = C - P F^T
(single_particle.py).
"""
import math

import pytest
import torch

import torchmpm
from single_particle import MID, position, step_one


def svd_rotation(F: torch.Tensor) -> torch.Tensor:
    """R = U diag(1, .., det(U V^T)) V^T from ``torch.linalg.svd`` (singular values descending)."""
    U, _, Vh = torch.linalg.svd(F)
    d = torch.ones(F.shape[:-1], dtype=F.dtype)
    d[..., -1] = torch.linalg.det(U @ Vh)
    return U @ torch.diag_embed(d) @ Vh


def _rotation(dim: int, angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    if dim == 2:
        return torch.tensor([[c, -s], [s, c]], dtype=torch.float64)
    # about the axis (1, 2, 2) / 3 (Rodrigues)
    k = torch.tensor([1.0, 2.0, 2.0], dtype=torch.float64) / 3
    K = torch.tensor([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]], dtype=torch.float64)
    return torch.eye(3, dtype=torch.float64) + s * K + (1 - c) * K @ K


def hand_cases(dim: int):
    """(name, F, R) with R derived by hand.

    diag(-1, 2(, 3)): tr(R^T F) over rotations is largest at R = I (flip the
    direction of the smallest singular value 1). diag(-3, 1(, 2)): the smallest
    singular value is 1 on e_y; flipping it leaves the reflection diag(-1, 1(, 1))
    times diag(1, -1(, 1)), i.e. R = diag(-1, -1(, 1)) (tr(R^T F) = 4 in 3D; 2D: -I).
    Q D with Q a rotation and D = diag(2, 3(, 4)) > 0: R = Q.
    """
    Q = _rotation(dim, 0.7)
    D = torch.diag(torch.tensor([2.0, 3.0, 4.0][:dim], dtype=torch.float64))
    yield "rotated_stretch", Q @ D, Q
    yield "rotation", Q, Q
    yield "identity", torch.eye(dim, dtype=torch.float64), torch.eye(dim, dtype=torch.float64)
    yield "inverted_smallest", torch.diag(torch.tensor([-1.0, 2.0, 3.0][:dim], dtype=torch.float64)), \
        torch.eye(dim, dtype=torch.float64)
    yield "inverted_largest", torch.diag(torch.tensor([-3.0, 1.0, 2.0][:dim], dtype=torch.float64)), \
        torch.diag(torch.tensor([-1.0, -1.0, 1.0][:dim], dtype=torch.float64))
    # the same reflection seen from a rotated frame: R = Q diag(-1, -1(, 1)) Q^T
    Fi = torch.diag(torch.tensor([-3.0, 1.0, 2.0][:dim], dtype=torch.float64))
    Ri = torch.diag(torch.tensor([-1.0, -1.0, 1.0][:dim], dtype=torch.float64))
    yield "inverted_rotated", Q @ Fi @ Q.mT, Q @ Ri @ Q.mT


def random_F(dim: int, n: int, inverted: bool, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    F = torch.eye(dim, dtype=torch.float64) + 0.6 * torch.randn(n, dim, dim, generator=g, dtype=torch.float64)
    det = torch.linalg.det(F)
    flip = (det > 0) if inverted else (det < 0)
    F[flip, 0] *= -1  # negate a row: det changes sign
    return F


@pytest.mark.parametrize("dim", [2, 3])
def test_svd_rotation_convention_on_hand_cases(dim):
    # the test's own oracle agrees with the hand values
    for name, F, R in hand_cases(dim):
        torch.testing.assert_close(svd_rotation(F), R, rtol=0, atol=1e-14, msg=name)


@pytest.mark.parametrize("dim", [2, 3])
def test_reference_hand_cases(dim):
    for name, F, R in hand_cases(dim):
        got = torchmpm.reference.polar_rotation(F)
        torch.testing.assert_close(got, R, rtol=0, atol=1e-14, msg=name)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("inverted", [False, True])
def test_reference_matches_svd(dim, inverted):
    F = random_F(dim, 200, inverted, seed=dim + 10 * inverted)
    R = torchmpm.reference.polar_rotation(F)
    eye = torch.eye(dim, dtype=torch.float64).expand_as(R)
    torch.testing.assert_close(R.mT @ R, eye, rtol=0, atol=1e-13)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(200, dtype=torch.float64), rtol=0, atol=1e-13)
    torch.testing.assert_close(R, svd_rotation(F), rtol=0, atol=1e-11)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("inverted", [False, True])
def test_reference_gradient_against_finite_differences(dim, inverted):
    F = random_F(dim, 2, inverted, seed=3 + dim).requires_grad_()
    assert torch.autograd.gradcheck(torchmpm.reference.polar_rotation, (F,), eps=1e-6, atol=1e-7, rtol=1e-6)


def _kernel_rotation_stress(F: torch.Tensor) -> torch.Tensor:
    """C' of one fixed-corotated particle at rest with mu = 1/2, lam = 0: P = F - R, C' = -(F - R) F^T."""
    dim = F.shape[-1]
    _, _, C1, _ = step_one(torchmpm.mpm_step, position([MID] * dim), F=F, mu=0.5, lam=0.0,
                           material="fixed_corotated")
    return C1


@pytest.mark.parametrize("dim", [2, 3])
def test_kernel_hand_cases(dim):
    for name, F, R in hand_cases(dim):
        C1 = _kernel_rotation_stress(F)
        torch.testing.assert_close(C1, -(F - R) @ F.mT, rtol=0, atol=1e-13, msg=name)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("inverted", [False, True])
def test_kernel_matches_svd(dim, inverted):
    for F in random_F(dim, 20, inverted, seed=40 + dim + 10 * inverted):
        C1 = _kernel_rotation_stress(F)
        torch.testing.assert_close(C1, -(F - svd_rotation(F)) @ F.mT, rtol=0, atol=1e-12)
