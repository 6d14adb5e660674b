"""Controllers and the observation builder."""
import math

import pytest
import torch

from torchmpm.controllers import ActuationTable, ClosedLoopController, SinusoidController, sinusoid_features
from torchmpm.observations import group_observation, group_weights, observation_dim


def _obs_inputs(B=2, N=11, dim=2, seed=0):
    gen = torch.Generator().manual_seed(seed)
    x = torch.rand(B, N, dim, generator=gen, dtype=torch.float64)
    v = torch.randn(B, N, dim, generator=gen, dtype=torch.float64)
    group = torch.tensor([0, 0, 1, -1, 2, 1, 0, -1, 2, 2, 1])[:N]
    return x, v, group


# ---------------------------------------------------------------- observations

def test_group_observation_values_and_layout():
    x, v, group = _obs_inputs()
    target = torch.tensor([[0.9, 0.1], [0.2, 0.8]], dtype=torch.float64)
    obs = group_observation(x, v, group, 3, target)
    assert obs.shape == (2, observation_dim(2, 3, True)) == (2, 14)
    for g in range(3):
        m = group == g
        torch.testing.assert_close(obs[:, 4 * g:4 * g + 2], x[:, m].mean(1))
        torch.testing.assert_close(obs[:, 4 * g + 2:4 * g + 4], v[:, m].mean(1))
    torch.testing.assert_close(obs[:, -2:], target)
    # Passive particles do not matter.
    x2 = x.clone()
    x2[:, group == -1] += 5.0
    torch.testing.assert_close(group_observation(x2, v, group, 3, target), obs)
    # Mass weighting gives a true centre of mass.
    mass = torch.arange(1, 12, dtype=torch.float64)
    obs_m = group_observation(x, v, group, 3, None, mass=mass)
    m = group == 1
    torch.testing.assert_close(obs_m[:, 4:6], (x[:, m] * mass[m, None]).sum(1) / mass[m].sum())
    assert obs_m.shape == (2, 12)
    # A [dim] target is broadcast over the batch.
    obs_t = group_observation(x, v, group, 3, torch.tensor([0.5, 0.5], dtype=torch.float64))
    torch.testing.assert_close(obs_t[:, -2:], torch.full((2, 2), 0.5, dtype=torch.float64))


def test_group_observation_gradcheck():
    x, v, group = _obs_inputs(B=2, N=7, dim=3)
    group = group[:7]
    target = torch.rand(2, 3, dtype=torch.float64)
    mass = torch.rand(7, dtype=torch.float64) + 0.5
    inputs = tuple(t.clone().requires_grad_() for t in (x, v, target, mass))
    assert torch.autograd.gradcheck(lambda x, v, tg, m: group_observation(x, v, group, 3, tg, mass=m), inputs)
    assert torch.autograd.gradgradcheck(lambda x, v, tg, m: group_observation(x, v, group, 3, tg, mass=m), inputs)


def test_group_observation_errors():
    x, v, group = _obs_inputs()
    with pytest.raises(ValueError, match=r"group\(s\) \[3\] have no particles"):
        group_observation(x, v, group, 4)
    with pytest.raises(ValueError, match=r"group indices must lie in \[-1, 1\]"):
        group_observation(x, v, group, 2)
    with pytest.raises(ValueError, match=r"group must have shape \[11\]"):
        group_observation(x, v, group[:5], 3)
    with pytest.raises(ValueError, match=r"v must have shape \[2, 11, 2\]"):
        group_observation(x, v[:1], group, 3)
    with pytest.raises(ValueError, match=r"target must have shape \[2, 2\] or \[2\]"):
        group_observation(x, v, group, 3, torch.zeros(3, dtype=torch.float64))
    w = group_weights(group, 3)
    torch.testing.assert_close(w.sum(0), torch.ones(3, dtype=torch.float64))


# ---------------------------------------------------------------- controllers

