"""Simulator(colliders=...): static, scripted and learnable trajectories, with checkpointing."""
import math

import pytest
import torch

import torchmpm
from torchmpm import Simulator
from torchmpm import colliders as C
from torchmpm.colliders.motion import ColliderGroup, LearnableTrajectory, ScriptedColliders, as_schedule
from torchmpm.simulator import Grid

D64 = torch.float64


def _block(dim=2, n=6):
    axes = [torch.linspace(0.40, 0.52, n, dtype=D64)] * dim
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim)


def _sim(colliders, dim=2, **kw):
    return Simulator(_block(dim), grid=Grid(1 / 24, 24), dt=5e-4, E=200.0, nu=0.3, density=1.0,
                     colliders=colliders, dtype=D64, **kw)


def _manual(sim, colliders_of, steps):
    state = sim.initial_state(1)
    for t in range(steps):
        state = torchmpm.mpm_step(*state, **sim.step_kwargs(), **sim.scene_kwargs(), colliders=colliders_of(t))
    return state


def test_static_collider_matches_bare_steps():
    floor = C.HalfSpace([0.0, 1.0], position=[0.0, 0.38], friction=0.5)
    sim = _sim(floor)
    got = sim.rollout(None, 30).state
    want = _manual(sim, lambda t: [floor], 30)
    assert all(torch.equal(a, b) for a, b in zip(got, want))
    free = _sim(None).rollout(None, 30).state
    assert not torch.equal(got.x, free.x)


def test_scripted_collider_follows_the_step():
    def paddle(t):  # a disc pushed up from below, velocity consistent with its position
        return C.Sphere(0.05, position=[0.46, 0.33 + 0.4 * t * 5e-4], velocity=[0.0, 0.4])

    sim = _sim(paddle)
    assert isinstance(sim.colliders, ScriptedColliders)
    got = sim.rollout(None, 25).state
    want = _manual(sim, lambda t: [paddle(t)], 25)
    assert all(torch.equal(a, b) for a, b in zip(got, want))


def test_learnable_trajectory_is_consistent_and_registered():
    dt = 5e-4
    box = C.Box([0.05, 0.02], position=[0.46, 0.36], angle=0.1, velocity=[0.1, 0.3], angular_velocity=0.5)
    traj = LearnableTrajectory(box, 20, dt, dtype=D64)
    with torch.no_grad():
        traj.velocity.add_(0.1 * torch.randn(20, 2, dtype=D64))
        traj.angular_velocity.add_(torch.randn(20, dtype=D64))
    for k in range(19):
        a, b = traj.at(k)[0].advanced(dt), traj.at(k + 1)[0]
        assert torch.allclose(a.t, b.t, atol=1e-15) and torch.allclose(a.Q, b.Q, atol=1e-14)
        assert torch.equal(traj.at(k)[0].u, traj.velocity[k])
    sim = _sim(traj)
    names = {n for n, _ in sim.named_parameters()}
    assert {"colliders.velocity", "colliders.angular_velocity"} <= names


def test_learnable_trajectory_3d_consistent():
    dt = 1e-3
    traj = LearnableTrajectory(C.Capsule([0.05, 0.0, 0.0], 0.02, position=[0.4, 0.3, 0.4]), 6, dt, dtype=D64)
    with torch.no_grad():
        traj.angular_velocity.copy_(torch.randn(6, 3, dtype=D64))
    for k in range(5):
        a, b = traj.at(k)[0].advanced(dt), traj.at(k + 1)[0]
        assert torch.allclose(a.Q, b.Q, atol=1e-14) and torch.allclose(a.t, b.t, atol=1e-15)


@pytest.mark.parametrize("every", [None, 4])
def test_learnable_trajectory_gradients_with_checkpointing(every):
    steps = 16
    traj = LearnableTrajectory(C.Sphere(0.05, position=[0.46, 0.33], velocity=[0.0, 1.0]), steps, 5e-4, dtype=D64)
    sim = _sim(traj)
    out = sim.rollout(None, steps, checkpoint_every=every).state
    out.x[..., 1].mean().backward()
    g = traj.velocity.grad.clone()
    assert float(g[:, 1].abs().max()) > 0
    traj.zero_grad()
    ref = sim.rollout(None, steps).state
    ref.x[..., 1].mean().backward()
    assert torch.equal(g, traj.velocity.grad)


def test_collider_group_and_bad_schedules():
    floor = C.HalfSpace([0.0, 1.0], position=[0.0, 0.3])
    traj = LearnableTrajectory(C.Sphere(0.05, position=[0.46, 0.33]), 4, 5e-4, dtype=D64)
    g = ColliderGroup(floor, traj)
    g.prepare(0, 4)
    assert [type(c).__name__ for c in g.at(2)] == ["HalfSpace", "Sphere"]
    assert len(list(g.parameters())) == 2
    with pytest.raises(ValueError, match="outside the trajectory's 4 steps"):
        traj.at(4)
    with pytest.raises(TypeError, match="colliders must be a Collider"):
        as_schedule(3.0)
    with pytest.raises(TypeError, match="the collider script returned str for step 0"):
        ScriptedColliders(lambda t: "floor").at(0)
    sim = _sim(traj)
    with pytest.raises(ValueError, match=r"covers steps \[0, 5\) but the trajectory has 4"):
        sim.rollout(None, 5)
