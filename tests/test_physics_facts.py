"""The shared facts (torchmpm.physics, torchmpm.actuation, the simulator's quantities) with hand-computed values,
and that Robot and Simulator get them from the same place."""
import math

import pytest
import torch
from torch import nn

import torchmpm.reference
from torchmpm import physics
from torchmpm.ops.actuation_op import actuation_stress
from torchmpm.actuation import (check_activation, fiber_basis, kind_basis, n_channels, pad_channels,
                                particle_activation, probe_actuation, uniaxial_actuation)
from torchmpm.robot import Robot, walker2d
from torchmpm.simulator import ParticleQuantities, Simulator
from torchmpm.simulator import Grid

REF = torchmpm.reference.mpm_step
D64 = torch.float64


def t(*v):
    return torch.tensor(v, dtype=D64)


# ---------------------------------------------------------------- Lamé parameters, step arguments

def test_lame_parameters_hand_values():
    mu, lam = physics.lame_parameters(t(1000.0, 200.0), t(0.3, 0.1))
    # mu = E / (2 (1 + nu)), lam = E nu / ((1 + nu)(1 - 2 nu))
    torch.testing.assert_close(mu, t(1000 / 2.6, 200 / 2.2), rtol=1e-15, atol=0)
    torch.testing.assert_close(lam, t(300 / (1.3 * 0.4), 20 / (1.1 * 0.8)), rtol=1e-15, atol=0)
    assert physics.lame_parameters(10.0, 0.0) == (5.0, 0.0)
    E, nu = t(100.0).requires_grad_(), t(0.25).requires_grad_()
    mu, lam = physics.lame_parameters(E, nu)
    (mu + lam).backward()
    # d(mu + lam)/dE = 1/2.5 + 0.25/(1.25 * 0.5)
    torch.testing.assert_close(E.grad, t(1 / 2.5 + 0.25 / 0.625))


def test_particle_step_kwargs():
    kw = physics.particle_step_kwargs(volume=t(2.0, 4.0), density=t(3.0, 0.5), E=t(260.0, 260.0), nu=t(0.3, 0.3))
    assert list(kw) == ["mass", "volume", "mu", "lam"]
    torch.testing.assert_close(kw["mass"], t(6.0, 2.0))
    torch.testing.assert_close(kw["mu"], t(100.0, 100.0))
    kw = physics.particle_step_kwargs(volume=t(1.0), mass=t(7.0), mu=t(1.0), lam=t(2.0))
    assert float(kw["mass"]) == 7.0 and float(kw["lam"]) == 2.0
    with pytest.raises(ValueError, match="exactly one of mass and density"):
        physics.particle_step_kwargs(volume=t(1.0), mass=t(1.0), density=t(1.0), mu=t(1.0), lam=t(1.0))
    with pytest.raises(ValueError, match="E and nu, or mu and lam"):
        physics.particle_step_kwargs(volume=t(1.0), mass=t(1.0), E=t(1.0), nu=t(0.3), mu=t(1.0), lam=t(1.0))


