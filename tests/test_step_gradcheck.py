"""float64 gradcheck of torchmpm.mpm_step for every differentiable input."""
import pytest
import torch

import torchmpm
from helpers import MATERIALS, devices, random_inputs, step_kwargs

INPUTS = ("x", "v", "C", "F", "mass", "volume", "mu", "lam", "actuation")


def _gradcheck(inp: dict, kw: dict, wrt=INPUTS) -> bool:
    names = [k for k in wrt if inp[k] is not None]
    leaves = [inp[k].detach().clone().requires_grad_() for k in names]

    def f(*ts):
        d = dict(inp)
        d.update(zip(names, ts))
        return torchmpm.mpm_step(d["x"], d["v"], d["C"], d["F"], mass=d["mass"], volume=d["volume"],
                                 mu=d["mu"], lam=d["lam"], actuation=d["actuation"], **kw)

    return torch.autograd.gradcheck(f, leaves, eps=1e-6, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("material", MATERIALS)
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("actuation", [False, True])
def test_gradcheck_free_space(device, material, dim, actuation):
    # Particles well inside: their stencils never reach the walls.
    inp = random_inputs(dim, N=8 if dim == 3 else 16, device=device, lo=0.35, hi=0.6, actuation=actuation,
                        seed=dim)
    kw = step_kwargs(dim, grid=12, bound=2, material=material)
    assert _gradcheck(inp, kw)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("material", MATERIALS)
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("friction", [0.0, 0.5, float("inf")])
def test_gradcheck_walls(device, material, dim, friction):
    # Particles pressed into the low walls (bound 2 of an 8-node grid) and moving
    # both into and away from them, so every branch of the projection is taken.
    inp = random_inputs(dim, N=8 if dim == 3 else 16, device=device, lo=0.13, hi=0.45, speed=2.0,
                        seed=10 + dim)
    kw = step_kwargs(dim, grid=8, bound=2, friction=friction, material=material)
    assert _gradcheck(inp, kw)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dim", [2, 3])
def test_gradcheck_batch_broadcast_params(device, dim):
    # [B, N] material parameters (per batch element) and [N] ones both get gradients.
    inp = random_inputs(dim, B=3, N=10, device=device, lo=0.3, hi=0.6, seed=3)
    inp["mu"] = inp["mu"].expand(3, -1).contiguous() * torch.tensor([[1.0], [2.0], [0.5]], dtype=torch.float64,
                                                                       device=device)
    kw = step_kwargs(dim, grid=10, bound=2)
    assert _gradcheck(inp, kw)


def _fixed_corotated_F(dim: int, kind: str, B: int, N: int) -> torch.Tensor:
    eye = torch.eye(dim, dtype=torch.float64)
    if kind == "identity":
        return eye.expand(B, N, dim, dim).clone()
    g = torch.Generator().manual_seed(7)
    Q, _ = torch.linalg.qr(torch.randn(B, N, dim, dim, generator=g, dtype=torch.float64))
    Q = Q * torch.linalg.det(Q).sign()[..., None, None]  # proper rotations
    if kind == "repeated":
        sig = torch.tensor([1.2, 1.2, 0.8][:dim] if dim == 3 else [1.1, 1.1], dtype=torch.float64)
    else:  # inverted: one negative singular value
        sig = torch.tensor([1.1, 0.9, -0.6][:dim] if dim == 3 else [1.1, -0.6], dtype=torch.float64)
    return Q @ torch.diag(sig) @ Q.mT


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("kind", ["identity", "repeated", "inverted"])
def test_fixed_corotated_singular_cases(device, dim, kind):
    """The polar-decomposition backward stays finite where a naive SVD backward divides by zero."""
    inp = random_inputs(dim, N=10, device=device, lo=0.35, hi=0.6, seed=5)
    inp["F"] = _fixed_corotated_F(dim, kind, 2, 10).to(device)
    kw = step_kwargs(dim, grid=12, bound=2, material="fixed_corotated")
    F = inp["F"].clone().requires_grad_()
    out = torchmpm.mpm_step(inp["x"], inp["v"], inp["C"], F, mass=inp["mass"], volume=inp["volume"],
                            mu=inp["mu"], lam=inp["lam"], actuation=inp["actuation"], **kw)
    (out[1].square().sum() + out[3].sum()).backward()
    assert torch.isfinite(F.grad).all()
    assert _gradcheck(inp, kw, wrt=("F", "mu", "lam"))