def test_sinusoid_controller_is_difftaichi_formula():
    gen = torch.Generator().manual_seed(0)
    ctrl = SinusoidController(3, dt=1e-3, n_sin=4, omega=20.0, init_scale=0.5, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        ctrl.bias.copy_(torch.tensor([0.1, -0.2, 0.3]))
    obs = torch.zeros(5, 0, dtype=torch.float64)
    W, b = ctrl.weight.detach(), ctrl.bias.detach()
    for t in (0, 7, 500):
        out = ctrl(t, obs).detach()
        assert out.shape == (5, 3)
        for i in range(3):
            act = sum(float(W[i, j]) * math.sin(20.0 * t * 1e-3 + 2 * math.pi / 4 * j) for j in range(4))
            assert abs(float(out[0, i]) - math.tanh(act + float(b[i]))) < 1e-14
        assert torch.equal(out[0], out[4])
    fresh = SinusoidController(4, dt=1e-3, init_scale=0.01, generator=torch.Generator().manual_seed(1),
                               dtype=torch.float64)
    assert (fresh.bias == 0).all() and fresh.weight.shape == (4, 4)
    assert 0.002 < float(fresh.weight.detach().std()) < 0.03
    big = SinusoidController(200, dt=1e-3, n_sin=50, init_scale=0.3, generator=torch.Generator().manual_seed(2))
    assert abs(float(big.weight.detach().std()) - 0.3) < 0.01 and abs(float(big.weight.detach().mean())) < 0.01
    ctrl(3, obs).sum().backward()
    assert ctrl.weight.grad.abs().max() > 0 and ctrl.bias.grad.abs().max() > 0


def test_closed_loop_controller():
    gen = torch.Generator().manual_seed(0)
    ctrl = ClosedLoopController(6, 2, n_sin=3, omega=10.0, dt=0.01, amplitude=0.5, init_scale=1.0,
                                generator=gen, dtype=torch.float64)
    obs = torch.randn(4, 6, dtype=torch.float64, generator=gen)
    out = ctrl(5, obs)
    z = torch.cat((obs, sinusoid_features(5, 0.01, 3, 10.0, 4, torch.float64, torch.device("cpu"))), 1)
    torch.testing.assert_close(out, 0.5 * torch.tanh(z @ ctrl.weight.T + ctrl.bias))
    assert out.shape == (4, 2) and (out.abs() <= 0.5).all()
    assert ctrl.weight.shape == (2, 9)
    obs.requires_grad_()
    assert torch.autograd.gradcheck(lambda o: ctrl(5, o), (obs,))
    with pytest.raises(ValueError, match=r"observation of shape \[B, 6\], got \[4, 5\]"):
        ctrl(0, obs[:, :5])
    with pytest.raises(ValueError, match="needs dt"):
        ClosedLoopController(6, 2, n_sin=3)
    plain = ClosedLoopController(6, 2, dtype=torch.float64)
    assert plain.weight.shape == (2, 6) and (plain.bias == 0).all()


def test_actuation_table():
    init = torch.randn(10, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    tab = ActuationTable(10, 3, init=init, dtype=torch.float64)
    obs = torch.zeros(2, 0, dtype=torch.float64)
    torch.testing.assert_close(tab(4, obs), init[4].expand(2, 3))
    squashed = ActuationTable(10, 3, init=init, squash=True, dtype=torch.float64)
    torch.testing.assert_close(squashed(4, obs), torch.tanh(init[4]).expand(2, 3))
    per_batch = ActuationTable(10, 3, batch_size=2, dtype=torch.float64)
    assert per_batch(0, obs).shape == (2, 3)
    with pytest.raises(ValueError, match="built for batch size 2 but the rollout has 3"):
        per_batch(0, torch.zeros(3, 0))
    with pytest.raises(IndexError, match="has 10 rows but was asked for step 10"):
        tab(10, obs)
    with pytest.raises(ValueError, match=r"init must have shape \[10, 3\]"):
        ActuationTable(10, 3, init=torch.zeros(3, 10))
    tab(2, obs).sum().backward()
    assert tab.table.grad[2].abs().sum() > 0 and tab.table.grad[3].abs().sum() == 0


def test_controller_argument_errors():
    with pytest.raises(ValueError, match="n_actuators must be an int >= 1"):
        SinusoidController(0, dt=1e-3)
    with pytest.raises(ValueError, match="dt must be a finite number > 0"):
        SinusoidController(2, dt=-1.0)
    with pytest.raises(ValueError, match="n_sin must be an int >= 1"):
        SinusoidController(2, dt=1e-3, n_sin=0)
