"""Free rigid bodies inside the Simulator: its steps are the coupled step (bitwise what coupled_rollout gives),
checkpointed rollouts give bitwise the same gradients, gradients reach the body's mass, initial pose and
velocity, the controller and the material (float64 gradcheck), the body state travels in State (recorded,
exported, rendered, observed), and bad body states are refused with what was expected."""
from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from torchmpm import Grid, Simulator
from torchmpm.bodies import BodyState, RigidBodies, RigidBody, coupled_rollout
from torchmpm.colliders import Box
from torchmpm.controllers import SinusoidController
from torchmpm.reference import mpm_step as reference_step
from torchmpm.simulator import State
from torchmpm.step import prepare_step

pytestmark = pytest.mark.filterwarnings("ignore::torchmpm.bodies.LightBodyWarning")

D = torch.float64
R, DX = 32, 1 / 32
FLOOR = 3 * DX


def _same(a, b) -> bool:
    return (a is None and b is None) or (a is not None and b is not None and torch.equal(a, b))


def _block(n=8, corner=(0.41, 0.165)):
    h = DX / 2
    ax = torch.arange(n, dtype=D) * h + h / 2
    return torch.stack(torch.meshgrid(ax + corner[0], ax + corner[1], indexing="ij"), -1).reshape(-1, 2)


def _bodies(mass=0.05, position=None, friction=0.5):
    pos = [0.47, FLOOR + 0.03 + 0.002] if position is None else position
    return RigidBodies([RigidBody(Box([0.06, 0.03], position=pos, friction=friction), mass=mass,
                                  contact_friction=0.4)])


def _sim(bodies, step_fn=None, **kw):
    """An actuated elastic block (one actuator) falling onto a free box resting on the floor."""
    x = _block()
    N = x.shape[0]
    return Simulator(x, grid=Grid(DX, R), dt=5e-4, E=300.0, nu=0.3, density=1.0, velocity=[0.0, -2.0],
                     group=torch.zeros(N, dtype=torch.long), fibers=[[0.0, 1.0]], strength=20.0, dtype=D,
                     bodies=bodies, step_fn=step_fn, **kw)


def test_simulator_rollout_is_the_coupled_rollout():
    # The simulator's steps are coupled_step's (one home of the coupling): bitwise the same as
    # coupled_rollout over the same prepared step, and the body moves (it is hit and pushed down).
    bodies = _bodies()
    sim = _sim(bodies)
    s0 = sim.initial_state(1)
    got = sim.rollout(s0, 40).state
    step = prepare_step(*s0[:4], **sim.step_kwargs(), **sim.scene_kwargs())
    want, want_b = coupled_rollout(step, tuple(s0[:4]), bodies, s0.bodies, 40)
    assert all(torch.equal(a, b) for a, b in zip(got, want))
    assert all(torch.equal(a, b) for a, b in zip(got.bodies[:4], want_b[:4]))
    assert torch.equal(got.bodies.contact, want_b.contact)
    assert float(got.x[0, :, 1].min()) < float(got.bodies.t[0, 0, 1]) + 0.03 + 2 * DX, "the block must reach the box"
    assert float(got.bodies.contact[..., 0].abs().max()) > 0, "the box must rest on the floor (contact impulses)"


def test_step_repeated_equals_rollout_with_bodies():
    sim = _sim(_bodies())
    s = s0 = sim.initial_state(2)
    for t in range(6):
        s = sim.step(s, t=t)
    r = sim.rollout(s0, 6).state
    assert all(_same(a, b) for a, b in zip(s.fields(), r.fields()))
    assert s.bodies is not None and s.bodies.t.shape == (2, 1, 2)


def test_reference_step_fn_with_bodies_matches_the_kernels():
    bodies = _bodies()
    a = _sim(bodies).rollout(None, 40).state
    b = _sim(bodies, step_fn=reference_step).rollout(None, 40).state
    for u, w in zip(a.fields(), b.fields()):
        assert (u is None) == (w is None)
        if u is not None:
            assert float((u - w).abs().max()) <= 1e-10 * (1 + float(w.abs().max()))


