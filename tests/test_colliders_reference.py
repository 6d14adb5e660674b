"""The pure-PyTorch collider pass (torchmpm/reference/colliders.py) on hand-computed cases."""
import math
import warnings

import numpy as np
import pytest
import torch

import torchmpm
from torchmpm import colliders as C
from torchmpm.colliders import terrain
from torchmpm.reference.colliders import apply_colliders, contact_geometry

D64 = torch.float64
INF = float("inf")


def _apply(colliders, x, v, mass=None):
    x = torch.tensor(x, dtype=D64)
    v = torch.tensor(v, dtype=D64).reshape(1, *x.shape)
    has_mass = torch.ones(v.shape[:2], dtype=torch.bool) if mass is None else torch.tensor(mass).reshape(1, -1)
    return apply_colliders(v, has_mass, colliders, x)[0]


def _close(a, b, tol=1e-12):
    assert torch.allclose(a, torch.tensor(b, dtype=D64), atol=tol, rtol=0), (a, b)


def test_sphere_stops_motion_into_it():
    s = C.Sphere(0.2, position=[0.5, 0.5])
    # Inside below the centre (n = -e_y), moving up into the disc: the normal part goes.
    out = _apply([s], [[0.5, 0.35], [0.9, 0.9]], [[1.0, 2.0], [1.0, 2.0]])
    _close(out, [[1.0, 0.0], [1.0, 2.0]])  # the outside node is untouched


def test_separating_node_keeps_its_velocity():
    s = C.Sphere(0.2, position=[0.5, 0.5], friction=0.5)
    out = _apply([s], [[0.5, 0.35]], [[1.0, -2.0]])  # moving out through n = -e_y
    _close(out, [[1.0, -2.0]])


def test_node_without_mass_is_untouched():
    s = C.Sphere(0.2, position=[0.5, 0.5], friction=INF)
    out = _apply([s], [[0.5, 0.35]], [[1.0, 2.0]], mass=[False])
    _close(out, [[1.0, 2.0]])


def test_moving_sticky_half_space_drags_node():
    h = C.HalfSpace([0, 1], position=[0.0, 0.5], velocity=[0.3, 0.0], friction=INF)
    out = _apply([h], [[0.5, 0.4]], [[0.0, -1.0]])
    _close(out, [[0.3, 0.0]])


def test_rotating_half_space_velocity_about_t():
    # v_c = u + w x (x - t), 2D: w (-r_y, r_x); r = (0.5, -0.1), w = 2: (0.2, 1.0).
    h = C.HalfSpace([0, 1], position=[0.0, 0.5], angular_velocity=2.0, friction=INF)
    out = _apply([h], [[0.5, 0.4]], [[0.0, -1.0]])
    _close(out, [[0.2, 1.0]])


def test_coulomb_friction_on_box_floor():
    # Box top face: n = +e_y; v_rel = (1, -0.5): l_t* = 1 - 0.4 * 0.5 = 0.8.
    b = C.Box([0.5, 0.1], position=[0.5, 0.1], friction=0.4)
    out = _apply([b], [[0.5, 0.18]], [[1.0, -0.5]])
    _close(out, [[0.8, 0.0]], 1e-12)
    # Enough friction: the tangential motion stops.
    b = C.Box([0.5, 0.1], position=[0.5, 0.1], friction=3.0)
    _close(_apply([b], [[0.5, 0.18]], [[1.0, -0.5]]), [[0.0, 0.0]], 1e-12)


def test_box_friction_relative_to_moving_box_3d():
    b = C.Box([0.5, 0.1, 0.5], position=[0.5, 0.1, 0.5], velocity=[0.2, 0.0, 0.0], friction=0.4)
    # v_rel = (1 - 0.2, -0.5, 0) -> l_t* = 0.8 - 0.2 = 0.6 along +x, then + u.
    out = _apply([b], [[0.5, 0.18, 0.5]], [[1.0, -0.5, 0.0]])
    _close(out, [[0.8, 0.0, 0.0]], 1e-12)


