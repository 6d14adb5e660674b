"""Physical properties the step must have, whatever the implementation."""
import pytest
import torch

import torchmpm
from helpers import devices, random_inputs, step_kwargs


def _block(dim, lo, hi, spacing, device):
    axes = [torch.arange(lo[d], hi[d], spacing, dtype=torch.float64) for d in range(dim)]
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(1, -1, dim).to(device)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dim", [2, 3])
def test_free_flight_centre_of_mass_is_symplectic_euler(device, dim):
    inp = random_inputs(dim, B=2, N=30, device=device, lo=0.4, hi=0.6, seed=1)
    inp["mass"] = torch.full_like(inp["mass"], 0.7)  # equal masses: mean = centre of mass
    kw = step_kwargs(dim, grid=32, dt=1e-3, bound=0, gravity=(0.3, -9.8, 1.0)[:dim])
    g = torch.tensor(kw["gravity"], dtype=torch.float64, device=device)
    state = tuple(inp[k] for k in "x v C F".split())
    x_cm, v_cm = state[0].mean(1), state[1].mean(1)
    for _ in range(20):
        state = torchmpm.mpm_step(*state, mass=inp["mass"], volume=inp["volume"], mu=inp["mu"], lam=inp["lam"],
                                  actuation=inp["actuation"], **kw)
        v_cm = v_cm + kw["dt"] * g
        x_cm = x_cm + kw["dt"] * v_cm
        torch.testing.assert_close(state[1].mean(1), v_cm, rtol=0, atol=1e-12)
        torch.testing.assert_close(state[0].mean(1), x_cm, rtol=0, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_dmean_x_dv0_is_T_dt(dim):
    T = 15
    inp = random_inputs(dim, B=1, N=25, lo=0.4, hi=0.6, seed=2)
    inp["mass"] = torch.full_like(inp["mass"], 1.3)
    kw = step_kwargs(dim, grid=32, dt=1e-3, bound=0)
    for a in range(dim):
        v0 = inp["v"].clone().requires_grad_()
        state = (inp["x"], v0, inp["C"], inp["F"])
        for _ in range(T):
            state = torchmpm.mpm_step(*state, mass=inp["mass"], volume=inp["volume"], mu=inp["mu"],
                                      lam=inp["lam"], actuation=inp["actuation"], **kw)
        state[0].mean((0, 1))[a].backward()
        expected = torch.zeros(dim, dtype=torch.float64)
        expected[a] = T * kw["dt"]
        torch.testing.assert_close(v0.grad.sum((0, 1)), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dim", [2, 3])
def test_two_blocks_collide_conserving_momentum(device, dim):
    dx = 1 / 32
    lo_a, hi_a = [0.3] * dim, [0.42] * dim
    lo_b, hi_b = [0.46] + [0.3] * (dim - 1), [0.58] + [0.42] * (dim - 1)
    xa, xb = _block(dim, lo_a, hi_a, dx / 2, device), _block(dim, lo_b, hi_b, dx / 2, device)
    x = torch.cat([xa, xb], 1)
    N = x.shape[1]
    v = torch.zeros_like(x)
    v[0, : xa.shape[1], 0] = 1.0
    v[0, xa.shape[1]:, 0] = -0.5
    C = torch.zeros(1, N, dim, dim, dtype=torch.float64, device=device)
    F = torch.eye(dim, dtype=torch.float64, device=device).expand(1, N, dim, dim).clone()
    mass = torch.full((N,), (dx / 2) ** dim, dtype=torch.float64, device=device)
    mass[xa.shape[1]:] *= 2.0
    params = dict(mass=mass, volume=torch.full_like(mass, (dx / 2) ** dim), mu=torch.full_like(mass, 30.0),
                  lam=torch.full_like(mass, 30.0))
    kw = dict(dx=dx, dt=2e-3, grid_res=32, gravity=(0.0,) * dim, bound=3, friction=0.0)
    p0 = (mass[:, None] * v[0]).sum(0)
    state = (x, v, C, F)
    for _ in range(60):
        state = torchmpm.mpm_step(*state, **params, **kw)
    p1 = (mass[:, None] * state[1][0]).sum(0)
    torch.testing.assert_close(p1, p0, rtol=0, atol=1e-12 * float(mass.sum()))
    # they did collide: block A slowed down
    assert state[1][0, : xa.shape[1], 0].mean() < 0.9


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("friction,expected_vt", [(0.0, 1.0), (0.5, 0.5), (float("inf"), 0.0)])
def test_floor_stops_normal_velocity_with_coulomb_friction(device, dim, friction, expected_vt):
    # Every stencil node of every particle lies in the floor layer (axis 1, bound 4),
    # no gravity, rigid motion (F = I, C = 0): the projection alone sets the result.
    dx = 1 / 16
    lo = [0.4] * dim
    lo[1] = 1.6 * dx
    hi = [0.5] * dim
    hi[1] = 1.9 * dx
    x = _block(dim, lo, hi, dx / 4, device)
    N = x.shape[1]
    v = torch.zeros_like(x)
    v[..., 0] = 1.0
    v[..., 1] = -1.0
    C = torch.zeros(1, N, dim, dim, dtype=torch.float64, device=device)
    F = torch.eye(dim, dtype=torch.float64, device=device).expand(1, N, dim, dim).clone()
    ones = torch.ones(N, dtype=torch.float64, device=device)
    kw = dict(dx=dx, dt=1e-4, grid_res=16, gravity=(0.0,) * dim, bound=4, friction=friction)
    _, v1, _, _ = torchmpm.mpm_step(x, v, C, F, mass=ones, volume=ones, mu=ones, lam=ones, **kw)
    assert v1[..., 1].abs().max() < 1e-12  # normal velocity stopped
    torch.testing.assert_close(v1[..., 0], torch.full_like(v1[..., 0], expected_vt), rtol=0, atol=1e-9)
    if dim == 3:
        assert v1[..., 2].abs().max() < 1e-12
    # moving away from the wall is left alone
    v[..., 1] = 1.0
    _, v2, _, _ = torchmpm.mpm_step(x, v, C, F, mass=ones, volume=ones, mu=ones, lam=ones, **kw)
    torch.testing.assert_close(v2, v, rtol=0, atol=1e-9)