def _losses(sim, ctrl, mass, t0, u0, checkpoint_every=None, steps=40):
    s0 = sim.initial_state(1)
    bs = s0.bodies
    s0 = s0._replace(bodies=BodyState(t0.view(1, 1, 2), bs.Q, u0.view(1, 1, 2), bs.w))
    sim.bodies.bodies[0].mass = mass
    out = sim.rollout(s0, steps, ctrl, checkpoint_every=checkpoint_every).state
    return out.bodies.t.square().sum() + 0.3 * out.bodies.u.sum() + 0.1 * out.x[..., 0].mean() + out.v.square().mean()


def test_checkpointed_rollout_gives_bitwise_gradients_to_bodies_controller_and_material():
    torch.manual_seed(0)
    sim = _sim(_bodies())
    E = sim.make_parameter("E")
    ctrl = SinusoidController(sim.n_actuators, dt=sim.dt, n_sin=2, omega=30.0).to(D)
    leaves = [torch.tensor(0.05, dtype=D, requires_grad=True), torch.tensor([0.47, FLOOR + 0.032], dtype=D,
                                                                              requires_grad=True),
              torch.tensor([0.1, 0.0], dtype=D, requires_grad=True)]
    params = leaves + [E] + list(ctrl.parameters())
    grads = []
    for every in (None, 7):
        loss = _losses(sim, ctrl, *leaves, checkpoint_every=every)
        grads.append(torch.autograd.grad(loss, params))
    for a, b in zip(*grads):
        assert torch.equal(a, b)
    # Every one of them gets a gradient: the body's mass, initial pose and velocity, the material, the controller.
    assert all(float(g.abs().max()) > 0 for g in grads[0]), [float(g.abs().max()) for g in grads[0]]


def test_gradcheck_through_simulator_rollout_with_a_body():
    # float64 gradcheck of the simulator's rollout (kernels, 12 steps from just above the box) in the body's
    # mass, initial position and velocity and the particles' initial velocity.
    bodies = _bodies()
    sim = _sim(bodies)
    s0 = sim.initial_state(1)
    lifted = s0.x - torch.tensor([0.0, 0.04], dtype=D)  # the block starts touching the box

    def f(mass, t0, u0, v0):
        bodies.bodies[0].mass = mass
        b = s0.bodies
        s = State(lifted, v0, s0.C, s0.F, bodies=BodyState(t0.view(1, 1, 2), b.Q, u0.view(1, 1, 2), b.w))
        out = sim.rollout(s, 12).state
        return out.bodies.t.sum(), out.bodies.u.square().sum(), 0.1 * out.x.sum() + out.v.square().mean()

    args = (torch.tensor(0.05, dtype=D, requires_grad=True),
            torch.tensor([0.47, FLOOR + 0.032], dtype=D, requires_grad=True),
            torch.tensor([0.05, 0.0], dtype=D, requires_grad=True), s0.v.clone().requires_grad_())
    assert torch.autograd.gradcheck(f, args, eps=1e-6, atol=1e-6, rtol=1e-5)
    assert float(torch.autograd.grad(f(*args)[1], args[0])[0].abs()) > 0, "the mass must matter here"


def test_a_learnable_mass_is_a_parameter_of_the_simulator():
    mass = torch.nn.Parameter(torch.tensor(0.05, dtype=D))
    sim = _sim(_bodies(mass=mass))
    assert any(p is mass for p in sim.parameters())
    sim.rollout(None, 30).state.bodies.u.sum().backward()
    assert mass.grad is not None and float(mass.grad.abs()) > 0


def test_observation_holds_each_body_pose_and_velocity():
    sim = _sim(_bodies())
    s = sim.rollout(None, 20).state
    obs = sim.observe(s, target=[0.5, 0.5])
    assert obs.shape == (1, sim.observation_dim(with_target=True)) == (1, 4 + 7 + 2)
    b = s.bodies
    body = obs[0, 4:11]
    assert torch.equal(body[:2], b.t[0, 0]) and torch.equal(body[2:4], b.Q[0, 0, :, 0])
    assert torch.equal(body[4:6], b.u[0, 0]) and torch.equal(body[6:7], b.w[0, 0])
    assert torch.equal(obs[0, 11:], torch.tensor([0.5, 0.5], dtype=D))


