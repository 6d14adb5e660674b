"""PLY export of rollouts: particle clouds with group colours and collider meshes per frame."""
import numpy as np
import pytest
import torch

from torchmpm import colliders as C
from torchmpm.colliders import terrain
from torchmpm.viz.export import collider_mesh, export_rollout

trimesh = pytest.importorskip("trimesh")


def _colliders(dim):
    cs = [C.HalfSpace([0.0, 1.0, 0.0][:dim], position=[0.0, 0.1, 0.0][:dim]),
          C.Sphere(0.1, position=[0.5, 0.5, 0.5][:dim]),
          C.Box([0.1, 0.05, 0.1][:dim], position=[0.3, 0.3, 0.3][:dim]),
          C.Capsule([0.1, 0.05, 0.0][:dim], 0.03, position=[0.6, 0.3, 0.6][:dim])]
    ext = (0.0, 1.0) if dim == 2 else ((0.0, 1.0), (0.0, 1.0))
    cs.append(terrain.rough(ext, 16, dim=dim, amplitude=0.02, base=0.05, seed=1))
    if dim == 3:
        cs.append(C.MeshSDF(trimesh.creation.box(extents=(0.1, 0.1, 0.1)), resolution=10, position=[0.5, 0.2, 0.5]))
    return cs


@pytest.mark.parametrize("dim", [2, 3])
def test_export_rollout_writes_readable_ply(tmp_path, dim):
    T, N = 3, 20
    x = torch.rand(T, 1, N, dim, dtype=torch.float64)
    groups = torch.tensor([0, 1, -1, 2] * 5)
    cs = _colliders(dim)
    paths = export_rollout(tmp_path, x, groups=groups, colliders=lambda t: cs)
    assert len(paths) == 2 * T
    cloud = trimesh.load(tmp_path / "particles_00001.ply")
    assert np.allclose(cloud.vertices[:, :dim], x[1, 0].numpy(), atol=1e-6)
    assert len(np.unique(np.asarray(cloud.colors)[:, :3], axis=0)) == 4  # three groups and passive
    mesh = trimesh.load(tmp_path / "colliders_00002.ply", process=False)
    want = sum(len(collider_mesh(c)[0]) for c in cs)
    assert len(mesh.vertices) == want and len(mesh.faces) > 0


def test_export_rollout_writes_the_final_step_and_material_colours(tmp_path):
    from torchmpm.materials import Fluid, Sand
    from torchmpm.viz import particle_colors

    T, N = 10, 6
    x = torch.rand(T, N, 2, dtype=torch.float64)
    materials = torch.tensor([Sand.id] * 3 + [Fluid.id] * 3)
    paths = export_rollout(tmp_path, x, materials=materials, every=4)
    assert [p.rsplit("_", 1)[1] for p in paths] == ["00000.ply", "00004.ply", "00008.ply", "00009.ply"]
    cloud = trimesh.load(tmp_path / "particles_00009.ply")
    assert np.allclose(cloud.vertices[:, :2], x[-1].numpy(), atol=1e-6)
    rgb = np.asarray(cloud.colors)[:, :3]
    want = np.round(particle_colors(N, materials=materials) * 255)
    assert np.abs(rgb.astype(float) - want).max() <= 1  # the renderer's palette: sand ochre, fluid blue
    with pytest.raises(ValueError, match="every must be an int >= 1"):
        export_rollout(tmp_path, x, every=0)


def test_collider_mesh_follows_the_pose():
    s = C.Sphere(0.1, position=[0.5, 0.5, 0.5])
    v, _ = collider_mesh(s)
    assert np.allclose(np.linalg.norm(v - 0.5, axis=1), 0.1)
    b = C.Box([0.2, 0.1, 0.05], position=[1.0, 0.0, 0.0], axis_angle=[0.0, 0.0, np.pi / 2])
    v, _ = collider_mesh(b)
    assert np.allclose(v.min(0), [0.9, -0.2, -0.05]) and np.allclose(v.max(0), [1.1, 0.2, 0.05])

    # A sampled signed distance exports its zero surface (closed, outwards), placed by the pose.
    ax = np.linspace(-0.2, 0.2, 21)
    values = np.linalg.norm(np.stack(np.meshgrid(ax, ax, ax, indexing="ij")), axis=0) - 0.1
    g = C.SDFGrid(values, 0.02, origin=[-0.2] * 3, position=[0.5, 0.4, 0.3])
    v, f = collider_mesh(g)
    assert np.abs(np.linalg.norm(v - [0.5, 0.4, 0.3], axis=1) - 0.1).max() < 0.02
    m = trimesh.Trimesh(v, f, process=False)
    assert m.is_watertight and m.volume == pytest.approx(4 / 3 * np.pi * 0.1 ** 3, rel=0.05)
    empty = C.SDFGrid(np.ones((3, 3, 3)), 0.1, origin=[0, 0, 0])  # nothing inside: an empty mesh
    assert [a.shape for a in collider_mesh(empty)] == [(0, 3), (0, 3)]
    assert C.SDFGrid(np.ones((3, 3)), 0.1, origin=[0, 0]).local_mesh()[1].shape == (0, 3)


def test_frames_draw_colliders():
    from torchmpm import viz as render
    from torchmpm.viz.colliders import COLLIDER_COLOR

    grey = np.round(np.asarray(COLLIDER_COLOR) * 255).astype(np.uint8)
    x = torch.full((4, 2), 0.9, dtype=torch.float64)
    img = render.render_frame_2d(x, colliders=[C.Sphere(0.1, position=[0.5, 0.5])], resolution=100)
    assert (img[50, 50] == grey).all() and (img[10, 10] == 255).all()  # centre inside, corner outside
    hf = terrain.from_array([0.2, 0.2], (0.0, 1.0))
    img = render.render_frame_2d(x, colliders=hf, resolution=100)
    assert (img[95, 50] == grey).all() and (img[70, 50] == 255).all()  # below y = 0.2, above it
    x3 = torch.rand(50, 3, dtype=torch.float64) * 0.1 + 0.45
    with_c = render.render_frame_3d(x3, colliders=[C.Box(0.05, position=[0.3, 0.5, 0.5])], floor=None, resolution=64)
    without = render.render_frame_3d(x3, floor=None, resolution=64)
    assert not np.array_equal(with_c, without)
