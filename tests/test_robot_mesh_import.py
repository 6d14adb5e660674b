"""Real meshes into robots: mass equals mesh volume, unions of overlapping shells, the groups
function's frame, and the import's warnings and out-of-domain advice."""
import math
import re
import warnings

import numpy as np
import pytest
import torch
import trimesh

from torchmpm.robot import Robot, from_mesh, shapes
from torchmpm.robot.mesh import MeshImportWarning, OpenMeshWarning, closed_shells
from torchmpm.simulator import Grid, Simulator

DX = 1 / 48


def mm_plate_with_boss():
    """A CAD-like part in millimetres: a 60 x 20 x 12 plate and a cylinder (r 6, 30 long) through it along z.

    Both are closed shells of one mesh, overlapping where the cylinder passes the plate.
    Returns ``(mesh, union volume in mm^3)``.
    """
    plate = trimesh.creation.box((60.0, 20.0, 12.0))
    boss = trimesh.creation.cylinder(radius=6.0, height=30.0, sections=96)
    boss.apply_translation((18.0, 0.0, 9.0))  # z in [-6, 24]: through the plate's thickness and above it
    mesh = trimesh.util.concatenate([plate, boss])
    inside = boss.volume * 12.0 / 30.0  # the cylinder's length inside the plate's thickness
    return mesh, plate.volume + boss.volume - inside


def overlapping_boxes():
    """Two closed boxes in one Trimesh (a multi-body export); the second is turned 30 degrees about z."""
    a = trimesh.creation.box((0.20, 0.10, 0.10))
    b = trimesh.creation.box((0.16, 0.10, 0.10))
    b.apply_transform(trimesh.transformations.rotation_matrix(math.radians(30), (0, 0, 1)))
    b.apply_translation((0.06, 0.03, 0.0))
    return trimesh.util.concatenate([a, b])


def union_volume_monte_carlo(boxes_mesh, n=400_000, seed=0):
    """The union's volume of the boxes' shells by sampling (each shell's own inside test, no lattice)."""
    shells = boxes_mesh.split(only_watertight=True)
    lo, hi = boxes_mesh.bounds
    p = lo + np.random.default_rng(seed).random((n, 3)) * (hi - lo)
    inside = np.zeros(n, bool)
    for s in shells:
        # A box is convex: inside all its face planes.
        d = (p[:, None, :] - s.triangles[None, :, 0, :])
        inside |= (np.einsum("pfk,fk->pf", d, s.face_normals) <= 0).all(1)
    return float(inside.mean() * np.prod(hi - lo))


# ---------------------------------------------------------------- mass = mesh volume


def test_mm_cad_part_mass_is_mesh_volume_times_density():
    mesh, union_mm3 = mm_plate_with_boss()
    fit = ((0.2, 0.1, 0.3), (0.6, 0.5, 0.7))  # 0.4 wide: the plate's 60 mm span it
    r = from_mesh(mesh, DX, fit=fit, density=3.0)
    factor = 0.4 / 60.0  # the limiting axis is x
    expect = union_mm3 * factor ** 3 * 3.0
    assert float(r.mass.sum()) == pytest.approx(expect, rel=5e-3)
    # the lattice alone (h^3 per particle) misses by more than the tolerance: the scaling is what fixes it
    h = DX / 2
    assert abs(r.n_particles * h ** 3 * 3.0 / expect - 1) > 5e-3


def test_mm_plate_with_scale_weighs_its_volume():
    plate = trimesh.creation.box((60.0, 20.0, 12.0))
    r = from_mesh(plate, 1 / 128, scale=0.001, lower=(0.2, 0.2, 0.2), density=1000.0)
    assert float(r.mass.sum()) == pytest.approx(0.060 * 0.020 * 0.012 * 1000.0, rel=1e-9)


