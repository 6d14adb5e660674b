"""Robot class, shape builders, ready-made designs, and a Robot through the reference step."""
import math

import numpy as np
import pytest
import torch

from torchmpm.robot import (ActuatorGroup, Robot, arm2d, arm3d, box, crawler3d, cylinder, finger2d, sphere,
                            walker2d)


def small_robot(dim=2):
    pos = np.random.default_rng(0).random((5, dim))
    groups = [ActuatorGroup("a", (1.0,) * dim, "uniaxial"),
              ActuatorGroup("b", (0.0,) * (dim - 1) + (1.0,), "pneumatic")]
    return Robot(pos, particle_volume=0.01, E=[100, 200, 300, 400, 500], nu=0.3, density=2.0,
                 group=[0, -1, 1, 0, 1], groups=groups)


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize("kwargs, match", [
    (dict(nu=0.5), r"nu must be in \(-1, 0.5\).*nu\[0\] = 0.5"),
    (dict(nu=-1.0), r"nu must be in \(-1, 0.5\)"),
    (dict(E=[1.0, 0.0, 1.0]), r"E must be > 0 .*E\[1\] = 0.0"),
    (dict(density=-2.0), r"density must be > 0"),
    (dict(particle_volume=0.0), r"particle_volume must be > 0"),
    (dict(E=[1.0, 2.0]), r"E must be a number or have shape \[3\].*got shape \[2\]"),
    (dict(material="rubber"), r"material must be one of .*'rubber'"),
    (dict(group=[0, 0, 0]), r"group ids must be in \[-1, -1\].*group\[0\] = 0"),
    (dict(group=[0, 1]), r"group must have shape \[3\].*got \[2\]"),
    (dict(group=[-1, 0, 0], groups=[("g", (0.0, 1.0, 0.0))]), r"3-d fiber .* robot is 2-d"),
    (dict(group=[0, 1, 0], groups=[("g", (0.0, 1.0)), ("g", (1.0, 0.0))]), r"unique.*\['g'\]"),
    (dict(fixed=[True]), r"fixed must be a bool or have shape \[3\]"),
])
def test_bad_robot_arguments(kwargs, match):
    args = dict(particle_volume=1e-4)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        Robot(np.zeros((3, 2)), **args)


def test_bad_positions_and_groups():
    with pytest.raises(ValueError, match=r"positions must have shape \[N, dim\] .*got \[3, 4\]"):
        Robot(np.zeros((3, 4)), particle_volume=1.0)
    with pytest.raises(ValueError, match="empty"):
        Robot(np.zeros((0, 2)), particle_volume=1.0)
    with pytest.raises(ValueError, match=r"kind must be one of .*'biaxial'"):
        ActuatorGroup("g", (0.0, 1.0), "biaxial")
    with pytest.raises(ValueError, match=r"fiber must be a finite non-zero vector, got \(0.0, 0.0\)"):
        ActuatorGroup("g", (0.0, 0.0))
    with pytest.raises(ValueError, match=r"fiber must be 2 or 3 numbers"):
        ActuatorGroup("g", (1.0,))
    g = ActuatorGroup("g", (3.0, 4.0))
    assert g.fiber == pytest.approx((0.6, 0.8))


def test_lame_and_mass():
    r = Robot(np.zeros((2, 3)), particle_volume=[0.5, 0.25], E=[1000.0, 200.0], nu=[0.3, 0.1], density=[2.0, 4.0])
    mu, lam = r.lame()
    assert mu.dtype == torch.float64
    assert mu.tolist() == pytest.approx([1000 / 2.6, 200 / 2.2])
    assert lam.tolist() == pytest.approx([1000 * 0.3 / (1.3 * 0.4), 200 * 0.1 / (1.1 * 0.8)])
    assert r.mass.tolist() == [1.0, 1.0]


