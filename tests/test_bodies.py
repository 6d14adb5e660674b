"""Free rigid bodies (docs/physics.md, "Free rigid bodies"): the impulse each collider receives from the
grid (kernels against the reference, forward and VJP), the coupled step (kernels against the reference
over 50 steps, float64 gradcheck through several steps), momentum conservation, the incline law, body
contact, mass properties and the light-body warning."""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from torchmpm import reference
from torchmpm.bodies import (BodyState, ContactSettings, LightBodyWarning, ReferenceStep, RigidBodies, RigidBody,
                             angular_momentum, coupled_step)
from torchmpm.bodies.mass import unit_mass_properties
from torchmpm.colliders import Box, Capsule, HalfSpace, Sphere
from torchmpm.colliders.rotations import axis_angle_to_matrix, rotation_2d
from torchmpm.step import prepare_step

pytestmark = pytest.mark.filterwarnings("ignore::torchmpm.bodies.LightBodyWarning")


def _particles(dim, n, seed, lo=0.35, hi=0.6, speed=0.2, B=1):
    g = torch.Generator().manual_seed(seed)
    x = lo + (hi - lo) * torch.rand(B, n, dim, generator=g, dtype=torch.float64)
    v = speed * torch.randn(B, n, dim, generator=g, dtype=torch.float64)
    C = 0.2 * torch.randn(B, n, dim, dim, generator=g, dtype=torch.float64)
    F = torch.eye(dim, dtype=torch.float64) + 0.02 * torch.randn(B, n, dim, dim, generator=g, dtype=torch.float64)
    return x, v, C, F


def _kw(dim, n, R=12, dt=5e-4, gravity=True, bound=2, friction=0.3):
    return dict(mass=torch.full((n,), 1e-3, dtype=torch.float64), volume=torch.full((n,), 1e-4, dtype=torch.float64),
                mu=torch.full((n,), 50.0, dtype=torch.float64), lam=torch.full((n,), 50.0, dtype=torch.float64),
                dx=1.0 / R, dt=dt, grid_res=(R,) * dim, gravity=((0.0, -9.8, 0.0)[:dim] if gravity else (0.0,) * dim),
                bound=bound, friction=friction)


def _rotation(dim, rot):
    return rotation_2d(rot[0]) if dim == 2 else axis_angle_to_matrix(rot)


# --- the step's impulses ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("friction", [0.0, 0.5, float("inf")])
@pytest.mark.parametrize("shape", ["box", "sphere", "capsule"])
def test_impulses_and_their_vjp_match_the_reference(dim, friction, shape):
    B, n = 2, 60
    x0, v0, C, F = _particles(dim, n, seed=3, B=B)
    kw = _kw(dim, n)
    g = torch.Generator().manual_seed(4)
    t = (torch.tensor([[0.503, 0.497, 0.51][:dim], [0.49, 0.52, 0.5][:dim]], dtype=torch.float64)).requires_grad_()
    u = torch.randn(B, dim, generator=g, dtype=torch.float64).requires_grad_()
    rot = (0.3 * torch.randn(B, 1 if dim == 2 else 3, generator=g, dtype=torch.float64)).requires_grad_()
    w = torch.randn(B, *(() if dim == 2 else (3,)), generator=g, dtype=torch.float64).requires_grad_()
    G = torch.randn(B, 1, 8, generator=g, dtype=torch.float64)
    G[..., 6:] = 0.0  # the touched mass has no gradient

    def collider(t, u, rot, w):
        Q = torch.stack([_rotation(dim, r) for r in rot])
        pose = dict(position=t, rotation=Q, velocity=u, angular_velocity=w, friction=friction)
        if shape == "box":
            return Box([0.1, 0.07, 0.08][:dim], **pose)
        if shape == "sphere":
            return Sphere(0.1, **pose)
        return Capsule([0.06, 0.02, 0.0][:dim], 0.05, **pose)

    def impulse(ref, t, u, rot, w, x, v):
        c = collider(t, u, rot, w)
        if ref:
            out = reference.mpm_step(x, v, C, F, colliders=[c], impulses=True, **kw)
        else:
            out = prepare_step(x, v, C, F, **kw)(x, v, C, F, None, [c], impulses=True)
        return out[-1], out[1]

    args = (t, u, rot, w, x0.clone().requires_grad_(), v0.clone().requires_grad_())
    ik, vk = impulse(False, *args)
    ir, vr = impulse(True, *args)
    assert ik.shape == (B, 1, 8)
    assert float(ir[..., 6].min()) > 0, "the collider must touch some nodes for this test to mean anything"
    torch.testing.assert_close(ik, ir, rtol=1e-12, atol=1e-14)
    # (sticky: the rotation of a shape does not matter, the reference's graph does not use it)
    gk = torch.autograd.grad((ik * G).sum() + vk.sum(), args, allow_unused=True)
    gr = torch.autograd.grad((ir * G).sum() + vr.sum(), args, allow_unused=True)
    for name, a, b, arg in zip(("t", "u", "rot", "w", "x", "v"), gk, gr, args):
        a = torch.zeros_like(arg) if a is None else a
        b = torch.zeros_like(arg) if b is None else b
        assert float((a - b).norm()) <= 1e-11 * float(b.norm()) + 1e-14, name