def test_box_tie_takes_lowest_axis_and_rotation():
    b = C.Box([0.3, 0.3], position=[0.0, 0.0])
    phi, n, _ = contact_geometry(b, torch.tensor([[0.1, 0.1]], dtype=D64))
    assert phi.item() < 0
    _close(n[0], [[1.0, 0.0]])
    # Rotated by 90 degrees: frame axis 0 is world +y.
    b = C.Box([0.3, 0.3], position=[0.0, 0.0], angle=math.pi / 2)
    _, n, _ = contact_geometry(b, torch.tensor([[-0.1, 0.1]], dtype=D64))
    _close(n[0], [[0.0, 1.0]], 1e-12)


def test_zero_gradient_normal_is_frame_axis_1():
    s = C.Sphere(0.2, position=[0.5, 0.5, 0.5], axis_angle=[0.0, 0.0, math.pi / 2])
    _, n, _ = contact_geometry(s, torch.tensor([[0.5, 0.5, 0.5]], dtype=D64))
    _close(n[0], [[-1.0, 0.0, 0.0]], 1e-12)  # Q e_1 for a quarter turn about z
    c = C.Capsule([0.2, 0.0], 0.1, position=[0.0, 0.0])
    _, n, _ = contact_geometry(c, torch.tensor([[0.1, 0.0]], dtype=D64))  # on the axis
    _close(n[0], [[0.0, 1.0]])


def test_capsule_distance_and_normal():
    c = C.Capsule([0.0, 0.0, 0.3], 0.1, position=[0.0, 0.0, 0.0])
    x = torch.tensor([[0.05, 0.0, 0.1], [0.0, 0.0, 0.35], [0.0, 0.2, 0.0]], dtype=D64)
    phi, n, _ = contact_geometry(c, x)
    _close(phi[0], [-0.05, -0.05, 0.1])
    _close(n[0], [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])


def test_sticky_rotating_disc_carries_node():
    s = C.Sphere(0.2, position=[0.5, 0.5], angular_velocity=3.0, friction=INF)
    # r = (0.1, 0): v_c = 3 (0, 0.1); the node moves into the disc (-x, n = +x).
    out = _apply([s], [[0.6, 0.5]], [[-1.0, 0.0]])
    _close(out, [[0.0, 0.3]], 1e-12)


def test_height_field_normal_slope_and_clamp():
    hf = C.HeightField([0.0, 0.1, 0.1], 0.5, origin=0.0)
    x = torch.tensor([[0.25, 0.0], [0.75, 0.05], [-1.0, -0.1], [0.25, 0.2]], dtype=D64)
    phi, n, _ = contact_geometry(hf, x)
    _close(phi[0], [-0.05, -0.05, -0.1, 0.15])
    s = 1 / math.sqrt(1 + 0.04)
    _close(n[0], [[-0.2 * s, s], [0.0, 1.0], [0.0, 1.0], [-0.2 * s, s]])


def test_height_field_3d_bilinear():
    H = np.array([[0.0, 0.0], [0.1, 0.3]])  # H[i, j] at (x_i, z_j) = (i, j) * 1.0
    hf = C.HeightField(H, 1.0, origin=[0.0, 0.0])
    x = torch.tensor([[0.5, 0.0, 0.5]], dtype=D64)
    phi, n, _ = contact_geometry(hf, x)
    _close(phi[0], [-0.1])  # H(0.5, 0.5) = mean of the four samples
    g = torch.tensor([-0.2, 1.0, -0.1], dtype=D64)  # dH/dx = 0.5 (0.1 + 0.3), dH/dz = 0.5 (0 + 0.2)
    _close(n[0], (g / g.norm()).unsqueeze(0).tolist())