def test_0105_box_mass_exact_like_shapes_box():
    lower, size = (0.1, 0.1, 0.1), (0.105, 0.1, 0.1)
    r = from_mesh(trimesh.creation.box(size), 0.02, lower=lower)
    assert r.n_particles * 0.01 ** 3 == pytest.approx(1.1e-3)  # the lattice holds 11 x 10 x 10 points: +4.8%
    assert float(r.particle_volume.sum()) == pytest.approx(0.105 * 0.1 * 0.1, rel=1e-12)
    b = shapes.box(lower, size, dx=0.02)
    assert float(r.mass.sum()) == pytest.approx(float(b.mass.sum()), rel=1e-12)


def test_mass_is_kept_per_part():
    """A two-part scene: each part's particles sum to that part's mesh volume, not a shared average."""
    scene = trimesh.Scene()
    big = trimesh.creation.box((0.205, 0.1, 0.1))
    small = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    small.apply_translation((0.2, 0.0, 0.0))
    scene.add_geometry(big, node_name="a_big", geom_name="a_big")
    scene.add_geometry(small, node_name="b_ball", geom_name="b_ball")
    r = from_mesh(scene, 0.02, groups="parts", lower=(0.1, 0.1, 0.1))
    for name, m in (("a_big", big), ("b_ball", small)):
        assert float(r.particle_volume[r.group_mask(name)].sum()) == pytest.approx(m.volume, rel=1e-9)
    # different parts, different particle volumes
    assert len(torch.unique(r.particle_volume)) == 2


def test_open_part_keeps_the_lattice_volume():
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    keep = ball.triangles_center[:, 2] < 0.08  # a cap cut off: a hole too large for fill_holes
    opened = trimesh.Trimesh(ball.vertices, ball.faces[keep])
    with pytest.warns(OpenMeshWarning):
        r = from_mesh(opened, 0.02, lower=(0.1, 0.1, 0.1))
    assert torch.allclose(r.particle_volume, torch.full_like(r.particle_volume, 0.01 ** 3), rtol=1e-12, atol=0)


# ---------------------------------------------------------------- unions of shells


def test_overlapping_shells_fill_their_union():
    mesh = overlapping_boxes()
    assert mesh.is_watertight and len(mesh.split(only_watertight=True)) == 2
    union = union_volume_monte_carlo(mesh)
    r = from_mesh(mesh, 0.02, lower=(0.1, 0.1, 0.1))
    h = 0.01
    assert r.n_particles * h ** 3 == pytest.approx(union, rel=0.04)
    # mass per item 1: the union's volume (not trimesh's mesh.volume, which counts the overlap twice)
    # (the overlap, a region some 10 lattice points across, is only known to the lattice's resolution)
    assert float(r.mass.sum()) == pytest.approx(union, rel=0.04)
    assert mesh.volume > 1.1 * union


def test_union_fill_in_slabs_matches(monkeypatch):
    from torchmpm.geometry import inside as _inside
    whole = from_mesh(overlapping_boxes(), 0.02, lower=(0.1, 0.1, 0.1))
    monkeypatch.setattr(_inside, "_CELL_CHUNK", 500)  # many slabs
    monkeypatch.setattr(_inside, "_PAIR_CHUNK", 1000)  # and many triangle chunks
    sliced = from_mesh(overlapping_boxes(), 0.02, lower=(0.1, 0.1, 0.1))
    assert torch.equal(whole.positions, sliced.positions)
    assert torch.equal(whole.particle_volume, sliced.particle_volume)


def test_a_cavity_stays_empty_and_an_inside_out_shell_is_a_body():
    outer = trimesh.creation.box((0.2, 0.2, 0.2))
    inner = trimesh.creation.box((0.1, 0.1, 0.1))
    inner.invert()  # a hollow part: the inner shell faces into the cavity
    hollow = trimesh.util.concatenate([outer, inner])
    r = from_mesh(hollow, 0.02, lower=(0.1, 0.1, 0.1))
    centre = r.positions.mean(0)
    assert not bool(((r.positions - centre).abs() < 0.05).all(1).any())  # nothing in the cavity
    assert float(r.particle_volume.sum()) == pytest.approx(0.2 ** 3 - 0.1 ** 3, rel=1e-9)
    # the same boxes side by side, one inside out by mistake: both are solid
    apart = inner.copy()
    apart.apply_translation((0.3, 0.0, 0.0))
    r2 = from_mesh(trimesh.util.concatenate([outer, apart]), 0.02, lower=(0.1, 0.1, 0.1))
    assert float(r2.particle_volume.sum()) == pytest.approx(0.2 ** 3 + 0.1 ** 3, rel=1e-9)
    assert r2.n_particles == 20 ** 3 + 10 ** 3


