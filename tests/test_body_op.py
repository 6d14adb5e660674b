"""The compiled free-body ops (csrc/cpu/rigid_body_cpu.cpp over csrc/include/torchmpm/rigid_body.h)
against their reference (torchmpm/reference/rigid_body.py).

Checked, for 2D, 3D of isotropic inertia and 3D of a full inertia matrix, float32 and float64:
the velocities after the grid's impulse and the contact cull (planes near and far, at rest and
moving, one offset row or one per batch element, pairs of bodies), and the new pose and angular
velocity, against the reference; the hand-written backwards against autograd of the reference
and by float64 gradcheck in every differentiable input (the zero rotation and the series branch
included); the double backward (through the reference); that a coupled step takes the ops and
the reference step does not; and the errors.
"""
import pytest
import torch

from torchmpm.colliders.rotations import rodrigues, rotation_2d
from torchmpm.ops import body_op
from torchmpm.reference.rigid_body import body_pose_update as reference_update

pytestmark = pytest.mark.skipif(not body_op.available(), reason="the compiled extension is not built")

KINDS = ["2d", "3d-isotropic", "3d-matrix"]
DT = 0.05


def _inputs(kind, dtype=torch.float64, B=3, nb=2, seed=0, spin=1.0):
    gen = torch.Generator().manual_seed(seed)
    dim = 2 if kind == "2d" else 3
    W = 1 if dim == 2 else 3
    t = torch.randn(B, nb, dim, generator=gen, dtype=torch.float64)
    if dim == 2:
        Q = rotation_2d(torch.randn(B, nb, generator=gen, dtype=torch.float64))
    else:
        Q = rodrigues(torch.randn(B, nb, 3, generator=gen, dtype=torch.float64))
    u = torch.randn(B, nb, dim, generator=gen, dtype=torch.float64)
    h = spin * torch.randn(B, nb, W, generator=gen, dtype=torch.float64)
    if kind == "3d-matrix":
        L = torch.randn(nb, 3, 3, generator=gen, dtype=torch.float64)
        A = L @ L.transpose(-1, -2) + torch.eye(3, dtype=torch.float64)  # symmetric positive definite
    else:
        A = 0.5 + torch.rand(nb, 1, generator=gen, dtype=torch.float64)
    return tuple(x.to(dtype) for x in (t, Q, u, h, A))


def _is_op(out) -> bool:  # the pose op's node
    return out[0].grad_fn is not None and type(out[0].grad_fn).__name__.startswith("_BodyPoseUpdate")


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("kind", KINDS)
def test_op_matches_the_reference(kind, dtype):
    args = _inputs(kind, dtype)
    got = body_op.compiled_body_pose_update(*args, DT)
    want = reference_update(*args, DT)
    tol = 1e-13 if dtype == torch.float64 else 2e-6
    for g, w in zip(got, want):
        assert g.dtype == dtype and g.shape == w.shape
        assert float((g - w).norm()) <= tol * float(w.norm())


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("spin", [1.0, 1e-5, 0.0])
def test_gradients_match_the_reference(kind, spin):
    # spin 1e-5: |dt w|^2 ~ 1e-12, the series branch; 0: no rotation at all.
    args = [x.clone().requires_grad_() for x in _inputs(kind, spin=spin)]
    got = body_op.body_pose_update(*args, DT)
    assert _is_op(got)
    want = reference_update(*args, DT)
    gen = torch.Generator().manual_seed(5)
    cot = [torch.randn(o.shape, generator=gen, dtype=o.dtype) for o in want]
    g_op = torch.autograd.grad(got, args, cot)
    g_ref = torch.autograd.grad(want, args, cot)
    for name, a, b in zip(("t", "Q", "u", "h", "inv_inertia"), g_op, g_ref):
        assert float((a - b).norm()) <= 1e-12 * float(b.norm()) + 1e-15, name


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("spin", [1.0, 0.0])
def test_gradcheck(kind, spin):
    args = tuple(x.clone().requires_grad_() for x in _inputs(kind, B=2, spin=spin))
    assert torch.autograd.gradcheck(lambda *a: body_op.body_pose_update(*a, DT), args)


def test_large_rotation_gradcheck():
    # |dt w| of several radians: the exact branch far from zero.
    args = tuple(x.clone().requires_grad_() for x in _inputs("3d-matrix", B=1, spin=30.0))
    assert torch.autograd.gradcheck(lambda *a: body_op.body_pose_update(*a, DT), args)