def test_sdf_grid_matches_disc_and_no_contact_outside():
    # The interpolant's slope is a secant: off by at most h/2 |phi''| = 0.005 / r.
    xs = np.linspace(-0.5, 0.5, 101)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    sdf = C.SDFGrid(np.hypot(X, Y) - 0.3, 0.01, origin=[-0.5, -0.5], position=[0.5, 0.5])
    x = torch.tensor([[0.5 + 0.2133, 0.5 + 0.1237], [1.2, 0.5]], dtype=D64)
    phi, n, _ = contact_geometry(sdf, x)
    assert abs(phi[0, 0].item() - (math.hypot(0.2133, 0.1237) - 0.3)) < 1e-3
    radial = torch.tensor([0.2133, 0.1237], dtype=D64) / math.hypot(0.2133, 0.1237)
    assert torch.allclose(n[0, 0], radial, atol=2e-2)
    assert math.isinf(phi[0, 1].item())  # outside the sampled box


def test_mesh_sdf_box_face_normal():
    trimesh = pytest.importorskip("trimesh")
    m = C.MeshSDF(trimesh.creation.box(extents=(0.4, 0.2, 0.4)), resolution=24, position=[0.5, 0.5, 0.5])
    phi, n, _ = contact_geometry(m, torch.tensor([[0.52, 0.58, 0.49]], dtype=D64))
    assert abs(phi.item() + 0.02) < 1e-9  # 0.02 below the top face: exact on a grid-aligned face
    assert torch.allclose(n[0, 0], torch.tensor([0.0, 1.0, 0.0], dtype=D64), atol=1e-9)


def test_colliders_apply_in_order():
    # Two sticky colliders at one node, each engaging on what the previous one left:
    # the last one's velocity wins.
    a = C.HalfSpace([0, 1], position=[0.0, 0.5], velocity=[0.0, 1.0], friction=INF)
    c = C.HalfSpace([1, 0], position=[0.6, 0.0], velocity=[1.0, 0.0], friction=INF)
    _close(_apply([a, c], [[0.5, 0.4]], [[0.0, -1.0]]), [[1.0, 0.0]])
    _close(_apply([c, a], [[0.5, 0.4]], [[0.0, -1.0]]), [[0.0, 1.0]])


def test_reference_step_with_collider_block_rests_on_floor():
    # A block falling onto a frictionless floor half-space at y = 0.4 stops there;
    # without the floor it falls through.
    dim, n, dx = 2, 6, 1 / 24
    g = torch.stack(torch.meshgrid(*(torch.linspace(0.43, 0.53, n, dtype=D64),) * 2, indexing="ij"), -1)
    x = g.reshape(1, -1, dim).contiguous()
    N = x.shape[1]
    v = torch.zeros_like(x)
    v[..., 1] = -3.0
    Cm = torch.zeros(1, N, dim, dim, dtype=D64)
    F = torch.eye(dim, dtype=D64).expand(1, N, dim, dim).clone()
    floor = C.HalfSpace([0.0, 1.0], position=[0.0, 0.4])
    kw = dict(mass=1e-3, volume=1e-3, mu=50.0, lam=50.0, dx=dx, dt=5e-4, grid_res=24, gravity=(0.0, -9.8),
              bound=3)
    low = {}
    for name, cs in (("floor", [floor]), ("none", None)):
        state = (x, v, Cm, F)
        for _ in range(60):
            state = torchmpm.reference.mpm_step(*state, colliders=cs, **kw)
        low[name] = float(state[0][..., 1].min())
    assert low["floor"] > 0.4 - dx and low["none"] < 0.4 - dx, low


# --- bad input --------------------------------------------------------------------------------------------------