def test_closed_shells_rules():
    single = closed_shells(trimesh.creation.box((0.1, 0.2, 0.3)), "box")
    assert not single.nonzero and single.signed_volume == pytest.approx(0.006)
    two = closed_shells(overlapping_boxes(), "two boxes")
    assert two.nonzero and two.signed_volume == pytest.approx(overlapping_boxes().volume)
    # boxes sharing a face (four faces on its edges) are one shell: parity, and the volume of both
    a = trimesh.creation.box((0.1, 0.1, 0.1))
    b = a.copy()
    b.apply_translation((0.1, 0.0, 0.0))
    glued = trimesh.util.concatenate([a, b])
    glued.merge_vertices()
    shells = closed_shells(glued, "glued")
    assert not shells.nonzero and shells.signed_volume == pytest.approx(0.002)
    r = from_mesh(glued, 0.02, lower=(0.1, 0.1, 0.1))
    assert r.n_particles == 2000 and float(r.particle_volume.sum()) == pytest.approx(0.002, rel=1e-9)
    # one face wound the wrong way: the fill does not care, the volume is rewound to the box's
    faces = a.faces.copy()
    faces[0] = faces[0][::-1]
    flipped = trimesh.Trimesh(a.vertices, faces, process=False)
    r = from_mesh(flipped, 0.02, lower=(0.1, 0.1, 0.1))
    assert r.n_particles == 1000 and float(r.particle_volume.sum()) == pytest.approx(0.001, rel=1e-9)


# ---------------------------------------------------------------- the groups function's frame


def test_groups_function_sees_world_coordinates():
    finger = trimesh.creation.box((60.0, 12.0, 12.0))  # millimetres, centred on the origin
    seen = []

    def split_at_middle(p):
        seen.append(p.copy())
        return (p[:, 0] >= 0.5).astype(np.int64)

    r = from_mesh(finger, DX, fit=((0.2, 0.1, 0.4), (0.8, 0.9, 0.9)), groups=split_at_middle, jitter=0.5)
    np.testing.assert_array_equal(seen[0], r.positions.numpy())
    lo, hi = r.bounding_box()
    assert 0.2 < float(lo[0]) < 0.21 and 0.79 < float(hi[0]) < 0.8
    counts = r.group_counts()
    assert list(counts) == ["group_0", "group_1"]
    assert counts["group_0"] == pytest.approx(counts["group_1"], rel=0.1)
    assert bool((r.positions[r.group_mask("group_1"), 0] >= 0.5).all())


# ---------------------------------------------------------------- warnings and advice


def test_mm_file_scaled_but_left_on_the_origin_warns_with_its_extent():
    part = trimesh.creation.box((60.0, 20.0, 12.0))
    with pytest.warns(MeshImportWarning) as record:
        from_mesh(part, DX, scale=0.001)
    messages = [str(w.message) for w in record]
    assert len(messages) == 2
    assert re.search(r"spanning \[-0.03, -0.01, -0.006\] .. \[0.03, 0.01, 0.006\] \(extents \[0.06, 0.02, 0.012\]"
                     r".*below dx/2 .* fit=\(lower, upper\)", messages[0]), messages[0]
    assert "2.88 cells of dx=0.0208333 across): fewer than 4 cells across" in messages[1]


def test_tiny_robot_warns():
    part = trimesh.creation.box((30.0, 12.0, 12.0))  # 0.03 wide with scale=0.001: 1.4 cells of dx = 1/48
    with pytest.warns(MeshImportWarning, match="fewer than 4 cells across"):
        from_mesh(part, DX, scale=0.001, lower=(0.3, 0.3, 0.3), particles_per_cell=4)


