"""Simulators of mixed materials: the step gets each particle's model, plastic parameters and Jp (docs/physics.md)."""
import pytest
import torch

import torchmpm
from torchmpm import Simulator, State
from torchmpm.materials import MATERIAL_IDS
from torchmpm.robot import Robot, box, material_block, sand_bed
from torchmpm.simulator import Grid
from torchmpm.materials import MaterialField, Sand

D64 = torch.float64
DX = 1 / 16

pytestmark = pytest.mark.skipif(not torchmpm.available(), reason="needs the compiled extension")


def _scene() -> Robot:
    """A small actuated block on sand, beside a snow block and a clay block (2D, grid 16)."""
    return Robot.combine(
        box((0.25, 0.32), (0.12, 0.12), dx=DX, E=300.0, actuator="m"),
        sand_bed((0.2, 0.2), (0.8, 0.3), dx=DX, E=300.0, friction_angle=30.0),
        material_block((0.55, 0.32), (0.65, 0.42), "snow", dx=DX, E=300.0, xi=10.0, Jp=1.0, theta_c=1e-4,
                       theta_s=1e-4),
        material_block((0.68, 0.32), (0.78, 0.42), "von_mises", dx=DX, E=300.0, yield_stress=2.0))


def _sim(robot=None, **kw) -> Simulator:
    return Simulator.from_robot(robot or _scene(), grid=Grid(DX, 16), dt=5e-4, strength=30.0, dtype=D64, **kw)


def test_rollout_equals_a_hand_loop_of_mpm_step():
    robot = _scene()
    sim = _sim(robot)
    assert sim.has_snow and sim.materials == ("neo_hookean", "snow", "sand", "von_mises")
    act = torch.full((1, 1), 0.5, dtype=D64)
    got = sim.rollout(None, 12, lambda t, obs: act)
    x, v, C, F = robot.initial_state(1, D64)
    Jp = robot.initial_Jp(1, D64)
    # The simulator's stored (log/logit-parametrised) quantities are the robot's to rounding.
    kw = dict(**sim.step_kwargs(), **sim.plastic_kwargs(), **sim.scene_kwargs())
    rob = dict(**robot.step_kwargs(D64), **robot.material_kwargs(D64))
    assert set(rob) == set(kw) - {"dx", "dt", "grid_res", "gravity", "bound", "friction"}
    assert torch.equal(rob.pop("material"), kw["material"])
    assert all(torch.allclose(rob[k], kw[k], rtol=1e-13, atol=0) for k in rob)
    for _ in range(12):
        x, v, C, F, Jp = torchmpm.mpm_step(x, v, C, F, actuation=sim.actuation_stress(act), Jp=Jp, **kw)
    for a, b in zip(got.state.fields(), (x, v, C, F, Jp)):
        assert torch.equal(a, b)
    snow = robot.material_id == MATERIAL_IDS["snow"]
    assert not torch.equal(Jp[0, snow], torch.ones_like(Jp[0, snow]))  # the snow changed its plastic state
    assert torch.equal(Jp[0, ~snow], torch.ones_like(Jp[0, ~snow]))  # the others leave it as it was


def test_state_carries_Jp_exactly_with_snow():
    sim = _sim()
    s0 = sim.initial_state(2)
    assert s0.Jp.shape == (2, sim.n_particles) and len(s0) == 4
    assert s0.detach().Jp is not None and s0.map(torch.clone).Jp is not None
    res = sim.rollout(s0, 3, record=("Jp", "x"))
    assert res["Jp"].shape == (3, 2, sim.n_particles) and torch.equal(res["Jp"][-1], res.state.Jp)
    with pytest.raises(ValueError, match="state has no Jp but this scene has snow"):
        sim.rollout(State(*s0), 2)  # rebuilt from its 4 tuple entries: Jp dropped, an error
    elastic = _sim(box((0.3, 0.3), (0.1, 0.1), dx=DX))
    assert elastic.initial_state().Jp is None and isinstance(elastic.material, str)
    with pytest.raises(ValueError, match="carries Jp but no particle of this scene is snow"):
        elastic.rollout(State(*elastic.initial_state(), Jp=torch.ones(1, elastic.n_particles, dtype=D64)), 2)
    with pytest.raises(ValueError, match="record=\\('Jp',\\) needs a state with Jp"):
        elastic.rollout(None, 2, record=("Jp",))


def test_checkpointed_rollout_keeps_plastic_state_and_gradients_bitwise():
    # Bitwise: checkpointing recomputes each segment with the same deterministic operations
    # on the same inputs (the segment input includes Jp), so values and gradients are equal.
    grads, finals = [], []
    for every in (None, 4):
        sim = _sim()
        for name in ("friction_angle", "yield_stress", "theta_c", "xi"):
            sim.make_parameter(name, shared=True)
        vel = sim.make_parameter("velocity", shared=True)
        res = sim.rollout(None, 10, lambda t, obs: torch.full((1, 1), 0.3, dtype=D64), checkpoint_every=every)
        loss = res.state.x[..., 0].square().sum() + res.state.Jp.sum() + res.state.F.sum()
        params = [p for _, p in sorted(sim.named_parameters())]
        grads.append(torch.autograd.grad(loss, params))
        finals.append(res.state.fields())
        assert vel.shape == (2,)
    assert all(torch.equal(a, b) for a, b in zip(*finals))
    assert all(torch.equal(a, b) for a, b in zip(*grads))
    assert all(bool(torch.isfinite(g).all()) for g in grads[0])