def test_one_output_only():
    # Only the pose's rotation used: the other cotangents are zero, not an error.
    args = [x.clone().requires_grad_() for x in _inputs("3d-matrix")]
    Q = body_op.body_pose_update(*args, DT)[1]
    g_op = torch.autograd.grad(Q.sum(), args, allow_unused=True)
    g_ref = torch.autograd.grad(reference_update(*args, DT)[1].sum(), args, allow_unused=True)
    assert g_ref[0] is None and g_ref[2] is None  # t' (and so u) is not used: zero cotangents from the op
    for a, b in zip(g_op, g_ref):
        b = torch.zeros_like(a) if b is None else b
        assert float((a - b).norm()) <= 1e-12 * float(b.norm()) + 1e-15


@pytest.mark.parametrize("kind", ["2d", "3d-matrix"])
def test_double_backward_takes_the_reference(kind):
    args = tuple(x.clone().requires_grad_() for x in _inputs(kind, B=1, nb=1))
    assert torch.autograd.gradgradcheck(lambda *a: body_op.body_pose_update(*a, DT), args)


@pytest.mark.parametrize("near_wall", [False, True])
def test_coupled_step_takes_the_ops_and_the_reference_step_does_not(near_wall):
    # Far from everything the update op gives the pose; near a wall the contact solve runs and the pose op
    # follows it. The reference step takes the reference formulas. Both agree, values and gradients.
    from torchmpm.bodies import RigidBodies, RigidBody, ReferenceStep, coupled_step
    from torchmpm.colliders import Box
    from torchmpm.step import prepare_step

    n = 40
    gen = torch.Generator().manual_seed(3)
    x = 0.3 + 0.1 * torch.rand(1, n, 3, generator=gen, dtype=torch.float64)
    v, C = torch.zeros_like(x), torch.zeros(1, n, 3, 3, dtype=torch.float64)
    F = torch.eye(3, dtype=torch.float64).expand(1, n, 3, 3).contiguous()
    kw = dict(mass=torch.full((n,), 1e-3, dtype=torch.float64), volume=torch.full((n,), 1e-3, dtype=torch.float64),
              mu=torch.full((n,), 10.0, dtype=torch.float64), lam=torch.full((n,), 10.0, dtype=torch.float64),
              dx=1 / 16, dt=1e-3, grid_res=(16, 16, 16), gravity=(0.0, -9.8, 0.0))
    y = 3 / 16 + 0.05 if near_wall else 0.6  # the floor wall at bound * dx; the box's lowest corner near it
    bodies = RigidBodies([RigidBody(Box([0.05, 0.04, 0.03], position=[0.6, y, 0.6], axis_angle=[0.1, 0.2, 0.3]),
                                    density=50.0)])
    w0 = torch.tensor([[[1.0, -2.0, 0.5]]], dtype=torch.float64)
    bs = bodies.initial_state()._replace(w=w0.clone().requires_grad_())
    _, bk = coupled_step(prepare_step(x, v, C, F, **kw), x, v, C, F, bodies, bs)
    _, br = coupled_step(ReferenceStep(3, 1, n, **kw), x, v, C, F, bodies, bs)
    node = type(bk.Q.grad_fn).__name__
    assert node.startswith("_BodyPoseUpdate" if near_wall else "_BodyUpdate"), node
    assert not type(br.Q.grad_fn).__name__.startswith("_Body")
    if near_wall:
        assert float(bk.contact.detach().abs().max()) > 0, "the box must touch the floor for this case"
    for a, b in zip(bk[:4], br[:4]):
        assert float((a - b).detach().norm()) <= 1e-12 * float(b.detach().norm())
    gk, = torch.autograd.grad(bk.Q.sum() + bk.w.sum() + bk.t.sum(), bs.w)
    gr, = torch.autograd.grad(br.Q.sum() + br.w.sum() + br.t.sum(), bs.w)
    assert float((gk - gr).norm()) <= 1e-12 * float(gr.norm())