def test_impulse_rows_of_several_colliders_and_static_ones():
    dim, n = 2, 80
    x, v, C, F = _particles(dim, n, seed=5)
    kw = _kw(dim, n)
    cols = [HalfSpace([0.0, 1.0], position=[0.0, 0.45], friction=0.2), Sphere(0.08, position=[0.45, 0.5]),
            Box([0.05, 0.05], position=[0.56, 0.55], friction=float("inf"))]
    ik = prepare_step(x, v, C, F, **kw)(x, v, C, F, None, cols, impulses=True)[-1]
    ir = reference.mpm_step(x, v, C, F, colliders=cols, impulses=True, **kw)[-1]
    assert ik.shape == (1, 3, 8)
    torch.testing.assert_close(ik, ir, rtol=1e-12, atol=1e-14)
    # Without colliders there is no impulse to return.
    with pytest.raises(ValueError, match="impulses=True needs colliders"):
        prepare_step(x, v, C, F, **kw)(x, v, C, F, None, None, impulses=True)


def test_impulses_are_bitwise_across_thread_counts():
    dim, n = 3, 3000
    x, v, C, F = _particles(dim, n, seed=6, lo=0.2, hi=0.8)
    kw = _kw(dim, n, R=32)
    cols = [Sphere(0.15, position=[0.5, 0.5, 0.5], velocity=[0.1, 0.0, 0.2], friction=0.3)]
    old = torch.get_num_threads()
    out = []
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            out.append(prepare_step(x, v, C, F, **kw)(x, v, C, F, None, cols, impulses=True)[-1])
    finally:
        torch.set_num_threads(old)
    assert torch.equal(out[0], out[1])


# --- the coupled step ------------------------------------------------------------------------------------------

def _coupled_case(dim, use_reference, floor=True, steps=4, seed=1):
    n = 60
    x0, v0, C, F = _particles(dim, n, seed=seed)
    kw = _kw(dim, n)
    cols = [HalfSpace([0.0, 1.0, 0.0][:dim], position=[0.0, 0.3, 0.0][:dim], friction=0.4)] if floor else []
    bodies = RigidBodies([RigidBody(Box([0.1] * dim, position=[0.5] * dim, friction=0.5), mass=0.5)])

    def f(mass, pos, rot, vel, v):
        bodies.bodies[0].mass = mass
        W = 1 if dim == 2 else 3
        bs = BodyState(pos.view(1, 1, dim), _rotation(dim, rot).view(1, 1, dim, dim), vel.view(1, 1, dim),
                       torch.full((1, 1, W), 0.5, dtype=torch.float64))
        step = ReferenceStep(dim, 1, n, **kw) if use_reference else prepare_step(x0, v, C, F, **kw)
        s = (x0, v, C, F)
        for _ in range(steps):
            s, bs = coupled_step(step, *s, bodies, bs, colliders=cols)
        return 0.1 * s[0].sum() + 0.01 * s[1].square().sum(), bs.t.sum(), bs.u.square().sum(), bs.Q.sum(), bs.w.sum()

    args = (torch.tensor(0.5, dtype=torch.float64, requires_grad=True),
            torch.tensor([0.503, 0.497, 0.51][:dim], dtype=torch.float64, requires_grad=True),
            torch.tensor([0.3] if dim == 2 else [0.1, 0.2, 0.3], dtype=torch.float64, requires_grad=True),
            torch.tensor([0.2, -0.1, 0.05][:dim], dtype=torch.float64, requires_grad=True),
            v0.clone().requires_grad_())
    return f, args