def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="normal must be non-zero"):
        C.HalfSpace([0.0, 0.0], position=[0.0, 0.0])
    with pytest.raises(ValueError, match="radius must be finite and > 0"):
        C.Sphere(-0.1, position=[0.0, 0.0])
    with pytest.raises(ValueError, match="half_extents must be finite and > 0"):
        C.Box([0.1, -0.2], position=[0.0, 0.0])
    with pytest.raises(ValueError, match="Capsule.radius"):
        C.Capsule([0.1, 0.0], -1.0, position=[0.0, 0.0])
    with pytest.raises(ValueError, match="heights must be finite; 1 of 3"):
        C.HeightField([0.0, float("nan"), 0.0], 0.1)
    with pytest.raises(ValueError, match="heights must have 1 or 2 dimensions"):
        C.HeightField(np.zeros((2, 2, 2)), 0.1)
    with pytest.raises(ValueError, match="at least 2 samples"):
        C.HeightField([0.0], 0.1)
    with pytest.raises(ValueError, match="spacing must be finite and > 0"):
        C.HeightField([0.0, 1.0], 0.0)
    with pytest.raises(ValueError, match="values must be finite"):
        C.SDFGrid(np.full((3, 3), np.inf), 0.1, origin=[0.0, 0.0])


def test_mesh_holes_repaired_or_refused_with_strict():
    # A hole trimesh.repair closes (two missing triangles) is closed; one it cannot (the faces
    # around a vertex) is filled by winding number with a warning (tests/test_colliders_mesh.py),
    # or refused with strict=True.
    trimesh = pytest.importorskip("trimesh")
    m = trimesh.creation.icosphere(subdivisions=2)
    small = trimesh.Trimesh(vertices=m.vertices, faces=m.faces[:-2])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert C.MeshSDF(small, strict=True, resolution=10).mesh.is_watertight
    around = trimesh.Trimesh(vertices=m.vertices, faces=m.faces[~np.isin(m.faces, [0]).any(1)])
    with pytest.raises(ValueError, match="not watertight: 5 open edges around 1 hole"):
        C.MeshSDF(around, strict=True)


def test_bad_pose_raises():
    with pytest.raises(ValueError, match=r"position must have shape \[2\] or \[B, 2\]"):
        C.Sphere(0.1, position=torch.zeros(2, 2, 2, dtype=D64))
    with pytest.raises(TypeError, match="must be a float32 or float64 tensor"):
        C.Sphere(0.1, position=torch.zeros(2, dtype=torch.int64))
    with pytest.raises(ValueError, match=r"rotation must have shape \[3, 3\]"):
        C.Sphere(0.1, position=[0.0, 0.0, 0.0], rotation=torch.eye(2, dtype=D64))
    with pytest.raises(ValueError, match="rotation must be a rotation matrix"):
        C.Box(0.1, position=[0.0, 0.0], rotation=[[2.0, 0.0], [0.0, 1.0]])
    with pytest.raises(ValueError, match="angular_velocity must have shape"):
        C.Sphere(0.1, position=[0.0, 0.0, 0.0], angular_velocity=1.0)
    with pytest.raises(ValueError, match="batch size"):
        C.Sphere(0.1, position=torch.zeros(3, 2, dtype=D64), velocity=torch.zeros(2, 2, dtype=D64))
    with pytest.raises(ValueError, match="friction must be >= 0"):
        C.Sphere(0.1, position=[0.0, 0.0], friction=-1.0)
    with pytest.raises(ValueError, match="must be finite"):
        C.Sphere(0.1, position=[float("nan"), 0.0])


def test_step_rejects_mismatched_colliders():
    x = torch.full((2, 4, 2), 0.5, dtype=torch.float32)
    Cm = torch.zeros(2, 4, 2, 2, dtype=torch.float32)
    F = torch.eye(2).expand(2, 4, 2, 2).contiguous()
    kw = dict(mass=1.0, volume=1.0, mu=1.0, lam=1.0, dx=0.1, dt=1e-3, grid_res=10, gravity=(0.0, 0.0))
    for step in (torchmpm.reference.mpm_step, torchmpm.mpm_step):
        with pytest.raises(TypeError, match=r"colliders\[0\].position has dtype torch.float64 but x has"):
            step(x, x, Cm, F, colliders=[C.Sphere(0.1, position=torch.zeros(2, dtype=D64))], **kw)
        with pytest.raises(ValueError, match=r"colliders\[1\] \(Sphere\) is 3D but x is 2D"):
            step(x, x, Cm, F, colliders=[C.Sphere(0.1, position=[0, 0]), C.Sphere(0.1, position=[0, 0, 0])], **kw)
        with pytest.raises(ValueError, match="pose batch of 3"):
            step(x, x, Cm, F, colliders=[C.Sphere(0.1, position=torch.zeros(3, 2))], **kw)
        with pytest.raises(TypeError, match=r"colliders\[0\] must be a torchmpm.colliders.Collider"):
            step(x, x, Cm, F, colliders=["floor"], **kw)


