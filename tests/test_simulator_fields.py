"""Contact fields inside the Simulator and the Robot: a robot's parts become bodies of their own
(``Robot.combine(..., separate_fields=True)``, saved and loaded), the simulator's rollout is the loop of
``mpm_step(..., field=, field_friction=)`` (bitwise on the kernels, and the reference agrees), a scene of one
field is bitwise the single-field scene, fields change the physics where they should (a block slides on a
frictionless block, sticks on one field), the pair friction is learnable (gradcheck, checkpointed rollouts
bitwise), free rigid bodies and fields run in one step, and bad contact arguments are refused by name."""
from __future__ import annotations

import numpy as np
import pytest
import torch

import torchmpm
from torchmpm import Grid, Simulator, Walls
from torchmpm.bodies import RigidBodies, RigidBody
from torchmpm.colliders import Box
from torchmpm.reference import mpm_step as reference_step
from torchmpm.robot import Robot, box

pytestmark = pytest.mark.filterwarnings("ignore::torchmpm.bodies.LightBodyWarning")

D = torch.float64
R, DX = 32, 1 / 32
FLOOR = 3 * DX


def _blocks(n=8, lower_width=8):
    """Two blocks of n x n particles (the lower one ``lower_width`` wide), one on the other, the upper
    one moving right at 1 and down at 0.3; ``(x, field, velocity)``, the lower block's particles first.

    Down: at a node where the fields slide with no normal approach (l_n = 0 to rounding) a sticky pair
    switches between stopping and keeping v_rel on the sign of rounding noise (docs/physics.md), so
    the kernels and the reference, which sum in other orders, could take different branches there."""
    h = DX / 2
    ax = torch.arange(n, dtype=D) * h + h / 2
    wide = torch.arange(lower_width, dtype=D) * h + h / 2
    lower = torch.stack(torch.meshgrid(wide + 0.30, ax + FLOOR, indexing="ij"), -1).reshape(-1, 2)
    upper = torch.stack(torch.meshgrid(ax + 0.32, ax + FLOOR + n * h, indexing="ij"), -1).reshape(-1, 2)
    x = torch.cat([lower, upper])
    field = torch.cat([torch.zeros(len(lower), dtype=torch.long), torch.ones(len(upper), dtype=torch.long)])
    vel = torch.zeros_like(x)
    vel[len(lower):, 0] = 1.0
    vel[len(lower):, 1] = -0.3
    return x, field, vel


def _sim(step_fn=None, field="two", friction=0.0, lower_width=8, **kw):
    x, f, vel = _blocks(lower_width=lower_width)
    field = {"two": f, "one": torch.zeros_like(f), "none": None}[field]
    return Simulator(x, grid=Grid(DX, R), walls=Walls(friction=float("inf")), dt=5e-4, E=300.0, nu=0.3,
                     density=1.0, velocity=vel, gravity=-9.8, dtype=D, step_fn=step_fn, field=field,
                     field_friction=None if field is None else friction, **kw)


def _max_rel(a, b) -> float:
    return float((a - b).abs().max()) / (1 + float(b.abs().max()))


# ---------------------------------------------------------------------------------------------- the robot


def test_combine_separate_fields_numbers_parts_and_round_trips(tmp_path):
    a = box((0.2, 0.2), (0.1, 0.1), dx=DX)
    b = box((0.2, 0.4), (0.1, 0.1), dx=DX)
    two = Robot(b.positions, particle_volume=b.particle_volume, field=torch.arange(b.n_particles) % 2)
    joined = Robot.combine(a, b)
    assert joined.n_fields == 1 and int(joined.field.abs().sum()) == 0
    parts = Robot.combine(a, two, b, separate_fields=True)
    na, nb = a.n_particles, b.n_particles
    assert parts.n_fields == 4
    assert torch.equal(parts.field[:na], torch.zeros(na, dtype=torch.long))
    assert torch.equal(parts.field[na:na + nb], 1 + torch.arange(nb) % 2)
    assert torch.equal(parts.field[na + nb:], torch.full((nb,), 3))
    assert "4 contact fields" in parts.summary()
    back = Robot.load(parts.save(tmp_path / "parts"))
    assert torch.equal(back.field, parts.field)
    assert torch.equal(parts.translate((0.01, 0.0)).field, parts.field)


def test_robot_field_is_checked():
    a = box((0.2, 0.2), (0.1, 0.1), dx=DX)
    n = a.n_particles
    with pytest.raises(ValueError, match=r"field must hold field indices >= 0, got field\[0\] = -1"):
        Robot(a.positions, particle_volume=a.particle_volume, field=-torch.ones(n, dtype=torch.long))
    with pytest.raises(ValueError, match=rf"field must be an int or have shape \[{n}\]"):
        Robot(a.positions, particle_volume=a.particle_volume, field=torch.zeros(n + 1, dtype=torch.long))
    with pytest.raises(TypeError, match="field must hold integer field indices"):
        Robot(a.positions, particle_volume=a.particle_volume, field=np.full(n, 0.5))