def test_errors_name_the_argument():
    t, Q, u, h, A = _inputs("3d-matrix")
    with pytest.raises(ValueError, match="inv_inertia must have shape"):
        body_op.compiled_body_pose_update(t, Q, u, h, A[:, :2], DT)
    with pytest.raises(ValueError, match="Q must have shape"):
        body_op.compiled_body_pose_update(t, Q[:, :1], u, h, A, DT)
    with pytest.raises(ValueError, match="h must have shape"):
        body_op.compiled_body_pose_update(t, Q, u, h[..., :1], A, DT)
    with pytest.raises(TypeError, match="dtype"):
        body_op.compiled_body_pose_update(t, Q, u.float(), h, A, DT)
    t2, Q2, u2, h2, A2 = _inputs("2d")
    with pytest.raises(ValueError, match=r"inv_inertia must have shape \[2, 1\]"):
        body_op.compiled_body_pose_update(t2, Q2, u2, h2, A2.expand(2, 3), DT)


# --- the velocities, the cull and the free pose ----------------------------------------------------------------

def _update_inputs(kind, dtype=torch.float64, B=3, nb=3, seed=1, moving=False, per_element_offsets=False):
    t, Q, u, h, A = _inputs(kind, torch.float64, B=B, nb=nb, seed=seed)
    gen = torch.Generator().manual_seed(seed + 10)
    dim = t.shape[-1]
    t = 0.5 + 0.1 * t  # bodies near each other and near some of the walls below
    w = h
    impulse = 0.01 * torch.randn(B, nb, 8, generator=gen, dtype=torch.float64)
    mass = 0.5 + torch.rand(nb, generator=gen, dtype=torch.float64)
    if A.dim() == 2:
        inertia = 0.3 + torch.rand(nb, 1, generator=gen, dtype=torch.float64)
        inv = 1.0 / inertia
    else:
        L = torch.randn(nb, 3, 3, generator=gen, dtype=torch.float64)
        inertia = L @ L.transpose(-1, -2) + torch.eye(3, dtype=torch.float64)
        inv = torch.linalg.inv(inertia)
    dt_g = 1e-3 * torch.tensor([0.0, -9.8, 0.0][:dim], dtype=torch.float64)
    radius = 0.05 + 0.05 * torch.rand(nb, generator=gen, dtype=torch.float64)
    normals = torch.cat((torch.eye(dim), -torch.eye(dim)), 0).to(torch.float64)
    lo, hi = 0.4 + 0.1 * torch.rand(dim, generator=gen), 0.6 + 0.1 * torch.rand(dim, generator=gen)
    offsets = torch.cat((lo, -hi)).to(torch.float64).unsqueeze(0)
    if per_element_offsets:
        offsets = offsets + 0.05 * torch.randn(B, 2 * dim, generator=gen, dtype=torch.float64)
    speed = 5 * torch.rand(B, nb, 2 * dim, generator=gen, dtype=torch.float64) if moving else None
    cast = lambda x: None if x is None else x.to(dtype)  # noqa: E731
    return tuple(cast(x) for x in (t, Q, u, w, impulse, mass, inertia, inv, dt_g, radius, normals, offsets, speed))


SLOP, STEP = 0.002, 0.01
DIFFERENTIABLE = (0, 1, 2, 3, 4, 5, 6, 7)  # t, Q, u, w, impulse, mass, inertia, inv_inertia
OUTPUTS = ("u*", "h*", "w*", "keep", "t'", "Q'", "w'")


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("variant", ["plain", "moving", "per-element", "one-body"])
def test_update_op_matches_the_reference(kind, dtype, variant):
    args = _update_inputs(kind, dtype, moving=variant == "moving", per_element_offsets=variant == "per-element",
                          nb=1 if variant == "one-body" else 3)
    got = body_op.body_update(*args, SLOP, STEP)
    want = body_op.body_update(*args, SLOP, STEP, native=False)
    tol = 1e-14 if dtype == torch.float64 else 2e-6
    for name, g, w in zip(OUTPUTS, got, want):
        assert g.dtype == w.dtype and g.shape == w.shape, name
        if name == "keep":
            assert g.dtype == torch.bool and torch.equal(g, w)
        else:
            assert g.dtype == dtype and float((g - w).norm()) <= tol * float(w.norm()), name
    assert bool(got[3].any()) and not bool(got[3].all()), "the cull must keep some groups and drop others here"
    # The free pose is the pose op's of (u*, h*).
    pose = body_op.body_pose_update(args[0], args[1], got[0], got[1], args[7], STEP)
    for g, w in zip(got[4:], pose):
        assert torch.equal(g, w)