# ------------------------------------------------------------------ actuation
def test_actuation_stress_uniaxial_and_pneumatic_entries():
    r = small_robot(2)
    assert r.n_groups == 2 and r.n_actuators == 2
    act = torch.tensor([[0.5, -2.0], [1.0, 0.0]], dtype=torch.float64)
    S = r.actuation_stress(act, 3.0)
    assert S.shape == (2, 5, 2, 2) and S.dtype == torch.float64
    # uniaxial with d = (1, 1)/sqrt(2): s a d d^T = 3 * 0.5 * 0.5 * ones
    assert torch.allclose(S[0, 0], torch.full((2, 2), 0.75, dtype=torch.float64))
    assert torch.allclose(S[0, 3], S[0, 0])
    assert torch.equal(S[:, 1], torch.zeros(2, 2, 2, dtype=torch.float64))  # passive
    assert torch.allclose(S[0, 2], -6.0 * torch.eye(2, dtype=torch.float64))  # pneumatic s a I
    assert torch.allclose(S[1, 0], torch.full((2, 2), 1.5, dtype=torch.float64))
    assert torch.equal(S[1, 2], torch.zeros(2, 2, dtype=torch.float64))


def test_actuation_stress_three_axis_per_group_strength_float32():
    pos = np.zeros((3, 3))
    groups = [ActuatorGroup("t", (1.0, 0.0, 0.0), "three_axis"), ActuatorGroup("z", (0.0, 0.0, 1.0))]
    r = Robot(pos, particle_volume=1.0, group=[1, 0, -1], groups=groups)
    assert r.n_actuators == 4
    assert r.actuator_slices() == [slice(0, 3), slice(3, 4)]
    assert r.channel_groups().tolist() == [0, 0, 0, 1]
    act = torch.tensor([[0.1, 0.2, 0.3, 0.4]])
    S = r.actuation_stress(act, torch.tensor([2.0, 5.0]))
    assert S.dtype == torch.float32 and S.shape == (1, 3, 3, 3)
    assert torch.allclose(S[0, 1], torch.diag(torch.tensor([0.2, 0.4, 0.6])))
    expect_z = torch.zeros(3, 3)
    expect_z[2, 2] = 2.0
    assert torch.allclose(S[0, 0], expect_z)
    assert torch.equal(S[0, 2], torch.zeros(3, 3))
    # a 1-d activation gives [N, dim, dim]
    assert r.actuation_stress(act[0], 1.0).shape == (3, 3, 3)


def test_actuation_stress_gradient():
    r = small_robot(3)
    act = torch.randn(2, r.n_actuators, dtype=torch.float64, requires_grad=True)
    strength = torch.tensor([1.5, 0.7], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, s: r.actuation_stress(a, s), (act, strength))
    w = torch.randn(2, r.n_particles, 3, 3, dtype=torch.float64)
    (r.actuation_stress(act, strength) * w).sum().backward()
    # d/da_b of the uniaxial channel: s * sum over its particles of w : d d^T
    d = torch.tensor(r.groups[0].fiber, dtype=torch.float64)
    members = r.group == 0
    expect = 1.5 * torch.einsum("bnij,i,j->b", w[:, members], d, d)
    assert torch.allclose(act.grad[:, 0], expect)
    assert strength.grad.abs().sum() > 0


def test_actuation_stress_bad_inputs():
    r = small_robot(2)
    with pytest.raises(ValueError, match=r"activation must have shape \[B, 2\].*got \[4, 3\]"):
        r.actuation_stress(torch.zeros(4, 3))
    with pytest.raises(ValueError, match=r"strength must be a number or a tensor of shape \[2\]"):
        r.actuation_stress(torch.zeros(1, 2), torch.ones(3))
    with pytest.raises(TypeError, match="floating point"):
        r.actuation_stress(torch.zeros(1, 2, dtype=torch.long))