# --- builders ---------------------------------------------------------------------------------------------------

def test_terrain_builders():
    hf = terrain.from_function(lambda x: 0.1 * x, (0.0, 1.0), 11)
    assert hf.dim == 2 and hf.heights.shape == (11,) and abs(hf.spacing[0] - 0.1) < 1e-15
    assert torch.allclose(hf.heights, 0.1 * torch.linspace(0, 1, 11, dtype=D64))
    hf3 = terrain.from_function(lambda x, z: x + 2 * z, ((0.0, 1.0), (0.0, 2.0)), (3, 5), dim=3)
    assert hf3.heights.shape == (3, 5) and hf3.heights[2, 4].item() == 5.0
    a = terrain.rough((0.0, 1.0), 64, amplitude=0.05, base=0.2, seed=3)
    b = terrain.rough((0.0, 1.0), 64, amplitude=0.05, base=0.2, seed=3)
    c = terrain.rough((0.0, 1.0), 64, amplitude=0.05, base=0.2, seed=4)
    assert torch.equal(a.heights, b.heights) and not torch.equal(a.heights, c.heights)
    assert abs(float((a.heights - 0.2).abs().max()) - 0.05) < 1e-12
    img = np.array([[0, 255, 128], [255, 255, 0]], dtype=np.uint8)
    hi = terrain.from_image(img, ((0.0, 1.0), (0.0, 1.0)), (0.0, 1.0))
    assert hi.heights.shape == (2, 3) and hi.heights[0, 1].item() == 1.0 and hi.heights[1, 2].item() == 0.0
    h2 = terrain.from_array([0.0, 0.5, 1.0], (0.0, 2.0), friction=0.5)
    assert h2.spacing == (1.0,) and h2.friction == 0.5


def test_terrain_from_image_file(tmp_path):
    iio = pytest.importorskip("imageio.v3")
    img = (np.linspace(0, 255, 16).reshape(4, 4)).astype(np.uint8)
    path = tmp_path / "h.png"
    iio.imwrite(path, img)
    hf = terrain.from_image(path, ((0.0, 1.0), (0.0, 1.0)), (0.1, 0.3))
    assert hf.heights.shape == (4, 4)
    assert abs(hf.heights.min().item() - 0.1) < 1e-12 and abs(hf.heights.max().item() - 0.3) < 1e-12


def test_rotation_helpers():
    R = C.axis_angle_to_matrix([0.0, 0.0, math.pi / 2])
    assert torch.allclose(R @ torch.tensor([1.0, 0, 0], dtype=D64), torch.tensor([0.0, 1, 0], dtype=D64))
    q = torch.tensor([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)], dtype=D64)
    assert torch.allclose(C.quaternion_to_matrix(q), R)
    assert torch.allclose(C.axis_angle_to_matrix([0.0, 0.0, 0.0]), torch.eye(3, dtype=D64))
    v = torch.tensor([1e-9, 0.0, 0.0], dtype=D64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a: C.axis_angle_to_matrix(a), (v,))
    s = C.Sphere(0.1, position=[0.0, 0.0], velocity=[1.0, 0.0], angular_velocity=2.0)
    s2 = s.advanced(0.5)
    assert s2.t.tolist() == [0.5, 0.0] and torch.allclose(s2.Q, C.rotation_2d(1.0))