# ---------------------------------------------------------------------------------------------- the step


@pytest.mark.parametrize("friction", [0.0, 0.4, float("inf")])
def test_rollout_is_the_loop_of_mpm_step_with_fields(friction):
    sim = _sim(friction=friction)
    s0 = sim.initial_state(2)
    got = sim.rollout(s0, 30).state
    s = tuple(s0[:4])
    for _ in range(30):
        s = torchmpm.mpm_step(*s, **sim.step_kwargs(), **sim.scene_kwargs(), field=sim.field,
                              field_friction=friction)
    assert all(torch.equal(a, b) for a, b in zip(got[:4], s))
    ref = _sim(step_fn=reference_step, friction=friction).rollout(s0, 30).state
    assert max(_max_rel(a, b) for a, b in zip(got[:4], ref[:4])) < 1e-10


def test_one_field_is_the_single_field_scene_bitwise():
    a = _sim(field="one", friction=0.3).rollout(None, 25).state
    b = _sim(field="none").rollout(None, 25).state
    assert all(torch.equal(u, w) for u, w in zip(a[:4], b[:4]))


def test_a_block_slides_on_a_frictionless_field_and_moves_with_one_field():
    # The upper block starts at 1 to the right. As one field the blocks share the grid's velocity, so
    # the upper one stops against the lower one, which the sticky floor holds; as two frictionless
    # fields it keeps sliding over it.
    n = 64
    one = _sim(field="one").rollout(None, 200).state
    two = _sim(field="two", friction=0.0).rollout(None, 200).state
    slip_one = float(one.v[0, n:, 0].mean() - one.v[0, :n, 0].mean())
    slip_two = float(two.v[0, n:, 0].mean() - two.v[0, :n, 0].mean())
    assert slip_two > 0.6, slip_two
    assert slip_one < 0.5 * slip_two, (slip_one, slip_two)
    assert float(two.x[0, n:, 0].mean() - one.x[0, n:, 0].mean()) > 0.01


def test_from_robot_takes_the_robots_fields():
    x, f, vel = _blocks()
    lower = Robot(x[:64], particle_volume=(DX / 2) ** 2, E=300.0, density=1.0)
    upper = Robot(x[64:], particle_volume=(DX / 2) ** 2, E=300.0, density=1.0)
    scene = Robot.combine(lower, upper, separate_fields=True)
    sim = Simulator.from_robot(scene, grid=Grid(DX, R), walls=Walls(friction=float("inf")), dt=5e-4,
                               velocity=vel, dtype=D, field_friction=0.2)
    assert sim.n_fields == 2 and torch.equal(sim.field, f)
    assert torch.equal(sim.rollout(None, 10).state.x, _sim(friction=0.2).rollout(None, 10).state.x)


# ---------------------------------------------------------------------------------------------- gradients


def _friction_loss(sim, steps=40, checkpoint_every=None):
    out = sim.rollout(None, steps, checkpoint_every=checkpoint_every).state
    return out.x[0, 64:, 0].mean() + 0.1 * out.v.square().mean()


def test_learnable_pair_friction_gradcheck_and_reference():
    sims = [_sim(friction=0.3), _sim(step_fn=reference_step, friction=0.3)]
    raws = [s.make_parameter("field_friction") for s in sims]
    assert raws[0].shape == () and abs(float(sims[0].field_friction.detach()) - 0.3) < 1e-15
    assert any(n == "raw_field_friction" for n, _ in sims[0].named_parameters())
    grads = [torch.autograd.grad(_friction_loss(s), r)[0] for s, r in zip(sims, raws)]
    assert float(grads[0].abs()) > 1e-4, "the friction must matter: the upper block slides on the lower one"
    assert abs(float(grads[0] - grads[1])) <= 1e-10 * abs(float(grads[1]))

    # float64 gradcheck of the rollout in the coefficient itself (a 0-dim tensor as field_friction).
    def f(c):
        out = _sim(friction=c).rollout(None, 12).state
        return out.x[0, 64:, 0].mean(), out.v.square().mean()

    c = torch.tensor(0.3, dtype=D, requires_grad=True)
    assert torch.autograd.gradcheck(f, (c,), eps=1e-6, atol=1e-7, rtol=1e-5)