@pytest.mark.parametrize("dim", [2, 3])
def test_coupled_step_gradcheck(dim):
    # float64 gradcheck through four coupled steps (the body resting against a floor collider and the
    # particles), with respect to the body's mass, initial position, rotation (an angle / rotation
    # vector), velocity, and the particles' velocities.
    f, args = _coupled_case(dim, use_reference=False)
    assert torch.autograd.gradcheck(f, args, eps=1e-6, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("dim", [2, 3])
def test_coupled_gradients_match_the_reference(dim):
    fk, args = _coupled_case(dim, use_reference=False)
    fr, _ = _coupled_case(dim, use_reference=True)
    for i in range(5):
        gk = torch.autograd.grad(fk(*args)[i], args, allow_unused=True)
        gr = torch.autograd.grad(fr(*args)[i], args, allow_unused=True)
        for a, b in zip(gk, gr):
            assert (a is None) == (b is None)
            if b is not None:
                assert float((a - b).norm()) <= 1e-11 * float(b.norm()) + 1e-15


@pytest.mark.parametrize("dim", [2, 3])
def test_coupled_step_matches_the_reference_over_50_steps(dim):
    n = 200 if dim == 2 else 300
    x, v, C, F = _particles(dim, n, seed=7, lo=0.3, hi=0.6)
    kw = _kw(dim, n, R=16, dt=3e-4)
    floor = HalfSpace([0.0, 1.0, 0.0][:dim], position=[0.0, 0.25, 0.0][:dim], friction=0.4)
    bodies = RigidBodies([
        RigidBody(Sphere(0.07, position=[0.45, 0.62, 0.5][:dim], velocity=[0.3, -0.5, 0.1][:dim], friction=0.3),
                  density=400.0),
        RigidBody(Box([0.06, 0.04, 0.05][:dim], position=[0.6, 0.4, 0.45][:dim], friction=float("inf"),
                      **({"angle": 0.4} if dim == 2 else {"axis_angle": [0.2, -0.1, 0.4]})), density=300.0)])
    bs = bodies.initial_state()
    sk, bk = (x, v, C, F), bs
    sr, br = (x, v, C, F), bs
    kstep, rstep = prepare_step(x, v, C, F, **kw), ReferenceStep(dim, 1, n, **kw)
    for _ in range(50):
        sk, bk = coupled_step(kstep, *sk, bodies, bk, colliders=[floor])
        sr, br = coupled_step(rstep, *sr, bodies, br, colliders=[floor])
    for a, b in zip(tuple(sk) + tuple(bk), tuple(sr) + tuple(br)):
        assert float((a - b).norm()) <= 1e-10 * float(b.norm())
    assert float((bk.t - bs.t).norm()) > 1e-3, "the bodies must move for this test to mean anything"


@pytest.mark.parametrize("dim", [2, 3])
def test_particles_and_bodies_conserve_momentum(dim):
    # No gravity, nothing near the walls: particles (with their affine term) plus an anisotropic, spinning
    # body conserve linear and angular momentum to rounding.
    n = 400
    x, v, C, F = _particles(dim, n, seed=8, lo=0.35, hi=0.65, speed=0.5)
    kw = _kw(dim, n, R=24, dt=2e-4, gravity=False, bound=2)
    shape = Box([0.09, 0.04, 0.06][:dim], position=[0.5, 0.5, 0.5][:dim], velocity=[0.2, -0.1, 0.1][:dim],
                angular_velocity=(3.0 if dim == 2 else [2.0, -1.0, 3.0]), friction=0.4,
                **({"angle": 0.3} if dim == 2 else {"axis_angle": [0.3, 0.1, -0.2]}))
    bodies = RigidBodies([RigidBody(shape, mass=0.05)])
    bs = bodies.initial_state()
    m = kw["mass"].view(1, -1, 1)
    dx = kw["dx"]
    M = bodies.masses(torch.float64, "cpu")
    I_b = bodies.inertias(torch.float64, "cpu")

    def momenta(s, b):
        x, v, C = s[0], s[1], s[2]
        P = (m * v).sum((0, 1)) + (M.view(1, -1, 1) * b.u).sum((0, 1))
        A = C - C.mT
        ax = A[..., 1, 0].unsqueeze(-1) if dim == 2 else torch.stack((A[..., 2, 1], A[..., 0, 2], A[..., 1, 0]), -1)
        from torchmpm.bodies.dynamics import cross
        Lp = (cross(x, m * v) + m * dx * dx / 4 * ax).sum((0, 1))
        Lb = (cross(b.t, M.view(1, -1, 1) * b.u) + angular_momentum(b, I_b)).sum((0, 1))
        return P, Lp + Lb

    step = prepare_step(x, v, C, F, **kw)
    s = (x, v, C, F)
    P0, L0 = momenta(s, bs)
    for _ in range(40):
        s, bs = coupled_step(step, *s, bodies, bs)
    P1, L1 = momenta(s, bs)
    scale_p = float((m * s[1].abs()).sum() + M.sum() * bs.u.abs().sum())
    assert float((P1 - P0).abs().max()) <= 1e-13 * scale_p
    assert float((L1 - L0).abs().max()) <= 1e-13 * scale_p
    assert float((bs.u[0, 0] - torch.tensor([0.2, -0.1, 0.1][:dim], dtype=torch.float64)).norm()) > 1e-3, \
        "the body must exchange momentum with the particles for this test to mean anything"


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("theta_deg,c", [(20.0, 0.2), (30.0, 0.0), (35.0, 0.5), (20.0, 0.5), (15.0, float("inf"))])
def test_rigid_box_on_an_incline_follows_coulomb(dim, theta_deg, c):
    theta = math.radians(theta_deg)
    n_particles = 1
    x = torch.full((1, n_particles, dim), 0.85, dtype=torch.float64)  # one particle, far away
    v = torch.zeros_like(x)
    C = torch.zeros(1, n_particles, dim, dim, dtype=torch.float64)
    F = torch.eye(dim, dtype=torch.float64).expand(1, n_particles, dim, dim).clone()
    kw = _kw(dim, n_particles, R=32, dt=1e-3, bound=3)
    normal = [-math.sin(theta), math.cos(theta), 0.0][:dim]
    tangent = torch.tensor([math.cos(theta), math.sin(theta), 0.0][:dim], dtype=torch.float64)
    base = torch.tensor([0.5, 0.3, 0.5][:dim], dtype=torch.float64)
    incline = HalfSpace(normal, position=base.tolist(), friction=c)
    h = [0.05, 0.03, 0.04][:dim]
    centre = base + torch.tensor(normal, dtype=torch.float64) * h[1]
    rot = {"angle": theta} if dim == 2 else {"axis_angle": [0.0, 0.0, theta]}
    bodies = RigidBodies([RigidBody(Box(h, position=centre.tolist(), **rot), density=100.0, contact_friction=c)])
    bs = bodies.initial_state()
    step = prepare_step(x, v, C, F, **kw)
    s = (x, v, C, F)
    speeds = []
    for _ in range(160):
        s, bs = coupled_step(step, *s, bodies, bs, colliders=[incline])
        speeds.append(float((bs.u[0, 0] * tangent).sum()))
    t = np.arange(1, 161) * kw["dt"]
    accel = np.polyfit(t[80:], np.asarray(speeds)[80:], 1)[0]
    law = -9.8 * max(math.sin(theta) - (c if math.isfinite(c) else 1e9) * math.cos(theta), 0.0)
    if law == 0.0:
        assert abs(accel) < 1e-6 and abs(speeds[-1]) < 1e-6  # holds
    else:
        assert abs(accel - law) <= 0.01 * abs(law)
    # It stays on the incline: the centre's height above it stays the half height (within 1% of it).
    height = float(((bs.t[0, 0] - base) * torch.tensor(normal, dtype=torch.float64)).sum())
    assert abs(height - h[1]) <= 0.01 * h[1]


@pytest.mark.parametrize("dim", [2, 3])
def test_a_body_rests_on_the_floor_wall(dim):
    x = torch.full((1, 1, dim), 0.85, dtype=torch.float64)
    v, C = torch.zeros_like(x), torch.zeros(1, 1, dim, dim, dtype=torch.float64)
    F = torch.eye(dim, dtype=torch.float64).expand(1, 1, dim, dim).clone()
    kw = _kw(dim, 1, R=32, dt=1e-3, bound=3)
    floor_y = 3 / 32
    bodies = RigidBodies([RigidBody(Sphere(0.06, position=[0.4, 0.3, 0.5][:dim]), density=100.0)])
    bs = bodies.initial_state()
    step = prepare_step(x, v, C, F, **kw)
    s = (x, v, C, F)
    for _ in range(400):
        s, bs = coupled_step(step, *s, bodies, bs)
    assert abs(float(bs.t[0, 0, 1]) - (floor_y + 0.06)) < 1e-3 * 0.06
    assert float(bs.u.abs().max()) < 1e-6


@pytest.mark.parametrize("dim", [2, 3])
def test_frictionless_collision_of_two_bodies_conserves_momentum(dim):
    x = torch.full((1, 1, dim), 0.85, dtype=torch.float64)
    v, C = torch.zeros_like(x), torch.zeros(1, 1, dim, dim, dtype=torch.float64)
    F = torch.eye(dim, dtype=torch.float64).expand(1, 1, dim, dim).clone()
    kw = _kw(dim, 1, R=32, dt=1e-3, gravity=False, bound=3)
    a = RigidBody(Box([0.05] * dim, position=[0.35, 0.5, 0.5][:dim], velocity=[1.0, 0.1, 0.0][:dim],
                      **({"angle": 0.2} if dim == 2 else {"axis_angle": [0.1, 0.2, 0.3]})),
                  density=100.0, contact_friction=0.0)
    b = RigidBody(Sphere(0.05, position=[0.55, 0.52, 0.5][:dim], velocity=[-0.5, 0.0, 0.0][:dim]), density=50.0,
                  contact_friction=0.0)
    bodies = RigidBodies([a, b])
    bs = bodies.initial_state()
    M = bodies.masses(torch.float64, "cpu").view(1, -1, 1)
    I_b = bodies.inertias(torch.float64, "cpu")
    from torchmpm.bodies.dynamics import cross

    def momenta(b):
        return (M * b.u).sum((0, 1)), (cross(b.t, M * b.u) + angular_momentum(b, I_b)).sum((0, 1))

    P0, L0 = momenta(bs)
    step = prepare_step(x, v, C, F, **kw)
    s = (x, v, C, F)
    u0 = bs.u.clone()
    for _ in range(150):
        s, bs = coupled_step(step, *s, bodies, bs)
    P1, L1 = momenta(bs)
    assert float((bs.u - u0).abs().max()) > 0.1, "the bodies must collide for this test to mean anything"
    assert float((P1 - P0).abs().max()) < 1e-12
    assert float((L1 - L0).abs().max()) < 1e-12
    # They do not pass through each other.
    assert float(bs.t[0, 0, 0]) < float(bs.t[0, 1, 0])


# --- bodies: mass properties, errors, warnings -----------------------------------------------------------------

def test_mass_properties_of_the_shapes():
    vol, c, S = unit_mass_properties(Sphere(0.2, position=[0.0, 0.0, 0.0]))
    assert vol == pytest.approx(4 / 3 * math.pi * 0.008) and np.allclose(S, np.eye(3) * vol * 0.04 / 5)
    vol, c, S = unit_mass_properties(Box([0.1, 0.2], position=[0.0, 0.0]))
    assert vol == pytest.approx(0.08) and np.allclose(S, np.diag([0.08 * 0.01 / 3, 0.08 * 0.04 / 3]))
    # A capsule integrated on a lattice against its closed form (cylinder + ball).
    r, a = 0.05, 0.1
    vol, c, S = unit_mass_properties(Capsule([0.0, 0.0, a], r, position=[0.0, 0.0, 0.0]))
    exact = math.pi * r * r * 2 * a + 4 / 3 * math.pi * r ** 3
    assert vol == pytest.approx(exact, rel=0.01) and np.abs(c).max() < 1e-3 * r


def test_mesh_body_mass_comes_from_the_inside_test_and_is_centred():
    trimesh = pytest.importorskip("trimesh")
    from torchmpm.colliders import MeshSDF

    mesh = trimesh.creation.box(extents=[0.2, 0.1, 0.1])
    mesh.apply_translation([0.05, 0.0, 0.0])  # its centroid off the frame origin
    body = RigidBody(MeshSDF(mesh, resolution=24, position=[0.5, 0.5, 0.5]), density=1000.0)
    assert float(body.mass) == pytest.approx(1000.0 * 0.002, rel=0.03)
    assert np.allclose(body.shape.t.numpy(), [0.55, 0.5, 0.5], atol=2e-3)  # moved to the centre of mass
    I = body.inertia_tensor(torch.float64, "cpu")
    want = float(body.mass) / 12 * torch.tensor([0.02, 0.05, 0.05], dtype=torch.float64)
    assert torch.allclose(I.diagonal(), want, rtol=0.05)
    # An open scan (one face removed) gets the same mass from the hole-tolerant inside test.
    open_mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[1:], process=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        open_body = RigidBody(MeshSDF(open_mesh, resolution=24, position=[0.5, 0.5, 0.5]), density=1000.0)
    assert float(open_body.mass) == pytest.approx(float(body.mass), rel=0.03)


def test_bad_bodies_are_refused():
    with pytest.raises(ValueError, match="exactly one of mass and density"):
        RigidBody(Sphere(0.1, position=[0.5, 0.5]))
    with pytest.raises(ValueError, match="mass must be > 0"):
        RigidBody(Sphere(0.1, position=[0.5, 0.5]), mass=-1.0)
    with pytest.raises(ValueError, match="bounded shape"):
        RigidBody(HalfSpace([0.0, 1.0], position=[0.0, 0.1]), mass=1.0)
    with pytest.raises(ValueError, match="unbatched"):
        RigidBody(Sphere(0.1, position=[[0.5, 0.5], [0.4, 0.4]]), mass=1.0)
    with pytest.raises(ValueError, match="inertia must be positive definite"):
        RigidBody(Box([0.1, 0.1, 0.1], position=[0.5] * 3), mass=1.0, inertia=-torch.eye(3, dtype=torch.float64))
    with pytest.raises(ValueError, match="iterations"):
        ContactSettings(iterations=0)
    bodies = RigidBodies([RigidBody(Sphere(0.1, position=[0.5, 0.5]), mass=1.0)])
    bad = bodies.initial_state()._replace(u=torch.zeros(1, 2, 2, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"body state.u must have shape \[B, 1, 2\] \(1 body in 2D.*got \[1, 2, 2\]"):
        bodies.check_state(bad)


def test_a_light_body_is_warned_about():
    dim, n = 2, 200
    x, v, C, F = _particles(dim, n, seed=9, lo=0.4, hi=0.6)
    kw = _kw(dim, n, R=24)
    bodies = RigidBodies([RigidBody(Sphere(0.08, position=[0.5, 0.5]), mass=1e-4)])
    with pytest.warns(LightBodyWarning, match="below 10 times"):
        coupled_step(prepare_step(x, v, C, F, **kw), x, v, C, F, bodies, bodies.initial_state())
    heavy = RigidBodies([RigidBody(Sphere(0.08, position=[0.5, 0.5]), mass=10.0)])
    with warnings.catch_warnings():
        warnings.simplefilter("error", LightBodyWarning)
        coupled_step(prepare_step(x, v, C, F, **kw), x, v, C, F, heavy, heavy.initial_state())


def test_checkpointed_coupled_rollout_gives_bitwise_gradients():
    from torchmpm.bodies import coupled_rollout

    dim, n = 2, 120
    x, v0, C, F = _particles(dim, n, seed=10, lo=0.3, hi=0.5)
    kw = _kw(dim, n, R=24, dt=4e-4)
    floor = HalfSpace([0.0, 1.0], position=[0.0, 0.25], friction=0.5)
    mass = torch.tensor(0.05, dtype=torch.float64, requires_grad=True)
    bodies = RigidBodies([RigidBody(Box([0.05, 0.04], position=[0.46, 0.33], angle=0.2, friction=0.5), mass=mass)])
    step = prepare_step(x, v0, C, F, **kw)

    def grads(every):
        v = v0.clone().requires_grad_()
        (xs, vs, Cs, Fs), bs = coupled_rollout(step, (x, v, C, F), bodies, bodies.initial_state(), 24,
                                               colliders=[floor], checkpoint_every=every)
        loss = xs.square().sum() + bs.t.square().sum() + bs.u.sum()
        return torch.autograd.grad(loss, (v, mass))

    plain, ckpt = grads(0), grads(8)
    assert all(torch.equal(a, b) for a, b in zip(plain, ckpt))
    assert float(plain[1].abs()) > 0


def test_bodies_export_to_ply_at_their_pose(tmp_path):
    from torchmpm.viz.export import export_rollout

    dim = 2
    x = torch.full((1, 1, dim), 0.85, dtype=torch.float64)
    v, C = torch.zeros_like(x), torch.zeros(1, 1, dim, dim, dtype=torch.float64)
    F = torch.eye(dim, dtype=torch.float64).expand(1, 1, dim, dim).clone()
    kw = _kw(dim, 1, R=32, dt=1e-3, bound=3)
    bodies = RigidBodies([RigidBody(Box([0.05, 0.03], position=[0.4, 0.3], angle=0.3), density=100.0)])
    bs = bodies.initial_state()
    step = prepare_step(x, v, C, F, **kw)
    s, xs, states = (x, v, C, F), [], []
    for _ in range(5):
        s, bs = coupled_step(step, *s, bodies, bs)
        xs.append(s[0][0])
        states.append(bs)
    paths = export_rollout(tmp_path, torch.stack(xs), colliders=lambda t: bodies.colliders(states[t]))
    mesh = [p for p in paths if "colliders_00004" in p][0]
    with open(mesh, "rb") as f:
        head = f.read().split(b"end_header\n", 1)
    assert b"element vertex" in head[0]
    # The exported box's vertices are the body's corners at its last pose.
    from torchmpm.viz.export import collider_mesh

    verts, _ = collider_mesh(bodies.colliders(states[-1])[0])
    centre = verts[:, :2].mean(0)
    assert np.allclose(centre, states[-1].t[0, 0].numpy(), atol=1e-9)


def test_grid_skin_grows_the_outline_the_grid_sees_only():
    dim, n = 2, 200
    x, v, C, F = _particles(dim, n, seed=12, lo=0.35, hi=0.65)
    kw = _kw(dim, n, R=24)
    # Each reaches 0.07 along x: the node at 0.5 + 2 dx = 0.583 lies only inside the grown outline.
    shapes = [Sphere(0.07, position=[0.5, 0.5]), Box([0.07, 0.05], position=[0.5, 0.5]),
              Capsule([0.03, 0.0], 0.04, position=[0.5, 0.5])]
    for shape in shapes:
        plain = RigidBodies([RigidBody(shape, mass=1.0)])
        skinned = RigidBodies([RigidBody(shape, mass=1.0)], grid_skin=0.5)
        bs = plain.initial_state()
        grown = skinned.colliders(bs, kw["dx"])[0]
        probe = torch.tensor([[[0.5 + 0.07 + 0.25 * kw["dx"], 0.5]]], dtype=torch.float64)  # just outside
        r = probe - torch.tensor([[[0.5, 0.5]]], dtype=torch.float64)
        phi_true = plain.colliders(bs)[0].distance_and_normal(r, bs.Q[:, 0])[0]
        phi_grown = grown.distance_and_normal(r, bs.Q[:, 0])[0]
        assert torch.allclose(phi_grown, phi_true - 0.5 * kw["dx"]), type(shape).__name__
        # The mass and inertia are the true shape's; the step's impulse sees the grown one.
        assert skinned.inertias(torch.float64, "cpu").equal(plain.inertias(torch.float64, "cpu"))
        step = prepare_step(x, v, C, F, **kw)
        touched = [float(step(x, v, C, F, None, b.colliders(bs, kw["dx"]), impulses=True)[-1][0, 0, 6])
                   for b in (plain, skinned)]
        assert touched[1] > touched[0] > 0, type(shape).__name__  # the grid sees more nodes inside
    with pytest.raises(ValueError, match="grid_skin"):
        RigidBodies([RigidBody(shapes[0], mass=1.0)], grid_skin=-1.0)


# --- the per-step machinery: packed rows, kept constants, isotropic bodies ------------------------------------------

@pytest.mark.parametrize("dim", [2, 3])
def test_packed_body_rows_are_the_packed_colliders(dim):
    # coupled_step builds the bodies' rows from their state; they must be the numbers pack_colliders gives for
    # bodies.colliders(...) (grown by grid_skin included), so both paths run the same step.
    from torchmpm.colliders import pack_colliders

    g = torch.Generator().manual_seed(5)
    bodies = RigidBodies([RigidBody(Sphere(0.07, position=[0.4] * dim, friction=0.3), mass=1.0),
                          RigidBody(Box([0.05, 0.04, 0.03][:dim], position=[0.6] * dim, friction=float("inf")),
                                    mass=2.0),
                          RigidBody(Capsule([0.03, 0.0, 0.0][:dim], 0.02, position=[0.5] * dim), mass=1.0)],
                         grid_skin=0.5)
    bs = bodies.initial_state(3)
    bs = BodyState(bs.t + 0.01 * torch.randn(bs.t.shape, generator=g, dtype=torch.float64),
                   torch.stack([torch.stack([_rotation(dim, r) for r in row]) for row in
                                torch.randn(3, 3, 1 if dim == 2 else 3, generator=g, dtype=torch.float64)]),
                   torch.randn(bs.u.shape, generator=g, dtype=torch.float64),
                   torch.randn(bs.w.shape, generator=g, dtype=torch.float64))
    x = torch.zeros(3, 1, dim, dtype=torch.float64)
    want, _ = pack_colliders(bodies.colliders(bs, 1 / 32), x)
    assert bodies.packable
    assert torch.equal(bodies.packed_rows(bs, 1 / 32), want)


def test_body_constants_are_kept_only_while_they_hold():
    body = RigidBody(Box([0.1, 0.05], position=[0.5, 0.5]), mass=2.0)
    bodies = RigidBodies([body])
    a = bodies.constants(torch.float64, "cpu")
    assert bodies.constants(torch.float64, "cpu") is a  # kept
    body.mass = 3.0  # a new mass: new constants
    b = bodies.constants(torch.float64, "cpu")
    assert b is not a and float(b.M[0]) == 3.0
    m = torch.tensor(4.0, dtype=torch.float64)
    body.mass = m
    c = bodies.constants(torch.float64, "cpu")
    m.mul_(2.0)  # modified in place: not kept
    assert float(bodies.constants(torch.float64, "cpu").M[0]) == 8.0 and float(c.M[0]) == 4.0
    learn = torch.tensor(1.0, dtype=torch.float64, requires_grad=True)
    body.mass = learn
    d1, d2 = bodies.constants(torch.float64, "cpu"), bodies.constants(torch.float64, "cpu")
    assert d1 is not d2 and d1.M.requires_grad  # in the graph, fresh each call
    with torch.no_grad():
        assert bodies.constants(torch.float64, "cpu") is bodies.constants(torch.float64, "cpu")


def test_isotropic_bodies_match_the_general_update():
    # A sphere's inertia is a multiple of the identity: its update skips the rotation of the inertia. The same
    # sphere with that inertia given explicitly takes the general path; both must agree to rounding.
    n = 300
    x, v, C, F = _particles(3, n, seed=13, lo=0.3, hi=0.6)
    kw = _kw(3, n, R=16, dt=3e-4)
    sphere = Sphere(0.08, position=[0.45, 0.55, 0.5], velocity=[0.3, -0.5, 0.1], angular_velocity=[1.0, 2.0, -3.0],
                    friction=0.3)
    iso = RigidBodies([RigidBody(sphere, density=400.0)])
    I = iso.inertias(torch.float64, "cpu")[0]
    general = RigidBodies([RigidBody(sphere, density=400.0, inertia=I.clone())])
    assert iso.isotropic and not general.isotropic
    step = prepare_step(x, v, C, F, **kw)
    out = []
    for bodies in (iso, general):
        s, bs = (x, v, C, F), bodies.initial_state()
        for _ in range(40):
            s, bs = coupled_step(step, *s, bodies, bs)
        out.append(tuple(s) + tuple(bs[:4]))
    for a, b in zip(*out):
        assert float((a - b).abs().max()) <= 1e-12 * (1 + float(b.abs().max()))
    assert float((out[0][-1] - iso.initial_state().w).abs().max()) > 1e-6, "the sphere's spin must change"