def test_actuation_stress_many_particles():
    # Speed is a benchmark matter, not a unit test; here only values over many groups.
    n = 30_000
    r = Robot(np.random.default_rng(1).random((n, 3)), particle_volume=1e-6,
              group=np.arange(n) % 3 - 1, groups=[("a", (0, 1, 0)), ("b", (1, 0, 0), "three_axis")])
    a = torch.tensor([[0.5, 1.0, 2.0, 3.0]])
    S = r.actuation_stress(a, 2.0)
    assert S.shape == (1, n, 3, 3)
    assert float(S[:, 0::3].abs().max()) == 0.0  # passive
    expect_a = torch.zeros(3, 3, dtype=S.dtype)
    expect_a[1, 1] = 1.0
    torch.testing.assert_close(S[0, 1::3], expect_a.expand(n // 3, 3, 3))
    torch.testing.assert_close(S[0, 2::3], torch.diag(torch.tensor([2.0, 4.0, 6.0], dtype=S.dtype)).expand(n // 3, 3, 3))


# ------------------------------------------------------------------ step inputs
def test_step_kwargs_and_initial_state():
    r = small_robot(2)
    kw = r.step_kwargs(dtype=torch.float32)
    assert set(kw) == {"mass", "volume", "mu", "lam"}
    for v in kw.values():
        assert v.shape == (5,) and v.dtype == torch.float32
    assert torch.allclose(kw["mass"], torch.full((5,), 0.02))
    mu, _ = r.lame()
    assert torch.allclose(kw["mu"].double(), mu, rtol=1e-6)
    kwb = r.step_kwargs(dtype=torch.float64, batch_size=3)
    assert kwb["lam"].shape == (3, 5) and kwb["lam"].dtype == torch.float64

    x, v, C, F = r.initial_state(batch_size=2, dtype=torch.float64)
    assert x.shape == (2, 5, 2) and v.shape == (2, 5, 2) and C.shape == (2, 5, 2, 2) and F.shape == (2, 5, 2, 2)
    assert torch.equal(x[1], r.positions)
    assert torch.equal(C, torch.zeros_like(C)) and torch.equal(v, torch.zeros_like(v))
    assert torch.equal(F, torch.eye(2, dtype=torch.float64).expand(2, 5, 2, 2))
    _, v, _, _ = r.initial_state(batch_size=2, velocity=(0.0, -1.0))
    assert v.dtype == torch.float32 and torch.equal(v[..., 1], -torch.ones(2, 5))
    with pytest.raises(ValueError, match=r"velocity must have shape \[2\], \[5, 2\] or \[2, 5, 2\]"):
        r.initial_state(batch_size=2, velocity=(1.0, 2.0, 3.0))


# ------------------------------------------------------------------ geometry, I/O
def test_save_load_round_trip(tmp_path):
    pos = np.random.default_rng(2).random((7, 3))
    groups = [ActuatorGroup("u", (0.3, 0.4, 0.5)), ActuatorGroup("t", (0.0, 1.0, 0.0), "three_axis"),
              ActuatorGroup("p", (1.0, 0.0, 0.0), "pneumatic")]
    r = Robot(pos, particle_volume=np.linspace(1e-5, 2e-5, 7), E=np.linspace(10, 70, 7), nu=0.25,
              density=np.arange(1, 8), group=[0, 1, 2, -1, 0, 1, 2], groups=groups, material="fixed_corotated",
              fixed=[True, False, False, False, False, False, True])
    path = r.save(tmp_path / "robot")
    assert path.endswith(".npz")
    q = Robot.load(path)
    for name in ("positions", "E", "nu", "density", "particle_volume", "group", "fixed"):
        assert torch.equal(getattr(q, name), getattr(r, name)), name
        assert getattr(q, name).dtype == getattr(r, name).dtype
    assert q.groups == r.groups and q.material == "fixed_corotated"
    with pytest.raises(FileNotFoundError, match="not found"):
        Robot.load(tmp_path / "nope.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a torchmpm robot file"):
        Robot.load(tmp_path / "other.npz")


def test_translate_scale_bounding_box():
    r = box((0.1, 0.2), (0.2, 0.1), dx=0.05)
    lo, hi = r.bounding_box()
    assert lo.tolist() == pytest.approx([0.1125, 0.2125]) and hi.tolist() == pytest.approx([0.2875, 0.2875])
    t = r.translate((0.5, -0.1))
    assert torch.allclose(t.positions, r.positions + torch.tensor([0.5, -0.1], dtype=torch.float64))
    s = r.scale(2.0)
    assert torch.allclose(s.bounding_box()[0], lo)
    assert torch.allclose(s.positions - lo, 2 * (r.positions - lo))
    assert torch.allclose(s.particle_volume, 4 * r.particle_volume)
    assert float(s.mass.sum()) == pytest.approx(4 * float(r.mass.sum()))
    s3 = box((0, 0, 0), (0.1, 0.1, 0.1), dx=0.05).scale(0.5, about=(0, 0, 0))
    assert float(s3.particle_volume.sum()) == pytest.approx(0.1 ** 3 / 8)
    with pytest.raises(ValueError, match="factor must be a finite number > 0, got -1"):
        r.scale(-1)
    with pytest.raises(ValueError, match="offset must have 2 components"):
        r.translate((1.0, 2.0, 3.0))


def test_combine_renumbers_and_renames():
    a = box((0, 0), (0.1, 0.1), dx=0.05, actuator="leg")
    b = box((0.2, 0), (0.1, 0.1), dx=0.05, actuator="leg", fiber=(1.0, 0.0))
    c = box((0.4, 0), (0.1, 0.1), dx=0.05)
    r = a + c + b
    assert [g.name for g in r.groups] == ["leg", "leg_1"]
    assert r.groups[1].fiber == (1.0, 0.0)
    na, nc = a.n_particles, c.n_particles
    assert (r.group[:na] == 0).all() and (r.group[na:na + nc] == -1).all() and (r.group[na + nc:] == 1).all()
    assert sum([a, b, c]).n_particles == r.n_particles
    m = Robot.combine([a, box((0.6, 0), (0.1, 0.1), dx=0.05, actuator="leg")], merge_groups=True)
    assert m.n_groups == 1 and (m.group == 0).all()
    with pytest.raises(ValueError, match="cannot merge groups named 'leg'"):
        Robot.combine([a, b], merge_groups=True)
    with pytest.raises(ValueError, match="2-d robot with a 3-d"):
        a + box((0, 0, 0), (0.1, 0.1, 0.1), dx=0.05)
    mixed = a + box((0, 0), (0.1, 0.1), dx=0.05, material="linear")  # one step mixes models (docs/physics.md)
    assert mixed.materials == ("neo_hookean", "linear") and not isinstance(mixed.material, str)


def test_check_inside():
    w = walker2d()
    w.check_inside(dx=1 / 128, grid_res=128, bound=3)
    with pytest.raises(ValueError, match=r"2976 of 2976 particles lie outside the simulation domain"):
        w.translate((-0.5, 0.0)).check_inside(dx=1 / 128, grid_res=128)
    with pytest.raises(ValueError, match=r"outside the simulation domain .*grid_res=\(32, 32\)"):
        w.check_inside(dx=1 / 128, grid_res=32)
    # the walker's feet at y = 0.03 lie inside a 5-cell wall
    with pytest.raises(ValueError, match="bound=5"):
        w.check_inside(dx=1 / 128, grid_res=128, bound=5)


def test_repr_and_summary():
    w = walker2d()
    text = repr(w)
    assert "particles=2976" in text and "leg_0: 288" in text and "passive=1824" in text
    assert "leg_3: 288 particles (uniaxial" in w.summary()


# ------------------------------------------------------------------ shapes
def test_box_lattice():
    r = box((0.0, 0.0), (0.25, 0.125), dx=1 / 32, actuator="body")
    h = 1 / 64
    assert r.n_particles == 16 * 8
    assert torch.allclose(r.particle_volume, torch.full((128,), h * h, dtype=torch.float64))
    assert float(r.particle_volume.sum()) == pytest.approx(0.25 * 0.125)
    xs = torch.unique(r.positions[:, 0])
    assert torch.allclose(xs[1:] - xs[:-1], torch.full((15,), h, dtype=torch.float64))
    assert float(xs[0]) == pytest.approx(h / 2)
    assert r.groups == [ActuatorGroup("body", (0.0, 1.0))] and (r.group == 0).all()
    r3 = box((0, 0, 0), (0.1, 0.2, 0.3), dx=0.05, particles_per_cell=3)
    assert r3.n_particles == 6 * 12 * 18 and r3.n_groups == 0


def test_box_jitter_seeded():
    a = box((0, 0), (0.2, 0.2), dx=0.05, jitter=0.5, seed=3)
    b = box((0, 0), (0.2, 0.2), dx=0.05, jitter=0.5, seed=3)
    c = box((0, 0), (0.2, 0.2), dx=0.05, jitter=0.5, seed=4)
    plain = box((0, 0), (0.2, 0.2), dx=0.05)
    assert torch.equal(a.positions, b.positions) and not torch.equal(a.positions, c.positions)
    off = (a.positions - plain.positions).abs()
    assert float(off.max()) <= 0.25 * 0.025 + 1e-12 and float(off.max()) > 0.01 * 0.025


@pytest.mark.parametrize("dim", [2, 3])
def test_sphere_count_and_symmetry(dim):
    r = sphere((0.5,) * dim, 0.1, dx=1 / 64)
    h = 1 / 128
    exact = (math.pi * 0.01 if dim == 2 else 4 / 3 * math.pi * 0.001) / h ** dim
    assert abs(r.n_particles / exact - 1) < 0.03
    assert torch.allclose(r.positions.mean(0), torch.full((dim,), 0.5, dtype=torch.float64), atol=1e-12)
    assert float((r.positions - 0.5).norm(dim=1).max()) <= 0.1


def test_cylinder_count_and_axis():
    r = cylinder((0.5, 0.5, 0.5), 0.1, 0.2, axis=2, dx=1 / 64, actuator="c", fiber=(0, 0, 1))
    h = 1 / 128
    hz = 0.2 / round(0.2 / h)  # layers along the axis are stretched to fill the height
    assert float(r.particle_volume[0]) == pytest.approx(h * h * hz)
    exact = math.pi * 0.1 ** 2 * 0.2 / (h * h * hz)
    assert abs(r.n_particles / exact - 1) < 0.03
    lo, hi = r.bounding_box()
    assert float(hi[2] - lo[2]) == pytest.approx(0.2 - 0.2 / round(0.2 / h))
    assert float(r.particle_volume.sum()) == pytest.approx(math.pi * 0.1 ** 2 * 0.2, rel=0.03)
    radial = (r.positions[:, :2] - 0.5).norm(dim=1)
    assert float(radial.max()) <= 0.1 and float(radial.max()) > 0.1 - h
    with pytest.raises(ValueError, match="axis must be 0, 1 or 2"):
        cylinder((0, 0, 0), 0.1, 0.1, axis=3)


def test_shape_bad_inputs():
    with pytest.raises(ValueError, match=r"size must be > 0 on every axis"):
        box((0, 0), (0.1, -0.1))
    with pytest.raises(ValueError, match=r"size must have 2 components"):
        box((0, 0), (0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="dx must be a finite number > 0"):
        box((0, 0), (0.1, 0.1), dx=0)
    with pytest.raises(ValueError, match="particles_per_cell must be an int >= 1"):
        sphere((0, 0), 0.1, particles_per_cell=0)
    with pytest.raises(ValueError, match="radius must be a finite number > 0"):
        sphere((0, 0), -0.1)
    with pytest.raises(ValueError, match=r"jitter must be a number in \[0, 1\]"):
        box((0, 0), (0.1, 0.1), jitter=2.0)
    with pytest.raises(ValueError, match="kind must be one of"):
        box((0, 0), (0.1, 0.1), actuator="a", kind="twist")


# ------------------------------------------------------------------ designs
def test_walker2d_matches_difftaichi():
    w = walker2d()
    assert w.n_particles == 2976 and w.dim == 2
    assert [g.name for g in w.groups] == ["leg_0", "leg_1", "leg_2", "leg_3"]
    assert all(g.fiber == (0.0, 1.0) and g.kind == "uniaxial" for g in w.groups)
    assert w.group_counts() == {f"leg_{i}": 288 for i in range(4)} and w.n_passive == 1824
    for i, x0 in enumerate((0.0, 0.05, 0.2, 0.25)):
        p = w.positions[w.group_mask(i)]
        assert float(p[:, 0].min()) > 0.1 + x0 and float(p[:, 0].max()) < 0.1 + x0 + 0.05
        assert float(p[:, 1].min()) > 0.03 and float(p[:, 1].max()) < 0.13
    body = w.positions[w.group < 0]
    assert float(body[:, 1].min()) > 0.13 and float(body[:, 1].max()) < 0.23
    # DiffTaichi's first particle: x + (0.5) * w / w_count + offset
    assert w.positions[0].tolist() == pytest.approx([0.1 + 0.5 * 0.3 / 76, 0.13 + 0.5 * 0.1 / 24])
    assert float(w.particle_volume.sum()) == pytest.approx(0.3 * 0.1 + 4 * 0.05 * 0.1)


def test_crawler3d_matches_difftaichi():
    c = crawler3d()
    assert c.n_particles == 30495 and c.n_groups == 16 and c.n_actuators == 16
    assert all(g.fiber == (0.0, 0.0, 1.0) for g in c.groups)
    assert c.group_counts()["leg0_0"] == 9 * 6 * 19 and c.n_passive == 3 * 19 * 13 * 19
    small = crawler3d(dx=1 / 32, particles_per_cell=2)
    lo, hi = small.bounding_box()
    assert lo.tolist() == pytest.approx([0.1, 0.05, 0.3], abs=0.02) and hi.tolist() == pytest.approx(
        [0.4, 0.12, 0.6], abs=0.02)
    leg3 = small.positions[small.group_mask("leg3_0")]
    assert float(leg3[:, 0].min()) > 0.3 and float(leg3[:, 2].min()) > 0.5


def test_finger_and_arms():
    f = finger2d()
    assert [g.name for g in f.groups] == ["left", "right"]
    base = f.positions[f.fixed]
    assert f.fixed.any() and (f.group[f.fixed] == -1).all()
    assert float(base[:, 1].max()) < float(f.positions[f.group_mask("left")][:, 1].min())
    assert float(f.positions[f.group_mask("left")][:, 0].max()) < float(
        f.positions[f.group_mask("right")][:, 0].min())
    for arm in (arm2d(), arm3d(dx=1 / 32)):
        assert [g.name for g in arm.groups] == ["link1_left", "link1_right", "link2_left", "link2_right"]
        assert arm.fixed.any()
        y1 = arm.positions[arm.group_mask("link1_left")][:, 1]
        y2 = arm.positions[arm.group_mask("link2_left")][:, 1]
        assert float(y1.max()) < float(y2.min())
        arm.check_inside(dx=1 / 64, grid_res=64)


# ------------------------------------------------------------------ physics
def test_robot_through_reference_step_2d():
    from torchmpm.reference import mpm_step

    dx = 1 / 64
    w = walker2d(dx=dx, offset=(0.1, 0.08))
    w.check_inside(dx, 64, bound=3)
    x, v, C, F = w.initial_state(batch_size=2, dtype=torch.float64)
    kw = w.step_kwargs(dtype=torch.float64)
    act = torch.zeros(2, w.n_actuators, dtype=torch.float64)
    act[1] = torch.tensor([1.0, -1.0, 0.5, -0.5])
    act.requires_grad_(True)
    y0 = x[..., 1].mean()
    for _ in range(5):
        S = w.actuation_stress(torch.tanh(act), 4.0)
        x, v, C, F = mpm_step(x, v, C, F, **kw, actuation=S, dx=dx, dt=1e-3, grid_res=64,
                              gravity=(0.0, -9.8), material=w.material)
    assert torch.isfinite(x).all()
    assert float(x[0, :, 1].mean().detach()) < float(y0) and float(v[0, :, 1].mean().detach()) < 0  # falls
    assert not torch.allclose(x[0], x[1])  # actuation changes the motion
    x[1].sum().backward()
    assert act.grad[1].abs().sum() > 0


def test_robot_through_reference_step_3d():
    from torchmpm.reference import mpm_step

    dx = 1 / 32
    c = crawler3d(dx=dx, particles_per_cell=2, offset=(0.12, 0.12, 0.3))
    c.check_inside(dx, 32, bound=3)
    x, v, C, F = c.initial_state(batch_size=1)
    kw = c.step_kwargs()
    act = torch.full((1, c.n_actuators), 0.5)
    for _ in range(2):
        x, v, C, F = mpm_step(x, v, C, F, **kw, actuation=c.actuation_stress(act, 5.0), dx=dx, dt=1e-3,
                              grid_res=32, gravity=(0.0, -9.8, 0.0), material=c.material)
    assert torch.isfinite(x).all() and float(v[..., 1].mean()) < 0