def test_rest_state():
    pos = t(0.1, 0.2, 0.3, 0.4).reshape(2, 2).requires_grad_()
    x, v, C, F = physics.rest_state(pos, 3, t(1.0, -1.0))
    assert x.shape == v.shape == (3, 2, 2) and C.shape == F.shape == (3, 2, 2, 2)
    assert torch.equal(x[2], pos.detach()) and torch.equal(v[1, 1], t(1.0, -1.0))
    assert torch.equal(C, torch.zeros_like(C)) and torch.equal(F, torch.eye(2, dtype=D64).expand(3, 2, 2, 2))
    assert all(a.is_contiguous() for a in (x, v, C, F))
    x.sum().backward()
    assert torch.equal(pos.grad, torch.full((2, 2), 3.0, dtype=D64))
    # fresh tensors, even for B = 1 where a view would already be contiguous
    x1, v1, _, _ = physics.rest_state(pos.detach(), 1, torch.zeros(1, 2, 2, dtype=D64))
    assert x1.data_ptr() != pos.data_ptr()
    x32 = physics.rest_state(pos.detach(), 1, dtype=torch.float32)[0]
    assert x32.dtype == torch.float32
    with pytest.raises(ValueError, match=r"velocity must have shape \[2\], \[2, 2\] or \[3, 2, 2\]"):
        physics.rest_state(pos, 3, t(1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="batch_size must be an int >= 1"):
        physics.rest_state(pos, 0)


def test_robot_and_simulator_share_the_facts():
    robot = walker2d(dx=1 / 64)
    sim = Simulator.from_robot(robot, grid=Grid(1 / 64, 64), dt=1e-3, step_fn=REF, dtype=D64)
    want = robot.step_kwargs(dtype=D64)
    got = sim.step_kwargs()
    for key in ("mass", "volume", "mu", "lam"):  # E, density, volume stored as logs: exp(log(v)) ~ v
        torch.testing.assert_close(got[key], want[key], rtol=1e-14, atol=0)
    for a, b in zip(sim.initial_state(2), robot.initial_state(2, dtype=D64)):
        assert torch.equal(a, b)
    mu, lam = physics.lame_parameters(robot.E, robot.nu)
    assert torch.equal(robot.lame()[0], mu) and torch.equal(robot.lame()[1], lam)


# ---------------------------------------------------------------- the stability criterion

def _args(c: float = 2.0, speed: float = 1.0):
    # rho = 1, mu = 1, lam = c^2 - 2: wave speed c; one particle moving at `speed`
    N = 3
    return dict(mass=torch.full((N,), 1.0, dtype=D64), volume=torch.full((N,), 1.0, dtype=D64),
                mu=torch.full((N,), 1.0, dtype=D64), lam=torch.full((N,), c * c - 2.0, dtype=D64),
                velocity=t(0.0, 0.0, 0.0, speed, 0.0, 0.0).reshape(3, 2))


def test_wave_speed_hand_value():
    # sqrt((lam + 2 mu) / rho) with rho = mass / volume
    torch.testing.assert_close(physics.wave_speed(mass=t(8.0), volume=t(2.0), mu=t(3.0), lam=t(10.0)), t(2.0))


def test_stability_limit_is_wave_plus_particle_speed_in_cells_per_step():
    a = _args(c=2.0, speed=1.0)
    dx = 0.3
    # (c + |v|) dt / dx <= 1  =>  dt <= 0.3 / 3
    assert physics.max_stable_dt(dx=dx, **a) == pytest.approx(0.1, rel=1e-15)
    assert physics.max_stable_dt(dx=dx, **a, cfl_limit=0.5) == pytest.approx(0.05, rel=1e-15)
    physics.check_stability(dt=0.0999, dx=dx, **a)
    with pytest.raises(ValueError, match=r"dt=0.1001 is too large .* = 2 plus the initial particle speed 1 crosses "
                                         r"1.001 cells per step, more than cfl_limit=1.0; use dt <= 0.1 \(mostly the wave"):
        physics.check_stability(dt=0.1001, dx=dx, **a)
    physics.check_stability(dt=1.0, dx=dx, **a, cfl_limit=None)  # opted out
    fast = _args(c=2.0, speed=10.0)
    with pytest.raises(ValueError, match="mostly the particle speed"):
        physics.check_stability(dt=0.1, dx=dx, **fast)
    # without a velocity: a body at rest
    physics.check_stability(dt=0.149, dx=dx, **{k: v for k, v in a.items() if k != "velocity"})
    # batched [B, N] parameters and [B, N, dim] velocities; extra step arguments are ignored
    b = {k: v.expand(2, *v.shape) for k, v in a.items()}
    assert physics.max_stable_dt(dx=dx, **b, actuation=None, dt=1.0) == pytest.approx(0.1)


def test_stability_with_a_given_wave_speed_is_the_same_rule():
    a = _args(c=2.0, speed=1.0)
    c = physics.wave_speed(**{k: v for k, v in a.items() if k != "velocity"})
    physics.check_stability(dt=0.0999, dx=0.3, **a, particle_wave_speed=c)
    with pytest.raises(ValueError, match=r"= 2 plus the initial particle speed 1 crosses 1.001 cells"):
        physics.check_stability(dt=0.1001, dx=0.3, **a, particle_wave_speed=c)
    # the given speed is what is checked (here 4x the particles' own)
    with pytest.raises(ValueError, match=r"= 8 plus the initial particle speed 1"):
        physics.check_stability(dt=0.0999, dx=0.3, **a, particle_wave_speed=4 * c)


def test_stability_errors():
    a = _args()
    with pytest.raises(ValueError, match="cfl_limit must be a finite number > 0 or None"):
        physics.check_stability(dt=0.1, dx=0.3, **a, cfl_limit=0.0)
    inf = dict(a, lam=torch.full((3,), math.inf, dtype=D64))
    with pytest.raises(ValueError, match="no dt is stable"):
        physics.check_stability(dt=1e-9, dx=0.3, **inf)


def test_one_criterion_for_simulator_and_bare_step_users():
    """The Simulator refuses exactly the dt that check_stability on the robot's step arguments refuses."""
    robot = walker2d(dx=1 / 64)
    kw = robot.step_kwargs(dtype=D64)
    limit = physics.max_stable_dt(dx=1 / 64, **kw)
    physics.check_stability(dt=0.999 * limit, dx=1 / 64, **kw)
    with pytest.raises(ValueError, match="too large"):
        physics.check_stability(dt=1.001 * limit, dx=1 / 64, **kw)
    Simulator.from_robot(robot, grid=Grid(1 / 64, 64), dt=0.999 * limit, step_fn=REF, dtype=D64)
    with pytest.raises(ValueError, match="too large"):
        Simulator.from_robot(robot, grid=Grid(1 / 64, 64), dt=1.001 * limit, step_fn=REF, dtype=D64)
    sim = Simulator.from_robot(robot, grid=Grid(1 / 64, 64), dt=0.999 * limit, step_fn=REF, dtype=D64)
    with pytest.raises(ValueError, match="mostly the particle speed"):  # checked again at the start of a rollout
        sim.rollout(sim.initial_state(1, velocity=torch.tensor([0.0, -30.0])), 1)


# ---------------------------------------------------------------- actuation basis

def test_kind_basis_hand_values():
    assert n_channels("uniaxial", 3) == 1 and n_channels("three_axis", 3) == 3 and n_channels("pneumatic", 2) == 1
    torch.testing.assert_close(kind_basis("uniaxial", (3.0, 4.0), 2), t(9.0, 12.0, 12.0, 16.0).reshape(1, 2, 2) / 25)
    assert torch.equal(kind_basis("pneumatic", (1.0, 0.0), 2), torch.eye(2, dtype=D64)[None])
    e = kind_basis("three_axis", (1.0, 0.0, 0.0), 3)
    assert e.shape == (3, 3, 3) and all(torch.equal(e[k], torch.diag(torch.eye(3, dtype=D64)[k])) for k in range(3))
    with pytest.raises(ValueError, match="kind must be one of"):
        kind_basis("hydraulic", (1.0, 0.0), 2)
    with pytest.raises(ValueError, match="finite and non-zero"):
        fiber_basis(t(0.0, 0.0).reshape(1, 2))


def test_per_particle_model_stress_and_activation():
    group = torch.tensor([0, -1, 1, 1])
    channel, basis, n = uniaxial_actuation(group, t(1.0, 0.0, 0.0, 2.0).reshape(2, 2))
    assert n == 2 and channel.tolist() == [[0], [-1], [1], [1]]
    padded = pad_channels(channel, n)
    assert padded.tolist() == [[0], [2], [1], [1]]
    a = t(0.5, -2.0).reshape(1, 2)
    S = actuation_stress(a, padded, basis, 3.0)
    torch.testing.assert_close(S[0, 0], t(1.5, 0.0, 0.0, 0.0).reshape(2, 2))
    assert torch.equal(S[0, 1], torch.zeros(2, 2, dtype=D64))
    torch.testing.assert_close(S[0, 2], t(0.0, 0.0, 0.0, -6.0).reshape(2, 2))
    assert particle_activation(a, padded, n).tolist() == [[0.5, 0.0, -2.0, -2.0]]
    with pytest.raises(ValueError, match=r"controller Linear output has shape \[1, 3\], expected \[1, 2\]"):
        check_activation(torch.zeros(1, 3), 1, 2, nn.Linear(1, 1))
    with pytest.raises(TypeError, match="floating point"):
        check_activation(torch.zeros(1, 2, dtype=torch.long), 1, 2, "activation")


def test_robot_basis_and_simulator_probe_agree():
    robot = Robot(torch.rand(6, 3, dtype=D64, generator=torch.Generator().manual_seed(0)), particle_volume=1.0,
                  group=[0, 1, 2, -1, 0, 2],
                  groups=[("u", (0.0, 3.0, 4.0)), ("t", (1.0, 0.0, 0.0), "three_axis"), ("p", (1.0, 0.0, 0.0), "pneumatic")])
    channel, basis, n = probe_actuation(robot)
    assert n == robot.n_actuators == 5
    a = torch.randn(2, 5, dtype=D64, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(actuation_stress(a, pad_channels(channel, n), basis, 2.0), robot.actuation_stress(a, 2.0))

    class Quadratic:
        n_actuators, positions = 1, torch.zeros(2, 2)

        def actuation_stress(self, a, s):
            return (s * a[:, :1] ** 2)[:, None, :, None].expand(a.shape[0], 2, 1, 2) * torch.eye(2)

    with pytest.raises(ValueError, match="not linear"):
        probe_actuation(Quadratic())


# ---------------------------------------------------------------- stored quantities

def test_particle_quantities_on_their_own():
    q = ParticleQuantities(torch.zeros(3, 2), volume=0.5, E=t(100.0, 200.0, 300.0), nu=0.25, density=2.0,
                           E_bounds=(50.0, 400.0), dtype=D64)
    assert isinstance(q, nn.Module) and not list(q.parameters())
    torch.testing.assert_close(q.raw_E, torch.log(t(100.0, 200.0, 300.0)))  # positive quantities stored as logs
    torch.testing.assert_close(q.mass, t(1.0, 1.0, 1.0))
    torch.testing.assert_close(q.lame()[0], t(40.0, 80.0, 120.0))
    p = q.make_parameter("E", shared=True)
    assert p.shape == () and any(x is p for x in q.parameters())
    torch.testing.assert_close(q.E, torch.full((3,), float(torch.exp(torch.log(t(100.0, 200.0, 300.0)).mean())),
                                               dtype=D64))
    with torch.no_grad():
        p.fill_(math.log(1e6))
    assert torch.equal(q.E, torch.full((3,), 400.0, dtype=D64))  # clamped by the bounds
    q.clamp_parameters_()
    torch.testing.assert_close(p.detach(), torch.tensor(math.log(400.0), dtype=D64))
    kw = q.particle_kwargs()
    kw["mu"].sum().backward()
    # d(sum mu)/d(log E) = sum E / (2 (1 + nu)) = 3 * 400 / 2.5 (the clamp passes gradient at its bound)
    torch.testing.assert_close(p.grad, torch.tensor(480.0, dtype=D64))
    with pytest.raises(ValueError, match="does not store 'mu'"):
        q.quantity("mu")
    with pytest.raises(ValueError, match="density must be > 0"):
        ParticleQuantities(torch.zeros(2, 2), volume=1.0, E=1.0, nu=0.3, density=-1.0)