def test_placed_robot_does_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        from_mesh(trimesh.creation.box((60.0, 20.0, 12.0)), DX, fit=((0.2, 0.1, 0.3), (0.6, 0.5, 0.7)),
                  groups="kmeans:2")


def test_parts_or_colors_making_one_group_say_why():
    box = trimesh.creation.box((0.2, 0.1, 0.1))
    with pytest.warns(MeshImportWarning, match=r"groups='parts' made one actuator group of all \d+ particles: "
                                               r"the mesh has one part"):
        from_mesh(box, 0.02, groups="parts", lower=(0.1, 0.1, 0.1))
    box.visual.face_colors = (200, 30, 30, 255)
    with pytest.warns(MeshImportWarning, match=r"groups='colors' made one .*one face colour \(#c81e1e\)"):
        from_mesh(box, 0.02, groups="colors", lower=(0.1, 0.1, 0.1))
    two = box.copy()
    two.visual.face_colors[:6] = (0, 0, 255, 255)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = from_mesh(two, 0.02, groups="colors", lower=(0.1, 0.1, 0.1))
    assert r.n_groups == 2


def test_out_of_domain_errors_suggest_fit_for_mesh_robots():
    with pytest.warns(MeshImportWarning):
        r = from_mesh(trimesh.creation.box((0.2, 0.1, 0.1)), 1 / 32)
    with pytest.raises(ValueError, match=r"imported from the mesh: Robot.from_mesh\(\.\.\., fit=\(lower, upper\)\).*"
                                         r"e.g. fit=\(\(0.0938, 0.0938, 0.0938\), \(0.875, 0.875, 0.875\)\)"):
        r.check_inside(1 / 32, 32)
    with pytest.raises(ValueError, match=r"outside the simulation domain.*fit=\(lower, upper\)"):
        Simulator.from_robot(r, grid=Grid(1 / 32, 32), dt=1e-3)
    moved = r.translate((0.05, 0.0, 0.0))  # still partly outside; a copy keeps the advice
    with pytest.raises(ValueError, match="fit="):
        moved.check_inside(1 / 32, 32)
    # a robot that did not come from a mesh gets no fit= advice
    b = shapes.box((-0.1, 0.1, 0.1), (0.2, 0.1, 0.1), dx=1 / 32)
    with pytest.raises(ValueError) as exc:
        b.check_inside(1 / 32, 32)
    assert "fit=" not in str(exc.value)
    # once placed, the mesh robot builds a simulator
    placed = r.translate((0.3, 0.3, 0.3))
    placed.check_inside(1 / 32, 32)
    Simulator.from_robot(placed, grid=Grid(1 / 32, 32), dt=2e-4)


def test_pneumatic_sign_convention_is_documented_and_true():
    """A free pneumatic block given a negative activation inflates (its volume grows); a positive one shrinks."""
    from torchmpm.robot.robot import ActuatorGroup
    assert "inflating a pneumatic chamber is ``a < 0``" in ActuatorGroup.__doc__
    assert "inflating a chamber is a negative activation" in " ".join(Robot.from_mesh.__doc__.split())

    block = from_mesh(trimesh.creation.box((0.2, 0.2, 0.2)), 1 / 32, groups=lambda p: np.zeros(len(p), int),
                      kind="pneumatic", lower=(0.4, 0.4, 0.4), E=100.0)
    assert block.groups[0].kind == "pneumatic"
    sim = Simulator.from_robot(block, grid=Grid(1 / 32, 32), dt=5e-4, gravity=0.0, strength=5.0,
                               dtype=torch.float64)

    def volume_after(a):
        res = sim.rollout(None, 60, lambda t, obs: torch.full((1, 1), a, dtype=torch.float64))
        return float(torch.linalg.det(res.state.F[0]).mean())

    assert volume_after(-1.0) > 1.001
    assert volume_after(1.0) < 0.999