@pytest.mark.parametrize("kind", KINDS)
def test_update_gradients_match_the_reference(kind):
    args = list(_update_inputs(kind))
    for i in DIFFERENTIABLE:
        args[i] = args[i].clone().requires_grad_()
    got = body_op.body_update(*args, SLOP, STEP)
    assert type(got[0].grad_fn).__name__.startswith("_BodyUpdate")
    assert not got[3].requires_grad
    want = body_op.body_update(*args, SLOP, STEP, native=False)
    gen = torch.Generator().manual_seed(8)
    outs = [o for o in range(7) if o != 3]
    cot = [torch.randn(want[o].shape, generator=gen, dtype=want[o].dtype) for o in outs]
    wrt = [args[i] for i in DIFFERENTIABLE]
    g_op = torch.autograd.grad([got[o] for o in outs], wrt, cot, allow_unused=True)
    g_ref = torch.autograd.grad([want[o] for o in outs], wrt, cot, allow_unused=True)
    for name, a, b in zip(("t", "Q", "u", "w", "impulse", "mass", "inertia", "inv_inertia"), g_op, g_ref):
        b = torch.zeros_like(a) if b is None else b
        assert float((a - b).norm()) <= 1e-12 * float(b.norm()) + 1e-15, name


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("outputs", ["velocities", "pose"])
def test_update_gradcheck(kind, outputs):
    base = _update_inputs(kind, B=2, nb=2)
    pick = (0, 1, 2) if outputs == "velocities" else (4, 5, 6)

    def f(*diff):
        a = list(base)
        a[:8] = diff
        out = body_op.body_update(*a, SLOP, STEP)
        return tuple(out[i] for i in pick)

    args = tuple(x.clone().requires_grad_() for x in base[:8])
    assert torch.autograd.gradcheck(f, args)


def test_update_double_backward_takes_the_reference():
    base = _update_inputs("3d-matrix", B=1, nb=1)

    def f(Q, w, mass):
        a = list(base)
        a[1], a[3], a[5] = Q, w, mass
        out = body_op.body_update(*a, SLOP, STEP)
        return out[1], out[5]

    args = (base[1].clone().requires_grad_(), base[3].clone().requires_grad_(), base[5].clone().requires_grad_())
    assert torch.autograd.gradgradcheck(f, args)


def test_a_learnable_gravity_takes_the_reference():
    args = list(_update_inputs("2d"))
    args[8] = args[8].clone().requires_grad_()
    u = body_op.body_update(*args, SLOP, STEP)[0]
    g, = torch.autograd.grad(u.sum(), args[8])
    assert torch.equal(g, torch.full_like(g, u.shape[0] * u.shape[1]))


def test_update_errors_name_the_argument():
    args = list(_update_inputs("3d-matrix"))
    cases = [(4, lambda x: x[..., :5], "impulse must have shape"), (5, lambda x: x[:2], "mass and radius must have"),
             (11, lambda x: x[:, :2], "offsets must have shape"),
             (6, lambda x: x[:, :1, :1].reshape(3, 1), "inertia must have inv_inertia's shape"),
             (8, lambda x: x[:2], "dt_gravity must have shape")]
    for i, change, message in cases:
        bad = list(args)
        bad[i] = change(bad[i])
        with pytest.raises(ValueError, match=message):
            body_op.body_update(*bad, SLOP, STEP)


def test_candidate_count_is_the_gather_layout():
    from torchmpm.bodies import RigidBodies, RigidBody
    from torchmpm.bodies.contact import ContactSettings, PlaneSet, candidate_count, gather_contacts, wall_planes
    from torchmpm.colliders import Box, Capsule, Sphere

    bodies = RigidBodies([RigidBody(Sphere(0.05, position=[0.3, 0.3, 0.3]), density=10.0),
                          RigidBody(Box([0.04, 0.05, 0.06], position=[0.6, 0.4, 0.5]), density=10.0),
                          RigidBody(Capsule([0.0, 0.05, 0.0], 0.03, position=[0.5, 0.7, 0.5]), density=10.0)])
    state = bodies.initial_state()
    planes = PlaneSet(wall_planes(1 / 32, (32, 32, 32), 3, 0.1, torch.float64, "cpu"), torch.float64, "cpu")
    obstacle = Sphere(0.1, position=[0.5, 0.5, 0.5])
    settings = ContactSettings()
    for obstacles in ([], [obstacle]):
        keep = [[False] * (len(planes) + 3) for _ in range(3)]
        _, n_full = gather_contacts(bodies.bodies, state, planes, obstacles, settings, keep)
        assert n_full == candidate_count(bodies.bodies, len(planes), len(obstacles), settings)