def test_friction_angle_gradient_matches_finite_differences():
    # A sand block sheared and compressed: it flows on the Drucker-Prager cone, whose slope is the angle.
    bed = sand_bed((0.3, 0.3), (0.5, 0.45), dx=DX, E=300.0, friction_angle=25.0)
    y = bed.positions[:, 1]
    vel = torch.stack([4.0 * (y - 0.375), -1.0 * (y - 0.375)], -1)  # shear with compression: on the cone
    sim = _sim(bed, velocity=vel, gravity=0.0)
    raw = sim.make_parameter("friction_angle", shared=True)
    w = torch.linspace(-1.0, 1.0, sim.n_particles, dtype=D64)

    def loss() -> torch.Tensor:
        s = sim.rollout(None, 8).state
        return (s.x[0, :, 0] * w).sum() + s.F[0, :, 0, 1].sum()

    g, = torch.autograd.grad(loss(), raw)
    h = 1e-5
    with torch.no_grad():
        raw += h
        up = loss()
        raw -= 2 * h
        down = loss()
        raw += h
    fd = (up - down) / (2 * h)
    assert abs(float(fd)) > 1e-6
    assert abs(float(g) - float(fd)) <= 1e-5 * abs(float(fd)) + 1e-9, (float(g), float(fd))


def test_make_parameter_of_the_plastic_quantities():
    sim = _sim()
    for name, lo, hi in (("yield_stress", 0.0, None), ("friction_angle", 0.0, 90.0), ("theta_c", 0.0, 1.0),
                         ("theta_s", 0.0, None), ("xi", 0.0, None), ("Jp", 0.0, None)):
        before = sim.quantity(name).detach().clone()
        p = sim.make_parameter(name)
        assert p.shape == (sim.n_particles,) and torch.allclose(sim.quantity(name), before, rtol=1e-12)
        with torch.no_grad():
            p.add_(5.0)  # an update keeps the value in its range (far enough, float64 rounds to the bound)
        v = sim.quantity(name)
        assert bool((v > lo).all()) and (hi is None or bool((v < hi).all())) or name in ("theta_s", "xi")
        with torch.no_grad():
            p.sub_(5.0)
    res = sim.rollout(None, 4, lambda t, obs: torch.full((1, 1), 0.3, dtype=D64))
    (res.state.x.square().sum() + res.state.Jp.sum()).backward()
    sand = sim.material_id == MATERIAL_IDS["sand"]
    g = sim.raw_friction_angle.grad
    assert bool(torch.isfinite(g).all()) and float(g[sand].abs().max()) > 0 and float(g[~sand].abs().max()) == 0
    # A shared parameter starts at the mean of the particles that read it.
    sim2 = _sim(Robot.combine(sand_bed((0.2, 0.2), (0.5, 0.3), dx=DX, friction_angle=20.0),
                              sand_bed((0.5, 0.2), (0.8, 0.3), dx=DX, friction_angle=40.0),
                              box((0.3, 0.35), (0.1, 0.1), dx=DX)))
    sim2.make_parameter("friction_angle", shared=True)
    assert 20.0 < float(sim2.quantity("friction_angle").detach()[0]) < 40.0
    elastic = _sim(box((0.3, 0.3), (0.1, 0.1), dx=DX))
    with pytest.raises(ValueError, match="does not store 'yield_stress' \\(no particle's model reads it\\)"):
        elastic.make_parameter("yield_stress")


def test_bad_material_arguments():
    pts = box((0.3, 0.3), (0.1, 0.1), dx=DX).positions
    kw = dict(grid=Grid(DX, 16), dt=5e-4, E=300.0, nu=0.3, density=1.0, dtype=D64)
    with pytest.raises(ValueError, match="material must be one of"):
        Simulator(pts, material="goo", **kw)
    with pytest.raises(ValueError, match="friction_angle is required"):
        Simulator(pts, material="sand", **kw)
    with pytest.raises(ValueError, match=r"friction_angle must be in \(0, 90\) degrees .*= 95.0"):
        Simulator(pts, material=MaterialField.of("sand", len(pts), friction_angle=95.0), **kw)
    with pytest.raises(ValueError, match="yield_stress must be finite and > 0"):
        Simulator(pts, material=MaterialField.of("von_mises", len(pts), yield_stress=0.0), **kw)
    with pytest.raises(ValueError, match="Jp must be finite and > 0"):
        Simulator(pts, material=MaterialField.of("snow", len(pts), Jp=-1.0), **kw)
    with pytest.raises(ValueError, match=r"Sand: friction_angle .* must be in \(0, 90\) degrees, got 95"):
        Simulator(pts, material=Sand(friction_angle=95.0), **kw)
    ok = Simulator(pts, material=Sand(friction_angle=30.0), **kw)
    assert ok.material == "sand" and set(ok.plastic_kwargs()) == {"friction_angle"}