def test_pair_friction_matrix_as_a_parameter_gradcheck():
    # A [K, K] nn.Parameter given as field_friction: float64 gradcheck of the rollout in its entries
    # (symmetrised, as the step requires a symmetric matrix) on the kernels.
    sim = _sim(friction=torch.nn.Parameter(torch.full((2, 2), 0.3, dtype=D)))
    assert [n for n, _ in sim.named_parameters()] == ["field_friction_param"]
    assert float(torch.autograd.grad(sim.rollout(None, 10).state.x[0, 64:, 0].mean(), sim.field_friction)[0].abs().sum()) > 0

    def f(c01):
        mat = torch.stack([torch.stack([c01 * 0 + 0.3, c01]), torch.stack([c01, c01 * 0 + 0.3])])
        out = _sim(friction=mat).rollout(None, 10).state
        return out.x[0, 64:, 0].mean(), out.v.square().mean()

    assert torch.autograd.gradcheck(f, (torch.tensor(0.3, dtype=D, requires_grad=True),), eps=1e-6, atol=1e-7,
                                    rtol=1e-5)


def test_checkpointed_rollout_gives_bitwise_gradients_to_the_pair_friction():
    sim = _sim(friction=0.3)
    raw = sim.make_parameter("field_friction")
    E = sim.make_parameter("E")
    grads = [torch.autograd.grad(_friction_loss(sim, 30, every), (raw, E)) for every in (None, 7)]
    assert all(torch.equal(a, b) for a, b in zip(*grads))
    assert float(grads[0][0].abs()) > 0 and float(grads[0][1].abs().max()) > 0


# ---------------------------------------------------------------------------------------------- with bodies


def _sim_with_body(step_fn=None, mass=0.05):
    # A free box on the lower block (16 particles wide), in the way of the upper one (8 wide).
    body = RigidBodies([RigidBody(Box([0.03, 0.02], position=[0.50, FLOOR + 0.125 + 0.022], friction=0.5),
                                  mass=mass, contact_friction=0.4)])
    return _sim(step_fn=step_fn, friction=0.3, lower_width=16, bodies=body)


def test_free_bodies_and_fields_in_one_step_match_the_reference():
    # The upper block slides into a free box resting on the lower block: the box is pushed (it moves
    # right), and the kernels and the reference agree on the particles and the body over 80 steps.
    a = _sim_with_body().rollout(None, 80).state
    b = _sim_with_body(step_fn=reference_step).rollout(None, 80).state
    assert max(_max_rel(u, w) for u, w in zip(a[:4], b[:4])) < 1e-10
    assert max(_max_rel(u, w) for u, w in zip(a.bodies[:4], b.bodies[:4])) < 1e-10
    assert float(a.bodies.u[0, 0, 0]) > 1e-3, "the sliding block must push the box"


def test_gradients_with_bodies_and_fields_reach_friction_and_body_mass():
    sims = [_sim_with_body(), _sim_with_body(step_fn=reference_step)]
    grads = []
    for sim in sims:
        raw = sim.make_parameter("field_friction")
        mass = torch.tensor(0.05, dtype=D, requires_grad=True)
        sim.bodies.bodies[0].mass = mass
        out = sim.rollout(None, 80).state
        loss = out.bodies.t[..., 0].sum() + out.x[0, 128:, 0].mean()
        grads.append(torch.autograd.grad(loss, (raw, mass)))
    for g, r in zip(*grads):
        assert float(g.abs()) > 0
        assert abs(float(g - r)) <= 1e-9 * abs(float(r))


# ---------------------------------------------------------------------------------------------- errors


def test_bad_contact_arguments_are_refused():
    x, f, vel = _blocks()
    common = dict(grid=Grid(DX, R), dt=5e-4, E=300.0, nu=0.3, density=1.0, dtype=D)
    with pytest.raises(ValueError, match="field_friction and field_contact_distance need field"):
        Simulator(x, field_friction=0.3, **common)
    with pytest.raises(ValueError, match=r"field must have shape \[128\]"):
        Simulator(x, field=f[:10], **common)
    with pytest.raises(ValueError, match="field_friction must hold coefficients >= 0"):
        Simulator(x, field=f, field_friction=-0.1, **common)
    with pytest.raises(ValueError, match="field_contact_distance must be a length >= 0"):
        Simulator(x, field=f, field_contact_distance=-1.0, **common)
    one = Simulator(x, field=torch.zeros_like(f), **common)
    with pytest.raises(ValueError, match="this scene has one contact field"):
        one.make_parameter("field_friction")
    sticky = Simulator(x, field=f, field_friction=float("inf"), **common)
    with pytest.raises(ValueError, match=r"must be finite and > 0 to be learned"):
        sticky.make_parameter("field_friction")