def test_record_bodies_export_and_render(tmp_path):
    from torchmpm.viz import render_frame_2d
    from torchmpm.viz.colliders import BODY_COLOR
    from torchmpm.viz.export import collider_mesh, export_rollout

    bodies = _bodies()
    sim = _sim(bodies)
    res = sim.rollout(None, 5, record=("x", "bodies"))
    assert res.bodies.t.shape == (5, 1, 1, 2) and res["bodies"] is res.bodies
    assert torch.equal(res.bodies.t[-1], res.state.bodies.t) and torch.equal(res.bodies.Q[-1], res.state.bodies.Q)
    paths = export_rollout(tmp_path, res["x"], bodies=(bodies, res.bodies))
    assert sum(os.path.basename(p).startswith("bodies_") for p in paths) == 5
    with open(tmp_path / "bodies_00004.ply", "rb") as f:
        head, body = f.read().split(b"end_header\n", 1)
    n_vert = int(head.split(b"element vertex ")[1].split(b"\n")[0])
    verts = np.frombuffer(body[:12 * n_vert], dtype="<f4").reshape(n_vert, 3)
    want, _ = collider_mesh(bodies.colliders(res.state.bodies)[0])
    assert np.allclose(verts, want, atol=1e-6)  # the box at its last pose
    img = render_frame_2d(res.state.x[0], resolution=64, bodies=(bodies, res.state.bodies))
    cx, cy = (float(c) for c in res.state.bodies.t[0, 0])
    pixel = img[int((1 - cy) * 64), int(cx * 64)]
    assert np.allclose(pixel / 255.0, BODY_COLOR, atol=0.01)  # the box's centre is drawn in the body colour
    with pytest.raises(ValueError, match=r"one entry per frame"):
        export_rollout(tmp_path, res["x"], bodies=(bodies, res.state.bodies))


def test_bad_body_states_are_refused():
    bodies = _bodies()
    sim = _sim(bodies)
    s = sim.initial_state(2)
    with pytest.raises(ValueError, match=r"state has no bodies but this scene has 1 free rigid body"):
        sim.rollout(State(*s[:4]), 2)
    with pytest.raises(ValueError, match=r"state carries bodies but this simulator has none"):
        _sim(None).rollout(State(*_sim(None).initial_state(2)[:4], bodies=s.bodies), 2)
    wrong = s._replace(bodies=s.bodies._replace(u=torch.zeros(2, 1, 3, dtype=D)))
    with pytest.raises(ValueError, match=r"state.bodies.u must have shape \[B, 1, 2\] .*got \[2, 1, 3\]"):
        sim.rollout(wrong, 2)
    one = s._replace(bodies=bodies.initial_state(1))
    with pytest.raises(ValueError, match=r"state.bodies has batch 1 but the particles have 2"):
        sim.step(one)
    f32 = s._replace(bodies=bodies.initial_state(2, torch.float32))
    with pytest.raises(TypeError, match=r"state.bodies.t has dtype torch.float32 but the particles have torch.float64"):
        sim.rollout(f32, 2)
    with pytest.raises(TypeError, match=r"bodies must be a torchmpm.bodies.RigidBodies, got list"):
        _sim(list(bodies.bodies))
    flat = RigidBodies([RigidBody(Box([0.05] * 3, position=[0.5] * 3), mass=1.0)])
    with pytest.raises(ValueError, match=r"bodies are 3D but the particles are 2D"):
        _sim(flat)
    with pytest.raises(ValueError, match=r"record=\('bodies',\) needs a state with free bodies"):
        _sim(None).rollout(None, 2, record=("bodies",))


def test_state_fields_round_trip_with_bodies():
    s = _sim(_bodies()).rollout(None, 2).state
    assert len(s.fields()) == 10
    back = State(*s.fields())
    assert all(_same(a, b) for a, b in zip(back.fields(), s.fields()))
    d = s.detach()
    assert not d.bodies.t.requires_grad and d.bodies.contact is not None
    with pytest.raises(TypeError, match=r"the 4 or 5 fields"):
        State(*s[:4], None, s.bodies.t)
