"""Simulator: rollouts against a hand loop over mpm_step, checkpointing, parameters, errors."""
import math

import pytest
import torch
from torch import nn

import torchmpm.physics
import torchmpm.reference
from torchmpm.controllers import ActuationTable, ClosedLoopController, SinusoidController
from torchmpm.simulator import RolloutResult, Simulator, State, uniaxial_actuation

from torchmpm import mpm_step as KERNEL
from torchmpm.simulator import Grid, Walls

REFERENCE = torchmpm.reference.mpm_step
STEP = KERNEL

DX = 1.0 / 16
DT = 2e-3
FIBER = torch.tensor([0.0, 1.0], dtype=torch.float64)


def block_2d(nx=8, ny=6, corner=(0.35, 0.22)):
    """Lattice of spacing dx/2; the bottom two rows are two actuator groups (left/right)."""
    g = torch.stack(torch.meshgrid(torch.arange(nx), torch.arange(ny), indexing="ij"), -1).reshape(-1, 2)
    pos = torch.tensor(corner, dtype=torch.float64) + (g.double() + 0.5) * DX / 2
    group = torch.where(g[:, 1] < 2, (g[:, 0] >= nx // 2).long(), torch.full_like(g[:, 0], -1))
    return pos, group


def make_sim(step_fn=STEP, **kw):
    pos, group = block_2d()
    args = dict(grid=Grid(DX, 16), dt=DT, E=100.0, nu=0.3, density=1.0, velocity=[0.3, -1.0],
                group=group, fibers=FIBER, strength=30.0, step_fn=step_fn, dtype=torch.float64)
    args.update(kw)
    return Simulator(pos, **args)


def sine(sim, seed=0, scale=1.0):
    return SinusoidController(sim.n_actuators, dt=sim.dt, init_scale=scale,
                              generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def assert_close(a, b, rtol=1e-12, atol=1e-14):
    torch.testing.assert_close(a, b, rtol=rtol, atol=atol)


def loss_of(result):
    x = result.state.x
    return (x[..., 0] ** 2).sum() + (x[..., 1] * x[..., 0]).mean() + 0.1 * result["x"][..., 1].mean()


# ---------------------------------------------------------------- rollout == hand loop

def test_rollout_matches_hand_loop_values_and_gradients():
    sim = make_sim()
    sim.make_parameter("E")
    sim.make_parameter("velocity")
    ctrl = sine(sim)
    steps = 25
    res = sim.rollout(None, steps, ctrl, record=("x",))
    loss = loss_of(res)
    loss.backward()
    g_sim = [sim.raw_E.grad.clone(), sim.raw_velocity.grad.clone(), ctrl.weight.grad.clone(), ctrl.bias.grad.clone()]

    # Independent hand loop: same leaves, every physical quantity rebuilt by hand.
    pos, group = block_2d()
    logE = torch.full((pos.shape[0],), math.log(100.0), dtype=torch.float64, requires_grad=True)
    vel = torch.tensor([0.3, -1.0], dtype=torch.float64).expand(pos.shape[0], 2).clone().requires_grad_()
    W = ctrl.weight.detach().clone().requires_grad_()
    b = ctrl.bias.detach().clone().requires_grad_()
    E, nu = torch.exp(logE), 0.3
    mu, lam = E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))
    vol = torch.full_like(E, (DX / 2) ** 2)
    mass = 1.0 * vol
    x, v = pos[None].clone(), vel[None]
    C = torch.zeros(1, pos.shape[0], 2, 2, dtype=torch.float64)
    F = torch.eye(2, dtype=torch.float64).expand(1, pos.shape[0], 2, 2).clone()
    dd = torch.outer(FIBER, FIBER)
    xs = []
    for t in range(steps):
        phase = 20.0 * t * DT + 2 * math.pi / 4 * torch.arange(4, dtype=torch.float64)
        a = torch.tanh(W @ torch.sin(phase) + b)  # [n_act]
        a_p = torch.where(group >= 0, a[group.clamp(min=0)], torch.zeros(()))
        S = (30.0 * a_p[:, None, None] * dd)[None]
        x, v, C, F = STEP(x, v, C, F, mass=mass, volume=vol, mu=mu, lam=lam, actuation=S, dx=DX, dt=DT,
                          grid_res=16, gravity=(0.0, -9.8), bound=3, friction=0.0, material="neo_hookean")
        xs.append(x)
    traj = torch.stack(xs)
    loss_hand = (x[..., 0] ** 2).sum() + (x[..., 1] * x[..., 0]).mean() + 0.1 * traj[..., 1].mean()
    loss_hand.backward()
    assert_close(res.state.x, x)
    assert_close(res["x"], traj)
    assert_close(loss, loss_hand)
    for got, want in zip(g_sim, [logE.grad, vel.grad, W.grad, b.grad]):
        assert torch.isfinite(want).all() and want.abs().max() > 0
        assert_close(got, want, rtol=1e-10, atol=1e-12 * float(want.abs().max()))


def test_step_repeated_equals_rollout_and_result_fields():
    sim = make_sim()
    ctrl = sine(sim, seed=3)
    s = sim.initial_state(2)
    res = sim.rollout(s, 6, ctrl, record=("x", "v", "F", "observation", "activation"),
                      target=[0.8, 0.2])
    for t in range(6):
        a = ctrl(t, sim.observe(s, [0.8, 0.2]))
        s = sim.step(s, a)
    for got, want in zip(res.state, s):
        assert_close(got, want)
    assert isinstance(res, RolloutResult) and res.steps == 6
    assert res["x"].shape == (6, 2, sim.n_particles, 2)
    assert res["F"].shape == (6, 2, sim.n_particles, 2, 2)
    assert res.observations.shape == (6, 2, sim.observation_dim(with_target=True))
    assert res.activations.shape == (6, 2, sim.n_actuators)
    assert_close(res["x"][-1], res.state.x)
    with pytest.raises(KeyError, match="not recorded"):
        res["C"]


# ---------------------------------------------------------------- checkpointing

@pytest.mark.parametrize("make_ctrl", ["sine", "table", "closed_loop"])
def test_checkpointed_gradients_equal_plain(make_ctrl):
    sim = make_sim()
    sim.make_parameter("E")
    sim.make_parameter("density")
    steps = 23
    if make_ctrl == "sine":
        ctrl = sine(sim)
    elif make_ctrl == "table":
        gen = torch.Generator().manual_seed(1)
        ctrl = ActuationTable(steps, sim.n_actuators, init=torch.randn(steps, sim.n_actuators, generator=gen,
                                                                       dtype=torch.float64), squash=True)
    else:
        ctrl = ClosedLoopController(sim.observation_dim(True), sim.n_actuators, n_sin=2, dt=DT, init_scale=1.0,
                                    generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    params = [sim.raw_E, sim.raw_density] + list(ctrl.parameters())
    results = []
    for k in (None, 5, 23, 50):
        calls = []
        res = sim.rollout(None, steps, ctrl, target=[0.7, 0.3], record=("x", "activation"),
                          checkpoint_every=k, callback=lambda t, s: calls.append(t))
        loss = loss_of(res) + res.activations.square().mean()
        grads = torch.autograd.grad(loss, params)
        assert calls == list(range(steps)), "callback must run once per step, never during recomputation"
        results.append((loss.detach(), res.state.x.detach(), grads))
    # Bitwise: the CPU steps are deterministic and the checkpointed graph is the plain one.
    for loss, x, grads in results[1:]:
        assert torch.equal(loss, results[0][0])
        assert torch.equal(x, results[0][1])
        for g, g0 in zip(grads, results[0][2]):
            assert torch.isfinite(g).all() and g0.abs().max() > 0
            assert torch.equal(g, g0)


def test_checkpointing_recomputes_segments_in_backward():
    """The simulator really checkpoints: backward runs each step a second time.

    That checkpointing lowers the peak memory is measured on the rollout loop itself
    (tests/test_rollout.py, peak resident memory of a separate process).
    """
    calls = []

    def counting_step(*args, **kwargs):
        calls.append(1)
        return STEP(*args, **kwargs)

    sim = make_sim(step_fn=counting_step)
    sim.make_parameter("E")
    for k, expected in ((None, 12), (4, 24)):
        calls.clear()
        sim.rollout(None, 12, sine(sim), checkpoint_every=k).state.x.sum().backward()
        assert len(calls) == expected, (k, len(calls))


def test_rollout_without_grad_and_t0():
    sim = make_sim()
    ctrl = sine(sim)
    full = sim.rollout(None, 10, ctrl)
    with torch.no_grad():
        half = sim.rollout(None, 4, ctrl, checkpoint_every=2)
        rest = sim.rollout(half.state, 6, ctrl, t0=4)
    assert_close(rest.state.x, full.state.x.detach())


def test_long_horizon_gradients_finite():
    sim = make_sim(velocity=[0.0, -0.5])
    sim.make_parameter("E")
    ctrl = sine(sim, scale=0.5)
    res = sim.rollout(None, 1000, ctrl, checkpoint_every=50)
    loss = res.state.x[..., 0].mean() + res.state.x[..., 1].var()
    loss.backward()
    for g in (sim.raw_E.grad, ctrl.weight.grad):
        assert torch.isfinite(g).all() and g.abs().max() > 0


def test_medium_horizon_gradients_finite_reference():
    """Falls, hits the floor and keeps actuating; the gradient must stay finite."""
    sim = make_sim(velocity=[0.0, -0.5], step_fn=REFERENCE)
    sim.make_parameter("E")
    ctrl = sine(sim, scale=0.5)
    res = sim.rollout(None, 120, ctrl, checkpoint_every=25)
    loss = res.state.x[..., 0].mean() + res.state.x[..., 1].var()
    loss.backward()
    for g in (sim.raw_E.grad, ctrl.weight.grad):
        assert torch.isfinite(g).all() and g.abs().max() > 0


def test_kernel_rollout_matches_reference():
    ctrl_sims = []
    for fn in (KERNEL, REFERENCE):
        sim = make_sim(step_fn=fn)
        sim.make_parameter("E")
        ctrl = sine(sim)
        res = sim.rollout(None, 20, ctrl)
        loss = loss_of_final(res)
        loss.backward()
        ctrl_sims.append((res.state.x.detach(), sim.raw_E.grad, ctrl.weight.grad))
    (xk, gek, gwk), (xr, ger, gwr) = ctrl_sims
    assert_close(xk, xr, rtol=1e-10, atol=1e-12)
    assert_close(gek, ger, rtol=1e-8, atol=1e-10 * float(ger.abs().max()))
    assert_close(gwk, gwr, rtol=1e-8, atol=1e-10 * float(gwr.abs().max()))


def loss_of_final(res):
    return (res.state.x[..., 0] ** 2).sum() + res.state.v.square().mean()


# ---------------------------------------------------------------- parameters

@pytest.mark.parametrize("name", ["E", "nu", "density", "velocity", "positions"])
def test_parameters_receive_finite_nonzero_gradients(name):
    sim = make_sim()
    p = sim.make_parameter(name)
    assert isinstance(p, nn.Parameter) and any(q is p for q in sim.parameters())
    ctrl = sine(sim)
    res = sim.rollout(None, 20, ctrl)
    loss_of_final(res).backward()
    assert torch.isfinite(p.grad).all()
    assert p.grad.abs().max() > 0
    assert ctrl.weight.grad.abs().max() > 0


def test_lame_and_mass_override_and_their_parameters():
    sim = make_sim(E=None, nu=None, mu=10.0, lam=10.0, density=None, mass=1.0, volume=1.0,
                   material="fixed_corotated", walls=Walls(friction=float("inf")), strength=4.0, cfl_limit=None)
    kw = sim.step_kwargs()
    for key in ("mu", "lam", "mass", "volume"):
        assert_close(kw[key], torch.full((sim.n_particles,), 10.0 if key in ("mu", "lam") else 1.0,
                                         dtype=torch.float64))
    with pytest.raises(ValueError, match="does not store 'E'"):
        sim.make_parameter("E")
    sim.make_parameter("mu", shared=True)
    assert sim.raw_mu.shape == ()
    sim.rollout(None, 10, sine(sim)).state.x[..., 0].mean().backward()
    assert torch.isfinite(sim.raw_mu.grad) and sim.raw_mu.grad != 0


def test_step_kwargs_kept_while_their_sources_are_unchanged():
    """Derived once while nothing needs a gradient; derived again after any change, and always for a parameter."""
    sim = make_sim()
    first, again = sim.step_kwargs(), sim.step_kwargs()
    assert all(again[k] is first[k] for k in first)
    with torch.no_grad():
        sim.raw_E.add_(math.log(2.0))  # in place: a new version of the stored quantity
    changed = sim.step_kwargs()
    assert changed["mu"] is not first["mu"]
    assert_close(changed["mu"], 2 * first["mu"])
    changed["mass"].mul_(3.0)  # a caller modified a result in place: not handed out again
    fresh = sim.step_kwargs()
    assert_close(fresh["mass"], changed["mass"] / 3.0)
    sim.load_state_dict({k: v.clone() for k, v in make_sim(density=2.0).state_dict().items()})
    assert_close(sim.step_kwargs()["mass"], 2 * fresh["mass"])
    # the wave speed of the kept arguments is the rule's own
    kept = sim.step_kwargs()
    assert_close(sim._kept_wave_speed(kept), torchmpm.physics.wave_speed(**kept))
    assert sim._kept_wave_speed({k: v.clone() for k, v in kept.items()}) is None

    with torch.no_grad():
        sim.raw_E.add_(0.0)  # a new version: derived again next
    with torch.inference_mode():  # results made there are not kept (they have no version counter)
        inferred = sim.rollout(sim.initial_state(), 2, sine(sim)).state.x
    assert_close(inferred, sim.rollout(sim.initial_state(), 2, sine(sim)).state.x)

    E = sim.make_parameter("E")
    grads = []
    for _ in range(2):  # each rollout its own graph: a kept one would fail the second backward
        E.grad = None
        loss_of(sim.rollout(sim.initial_state(), 3, sine(sim), record=("x",))).backward()
        grads.append(E.grad.clone())
    assert bool(grads[0].abs().sum() > 0)
    assert torch.equal(grads[0], grads[1])


def test_shared_parameters_and_derived_quantities():
    sim = make_sim(E=torch.linspace(80, 120, 48, dtype=torch.float64))
    p = sim.make_parameter("E", shared=True)
    assert p.shape == ()
    assert_close(sim.E, torch.full((48,), float(torch.exp(torch.log(torch.linspace(80, 120, 48)).mean())),
                                   dtype=torch.float64), rtol=1e-6, atol=0)
    v = sim.make_parameter("velocity", shared=True)
    assert v.shape == (2,)
    mu, lam = sim.lame()
    assert_close(mu, sim.E / 2.6)
    assert_close(sim.mass, sim.density * sim.volume)
    with pytest.raises(ValueError, match="positions cannot be shared"):
        sim.make_parameter("positions", shared=True)


def test_positivity_and_bounds():
    sim = make_sim(E_bounds=(50.0, 200.0))
    p = sim.make_parameter("E")
    with torch.no_grad():
        p.fill_(-50.0)  # exp(-50): positive, below the lower bound
    assert (sim.E == 50.0).all()
    with torch.no_grad():
        p.fill_(math.log(1e6))
    assert (sim.E == 200.0).all()
    sim.clamp_parameters_()
    assert_close(p.detach(), torch.full_like(p, math.log(200.0)))
    d = sim.make_parameter("density")
    with torch.no_grad():
        d.fill_(-30.0)  # an optimiser overshooting: still a positive density
    assert (sim.density > 0).all() and (sim.mass > 0).all()
    nu = sim.make_parameter("nu")
    with torch.no_grad():
        nu.fill_(0.7)
    assert (sim.nu <= 0.499).all()
    assert torch.isfinite(sim.lame()[1]).all()


# ---------------------------------------------------------------- user controllers

class PhaseController(nn.Module):
    """A user controller: closed loop on the observation with a per-step gain schedule."""

    def __init__(self, obs_dim, n_act):
        super().__init__()
        self.lin = nn.Linear(obs_dim, n_act, dtype=torch.float64)

    def forward(self, t, obs):
        return torch.tanh(self.lin(obs)) * math.cos(0.1 * t)


def test_user_module_controller_and_batching():
    sim = make_sim()
    ctrl = PhaseController(sim.observation_dim(True), sim.n_actuators)
    target = torch.tensor([[0.8, 0.2], [0.2, 0.2]], dtype=torch.float64)
    res = sim.rollout(sim.initial_state(2), 12, ctrl, target=target, checkpoint_every=4)
    loss = res.state.x[..., 0].mean()
    loss.backward()
    assert torch.isfinite(ctrl.lin.weight.grad).all() and ctrl.lin.weight.grad.abs().max() > 0
    # The two batch elements see different targets, so they move differently.
    assert not torch.allclose(res.state.x[0], res.state.x[1])


def test_actuation_stress_model():
    sim = make_sim()
    a = torch.tensor([[0.5, -0.25]], dtype=torch.float64)
    S = sim.actuation_stress(a)
    _, group = block_2d()
    for p in range(sim.n_particles):
        g = int(group[p])
        want = torch.zeros(2, 2, dtype=torch.float64) if g < 0 else 30.0 * float(a[0, g]) * torch.outer(FIBER, FIBER)
        assert_close(S[0, p], want)
    pa = sim.particle_activation(a)
    assert_close(pa[0], torch.where(group >= 0, a[0, group.clamp(min=0)], torch.zeros(())))
    ch, basis, n = uniaxial_actuation(group, torch.tensor([[1.0, 0.0], [0.0, 2.0]], dtype=torch.float64))
    assert n == 2 and ch.shape == (sim.n_particles, 1) and basis.shape == (sim.n_particles, 1, 2, 2)
    assert_close(basis[group == 1, 0], torch.tensor([[0.0, 0.0], [0.0, 1.0]], dtype=torch.float64).expand(
        int((group == 1).sum()), 2, 2))


def test_from_robot_matches_robot_model():
    robot_mod = pytest.importorskip("torchmpm.robot")
    Robot = getattr(robot_mod, "Robot", None)
    if Robot is None:
        pytest.skip("torchmpm.robot.Robot not available yet")
    g = torch.stack(torch.meshgrid(torch.arange(6), torch.arange(6), torch.arange(4), indexing="ij"), -1).reshape(-1, 3)
    dx = 1.0 / 16
    pos = 0.3 + (g.double() + 0.5) * dx / 2
    group = (g[:, 0] // 2).long() - 1  # -1, 0, 1
    robot = Robot(pos, particle_volume=(dx / 2) ** 3, E=200.0, nu=0.25, density=2.0, group=group,
                  groups=[("a", (0.0, 1.0, 0.0), "three_axis"), ("b", (1.0, 0.0, 0.0), "pneumatic")],
                  material="neo_hookean")
    sim = Simulator.from_robot(robot, grid=Grid(dx, 16), dt=1e-3, strength=3.0, step_fn=STEP,
                               dtype=torch.float64)
    assert sim.n_actuators == robot.n_actuators == 4 and sim.n_groups == 2
    a = torch.randn(3, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    assert_close(sim.actuation_stress(a), robot.actuation_stress(a, 3.0))
    want = robot.step_kwargs(dtype=torch.float64)
    for key, val in sim.step_kwargs().items():
        assert_close(val, want[key])
    with pytest.raises(ValueError, match="3D but the grid's res has 2 axes"):
        Simulator.from_robot(robot, grid=Grid(dx, (16, 16)), dt=1e-3, step_fn=STEP)
    with pytest.raises(ValueError, match="3D but gravity has 2 components"):
        Simulator.from_robot(robot, grid=Grid(dx, 16), dt=1e-3, gravity=(0.0, -9.8), step_fn=STEP)


# ---------------------------------------------------------------- configuration errors

def test_bad_configuration_errors(monkeypatch):
    pos, group = block_2d()
    base = dict(grid=Grid(DX, 16), dt=DT, E=100.0, nu=0.3, density=1.0, step_fn=REFERENCE)
    with pytest.raises(ValueError, match=r"48 of 48 particles lie outside the simulation domain .*"
                                         r"x must lie in \[0.03125, 0.90625\) on every axis"):
        Simulator(pos + 0.7, **base)
    with pytest.raises(ValueError, match=r"outside the simulation domain.*\[0.03125, 0.40625\) on every axis"):
        Simulator(pos, **{**base, "grid": Grid(DX, 8)})
    with pytest.raises(ValueError, match="2D but the grid's res has 3 axes"):
        Simulator(pos, **{**base, "grid": Grid(DX, (16, 16, 16))})
    with pytest.raises(ValueError, match="2D but gravity has 3 components"):
        Simulator(pos, **{**base, "gravity": (0.0, -9.8, 0.0)})
    with pytest.raises(ValueError, match="strength must be a finite number >= 0"):
        Simulator(pos, **base, strength=-1.0)
    with pytest.raises(ValueError, match=r"E_bounds lower bound must be > 0"):
        Simulator(pos, **base, E_bounds=(-1.0, 10.0))
    with pytest.raises(ValueError, match=r"E_bounds must satisfy lo < hi"):
        Simulator(pos, **base, E_bounds=(10.0, 1.0))
    with pytest.raises(ValueError, match=r"E must lie in the bounds"):
        Simulator(pos, **base, E_bounds=(200.0, 300.0))
    with pytest.raises(ValueError, match="E must be > 0"):
        Simulator(pos, **{**base, "E": -5.0})
    with pytest.raises(ValueError, match=r"dt=0.05 is too large.*elastic wave speed.*mostly the wave speed"):
        Simulator(pos, **{**base, "dt": 0.05})
    with pytest.raises(ValueError, match="mostly the particle speed"):
        Simulator(pos, **base, velocity=[0.0, -200.0])
    with pytest.raises(ValueError, match="either E and nu, or mu and lam"):
        Simulator(pos, **base, mu=1.0, lam=1.0)
    with pytest.raises(ValueError, match="both mu and lam"):
        Simulator(pos, **{k: v for k, v in base.items() if k not in ("E", "nu")}, mu=1.0)
    with pytest.raises(ValueError, match="either density or mass"):
        Simulator(pos, **base, mass=1.0)
    with pytest.raises(ValueError, match=r"group entries must lie in \[-1, n_groups - 1\]"):
        Simulator(pos, **base, group=group, n_groups=1)
    assert Simulator(pos, **{**base, "step_fn": None}).step_fn is KERNEL
    from torchmpm.ops import extension

    monkeypatch.setattr(extension, "_loaded", False)
    monkeypatch.setattr(extension, "_load_error", extension.ExtensionError("torchmpm._C is not built"))
    with pytest.raises(extension.ExtensionError, match=r"(?s)Simulator.*not built.*torchmpm.reference.mpm_step"):
        Simulator(pos, **{**base, "step_fn": None})


def test_rollout_errors():
    sim = make_sim()

    def bad_ctrl(t, obs):
        return torch.zeros(obs.shape[0], 3, dtype=torch.float64)

    with pytest.raises(ValueError, match=r"output has shape \[2, 3\], expected \[2, 2\]"):
        sim.rollout(sim.initial_state(2), 3, bad_ctrl)
    with pytest.raises(TypeError, match="must return a tensor"):
        sim.rollout(None, 3, lambda t, obs: [0.0, 0.0])
    with pytest.raises(ValueError, match="record must be"):
        sim.rollout(None, 3, record=("pressure",))
    with pytest.raises(ValueError, match="steps must be an int >= 1"):
        sim.rollout(None, 0)
    with pytest.raises(ValueError, match="checkpoint_every must be"):
        sim.rollout(None, 3, checkpoint_every=0)
    with pytest.raises(ValueError, match=r"target must have shape \[2\]"):
        sim.rollout(None, 3, sine(sim), target=[0.1, 0.2, 0.3])
    passive = make_sim(group=None, fibers=None)
    with pytest.raises(ValueError, match="no actuators"):
        passive.rollout(None, 3, sine(sim))
    # A robot flying out of the box: the step's error names the step.
    fast = make_sim(velocity=[0.0, 100.0], cfl_limit=None)
    with pytest.raises(ValueError, match=r"step \d+: .*outside the grid"):
        fast.rollout(None, 20)


def test_state_helpers():
    sim = make_sim()
    s = sim.initial_state(3)
    assert isinstance(s, State) and s.batch_size == 3 and s.n_particles == sim.n_particles and s.dim == 2
    assert_close(s.F, torch.eye(2, dtype=torch.float64).expand_as(s.F))
    assert (s.C == 0).all() and s.x.is_contiguous()
    sim.make_parameter("positions")
    s = sim.initial_state(1)
    assert s.x.requires_grad and not s.detach().x.requires_grad
    with pytest.raises(ValueError, match="batch_size"):
        sim.initial_state(0)
    with pytest.raises(ValueError, match="state has"):
        sim.rollout(State(s.x[:, :3], s.v[:, :3], s.C[:, :3], s.F[:, :3]), 2)


def test_rollout_progress_bar_counts_forward_steps_only():
    import io

    from torchmpm.progress import ProgressBar
    sim = make_sim()
    sim.make_parameter("E")
    buf = io.StringIO()
    bar = ProgressBar(9, "rollout", stream=buf, enabled=True, min_interval=0.0)
    res = sim.rollout(None, 9, sine(sim), checkpoint_every=4, progress=bar)
    res.state.x.sum().backward()  # recomputation must not advance the bar
    assert bar.n == 9 and "9/9" in buf.getvalue()


# ---------------------------------------------------------------- pinned (fixed) particles

def test_fixed_particles_stay_at_rest_and_anchor_the_body():
    """A fixed bottom layer holds the block: it never moves and the block above stays attached."""
    pos, group = block_2d(nx=8, ny=8)
    fixed = pos[:, 1] < pos[:, 1].min() + 0.75 * DX  # the two bottom rows (the actuated ones)
    kw = dict(grid=Grid(DX, 16), dt=DT, E=100.0, nu=0.3, density=1.0, velocity=[0.3, -1.0], group=group,
              fibers=FIBER, strength=30.0, step_fn=STEP, dtype=torch.float64)
    pinned = Simulator(pos, fixed=fixed, **kw)
    free = Simulator(pos, **kw)
    assert pinned.n_fixed == int(fixed.sum()) > 0 and free.n_fixed == 0
    a = torch.tensor([[0.5, -0.5]], dtype=torch.float64)
    res = pinned.rollout(None, 60, lambda t, o: a, record=("x", "v", "F"))
    assert_close(res["x"][:, 0, fixed], pos[fixed].expand(60, -1, -1), rtol=0, atol=0)
    assert (res["v"][:, 0, fixed] == 0).all()
    assert_close(res["F"][:, 0, fixed], torch.eye(2, dtype=torch.float64).expand(60, int(fixed.sum()), 2, 2))
    above = ~fixed & (pos[:, 1] < pos[:, 1].min() + 2 * DX)  # the layer right above the clamp
    drift = (res["x"][-1, 0, above] - pos[above]).norm(dim=-1).max()
    assert drift < 0.25 * DX, drift
    moved = free.rollout(None, 60, lambda t, o: a).state.x[0]
    assert (moved[fixed] - pos[fixed]).norm(dim=-1).min() > 0.5 * DX  # without the clamp they move
    # observations (centre of mass per group) use the physical mass, not the clamp's heavier one
    assert_close(pinned.step_kwargs()["mass"][~fixed], pinned.mass[~fixed])
    assert_close(pinned.step_kwargs()["mass"][fixed], pinned.mass[fixed] * Simulator.FIXED_MASS_SCALE)
    assert_close(pinned.observe(pinned.initial_state()), free.observe(free.initial_state()))


def test_fixed_particles_gradients_match_reference_and_from_robot_uses_robot_fixed():
    from torchmpm.robot import finger2d
    robot = finger2d(dx=1 / 32, base_size=(0.2, 0.1), column_size=(0.06, 0.2), head_size=(0.12, 0.06))
    kw = dict(grid=Grid(1 / 32, 32), walls=Walls(friction=float("inf")), dt=5e-4, gravity=-9.8, strength=50.0,
              dtype=torch.float64)
    sims = [Simulator.from_robot(robot, step_fn=fn, **kw) for fn in (STEP, REFERENCE)]
    assert sims[0].n_fixed == int(robot.fixed.sum()) > 0
    assert Simulator.from_robot(robot, fixed=False, **kw).n_fixed == 0
    grads, finals = [], []
    for sim in sims:
        sim.make_parameter("E")
        ctrl = ClosedLoopController(sim.observation_dim(True), sim.n_actuators, init_scale=0.5,
                                    generator=torch.Generator().manual_seed(1), dtype=torch.float64)
        res = sim.rollout(None, 30, ctrl, target=[0.4, 0.4])
        loss = res.state.x[0, ~robot.fixed, 0].mean()
        loss.backward()
        finals.append(res.state.x)
        grads.append((ctrl.weight.grad, sim.raw_E.grad))
    assert_close(finals[0], finals[1], rtol=1e-10, atol=1e-12)
    for g0, g1 in zip(*grads):
        assert_close(g0, g1, rtol=1e-8, atol=1e-12)
    assert grads[0][1][robot.fixed].abs().max() == 0  # a pinned particle's stiffness does not matter
