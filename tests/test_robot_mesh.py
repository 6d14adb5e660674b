"""Robots from meshes: counts, part/colour/function/k-means groups, fibres, bad inputs."""
import re

import numpy as np
import pytest
import torch
import trimesh

from torchmpm.robot import Robot, from_mesh
from torchmpm.geometry import inside as _inside
from torchmpm.robot.mesh import OpenMeshWarning

H = 0.01  # lattice spacing of dx = 0.02 with 2 particles per cell

# The meshes here sit on the origin, outside every grid, on purpose (the frame is easy to check);
# the warning that says so is tested in test_robot_mesh_import.py.
pytestmark = pytest.mark.filterwarnings("ignore:.*outside every simulation grid:torchmpm.robot.mesh.MeshImportWarning")


def three_box_scene():
    """body on two legs; every face lies on the H/2 offset lattice of the union box."""
    scene = trimesh.Scene()
    parts = {
        "body": ((0.30, 0.10, 0.10), (0.0, 0.10, 0.0)),
        "leg_left": ((0.04, 0.10, 0.04), (-0.10, 0.0, 0.0)),
        "leg_right": ((0.04, 0.10, 0.04), (0.10, 0.0, 0.0)),
    }
    for name, (ext, centre) in parts.items():
        m = trimesh.creation.box(ext)
        m.apply_translation(centre)
        scene.add_geometry(m, geom_name=name, node_name=name)
    return scene, parts


def in_box(p, ext, centre, tol=1e-9):
    lo = np.array(centre) - np.array(ext) / 2
    hi = np.array(centre) + np.array(ext) / 2
    return bool(((p >= lo - tol) & (p <= hi + tol)).all())


@pytest.mark.parametrize("make, volume", [
    (lambda: trimesh.creation.box((0.3, 0.2, 0.1)), 0.3 * 0.2 * 0.1),
    (lambda: trimesh.creation.icosphere(subdivisions=3, radius=0.1), None),
    (lambda: trimesh.creation.cylinder(radius=0.05, height=0.2, sections=64), None),
])
def test_counts_match_volume(make, volume):
    mesh = make()
    volume = volume or mesh.volume
    r = from_mesh(mesh, dx=0.02)
    assert r.dim == 3 and r.n_groups == 0
    assert abs(r.n_particles / (volume / H ** 3) - 1) < 0.03
    # one volume per particle of a one-part mesh, summing to the mesh's volume
    assert torch.allclose(r.particle_volume, torch.full((r.n_particles,), mesh.volume / r.n_particles,
                                                        dtype=torch.float64), rtol=1e-12, atol=0)
    assert float(r.particle_volume.sum()) == pytest.approx(mesh.volume, rel=1e-12)
    # every particle is inside: compare with an analytic inside test of the same mesh family
    lo, hi = mesh.bounds
    assert (r.positions.numpy() >= lo - 1e-12).all() and (r.positions.numpy() <= hi + 1e-12).all()


def test_box_exact_and_sphere_inside():
    r = from_mesh(trimesh.creation.box((0.3, 0.2, 0.1)), dx=0.02)
    assert r.n_particles == 30 * 20 * 10
    s = from_mesh(trimesh.creation.icosphere(subdivisions=4, radius=0.1), dx=0.02, particles_per_cell=4)
    d = s.positions.norm(dim=1)
    assert float(d.max()) <= 0.1 and float(d.max()) > 0.1 - 2 * 0.005
    # lattice points well inside are all present: count those with |p| < 0.09 against the full lattice
    ax = (np.arange(-40, 40) + 0.5) * 0.005
    g = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    assert int((np.linalg.norm(g, axis=1) < 0.09).sum()) == int((d < 0.09).sum())


def test_slab_processing_matches(monkeypatch):
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    whole = from_mesh(mesh, dx=0.02)
    monkeypatch.setattr(_inside, "_CELL_CHUNK", 500)  # force many slabs
    monkeypatch.setattr(_inside, "_PAIR_CHUNK", 1000)  # and many triangle chunks
    sliced = from_mesh(mesh, dx=0.02)
    assert torch.equal(whole.positions, sliced.positions)


@pytest.mark.parametrize("suffix", ["glb", "obj"])
def test_named_parts_from_file(tmp_path, suffix):
    scene, parts = three_box_scene()
    path = tmp_path / f"robot.{suffix}"
    scene.export(path)
    r = Robot.from_mesh(path, dx=0.02, groups={"leg_right": {"kind": "pneumatic"},
                                               "leg_left": {"fiber": (0, 1, 0), "kind": "uniaxial"}})
    # mapping order is channel order
    assert [g.name for g in r.groups] == ["leg_right", "leg_left"]
    assert r.groups[0].kind == "pneumatic" and r.groups[1].fiber == (0.0, 1.0, 0.0)
    for name in ("leg_left", "leg_right"):
        p = r.positions[r.group_mask(name)].numpy()
        ext, centre = parts[name]
        assert in_box(p, ext, centre)
        assert abs(len(p) / (np.prod(ext) / H ** 3) - 1) < 0.03
    body = r.positions[r.group < 0].numpy()
    assert in_box(body, *parts["body"])
    assert r.n_passive == pytest.approx(0.3 * 0.1 * 0.1 / H ** 3, rel=0.03)


def test_parts_rule_regex_and_principal_axis(tmp_path):
    scene, parts = three_box_scene()
    path = tmp_path / "robot.glb"
    scene.export(path)
    r = from_mesh(path, dx=0.02, groups=re.compile(r"^leg_"))
    assert sorted(g.name for g in r.groups) == ["leg_left", "leg_right"]
    for g in r.groups:
        # legs are 0.04 x 0.10 x 0.04: the principal axis is y
        assert np.allclose(np.abs(g.fiber), (0, 1, 0), atol=1e-9)
    everything = from_mesh(path, dx=0.02, groups="parts")
    assert [g.name for g in everything.groups] == ["body", "leg_left", "leg_right"]
    assert np.allclose(everything.groups[0].fiber, (1, 0, 0), atol=1e-9)  # the body is long in x
    assert everything.n_passive == 0


def test_obj_groups_split(tmp_path):
    scene, parts = three_box_scene()
    path = tmp_path / "g.obj"
    scene.export(path)
    text = path.read_text().replace("\no ", "\ng ")  # OBJ groups instead of objects
    path.write_text(text)
    r = from_mesh(path, dx=0.02, groups="parts")
    assert sorted(r.group_counts()) == ["body", "leg_left", "leg_right"]


def test_scene_transform_applied():
    scene = trimesh.Scene()
    T = trimesh.transformations.translation_matrix((0.5, 0.25, 0.5))
    scene.add_geometry(trimesh.creation.box((0.1, 0.1, 0.1)), node_name="cube", geom_name="cube_geom",
                       transform=T)
    r = from_mesh(scene, dx=0.02, groups={"cube_geom": "actuator"})  # geometry names work too
    assert torch.allclose(r.positions.mean(0), torch.tensor([0.5, 0.25, 0.5], dtype=torch.float64))
    assert r.groups[0].name == "actuator" and r.n_passive == 0


def test_unknown_part_names(tmp_path):
    scene, _ = three_box_scene()
    with pytest.raises(ValueError, match=r"unknown part name\(s\) \['arm'\].*\['body', 'leg_left', 'leg_right'\]"):
        from_mesh(scene, dx=0.02, groups={"arm": "passive", "body": "passive"})
    with pytest.raises(ValueError, match="no part name matches 'tail'"):
        from_mesh(scene, dx=0.02, groups=re.compile("tail"))


def colored_cube():
    m = trimesh.creation.box((0.2, 0.2, 0.2))
    colors = np.tile([200, 200, 200, 255], (len(m.faces), 1)).astype(np.uint8)
    colors[m.face_normals[:, 0] > 0.5] = [255, 0, 0, 255]
    m.visual.face_colors = colors
    return m


def test_face_colors(tmp_path):
    path = tmp_path / "cube.ply"
    colored_cube().export(path)
    r = from_mesh(path, dx=0.02, groups="colors")
    assert sorted(r.group_counts()) == ["color_c8c8c8", "color_ff0000"]
    p = r.positions[r.group_mask("color_ff0000")].numpy()
    # the +x face is nearest: x is the largest coordinate, up to the lattice spacing
    assert (p[:, 0] > 0).all()
    assert (p[:, 0] + 1e-9 >= np.abs(p[:, 1:]).max(1) - H).all()
    q = r.positions[r.group_mask("color_c8c8c8")].numpy()
    # and no grey particle lies clearly inside the +x pyramid
    dist_to_faces = 0.1 - np.abs(q)  # distance to the +-x, +-y, +-z faces
    clearly_red = (q[:, 0] > 0) & (dist_to_faces[:, 0] + H < np.delete(dist_to_faces, 0, 1).min(1))
    assert not clearly_red.any()
    # the +x pyramid holds about 1/6 of the cube
    assert len(p) / r.n_particles == pytest.approx(1 / 6, abs=0.03)
    red = from_mesh(path, dx=0.02, groups={(255, 0, 0): {"name": "red", "kind": "three_axis"}})
    assert [g.name for g in red.groups] == ["red"] and red.n_actuators == 3
    assert red.group_counts()["red"] == len(p)
    with pytest.raises(ValueError, match=r"colour\(s\) \[\(0, 255, 0\)\] do not occur.*\(255, 0, 0\)"):
        from_mesh(path, dx=0.02, groups={(0, 255, 0): "green"})


def test_function_of_position_and_kmeans():
    mesh = trimesh.creation.box((0.4, 0.1, 0.1))
    r = from_mesh(mesh, dx=0.02, groups=lambda p: np.where(p[:, 0] > 0.1, 1, np.where(p[:, 0] < -0.1, 0, -1)))
    assert [g.name for g in r.groups] == ["group_0", "group_1"]
    assert (r.positions[r.group_mask(0)][:, 0] < -0.1).all() and (r.positions[r.group_mask(1)][:, 0] > 0.1).all()
    assert r.n_passive == 20 * 10 * 10
    k = from_mesh(mesh, dx=0.02, groups=2, seed=1)
    assert [g.name for g in k.groups] == ["cluster_0", "cluster_1"]
    # the split is at x = 0 up to one lattice layer (ties at the midpoint)
    assert (k.positions[k.group_mask(0)][:, 0] < 2 * H).all() and (k.positions[k.group_mask(1)][:, 0] > -2 * H).all()
    assert abs(k.group_counts()["cluster_0"] - 2000) <= 100
    assert all(np.allclose(g.fiber, (1, 0, 0)) for g in k.groups)  # halves are still longest in x
    with pytest.raises(ValueError, match=r"one id per point, shape \[4000\], got shape \[3\]"):
        from_mesh(mesh, dx=0.02, groups=lambda p: np.zeros(3, dtype=int))


def test_jitter_scale_lower():
    mesh = trimesh.creation.box((0.1, 0.1, 0.1))
    r = from_mesh(mesh, dx=0.02, scale=2.0, lower=(0.3, 0.4, 0.5), jitter=0.5, seed=7)
    assert r.n_particles == 20 ** 3
    lo, hi = r.bounding_box()
    assert np.allclose(lo.numpy(), (0.3, 0.4, 0.5), atol=H) and np.allclose(hi.numpy(), (0.5, 0.6, 0.7), atol=H)
    assert not torch.equal(r.positions, from_mesh(mesh, dx=0.02, scale=2.0, lower=(0.3, 0.4, 0.5)).positions)


def test_fit_into_box_keeps_aspect_ratio():
    mm = trimesh.creation.box((300.0, 200.0, 100.0))  # millimetres
    r = from_mesh(mm, dx=0.02, fit=((0.1, 0.2, 0.3), (0.7, 0.9, 0.9)))
    # x limits the factor: 0.6 / 300 = 0.002 (y allows 0.7 / 200, z 0.6 / 100), so 0.6 x 0.4 x 0.2
    ref = from_mesh(mm, dx=0.02, scale=0.002, lower=(0.1, 0.2, 0.3))
    assert torch.equal(r.positions, ref.positions)
    lo, hi = r.bounding_box()
    assert lo.tolist() == pytest.approx([0.1 + H / 2, 0.2 + H / 2, 0.3 + H / 2])
    assert hi.tolist() == pytest.approx([0.7 - H / 2, 0.6 - H / 2, 0.5 - H / 2])
    with pytest.raises(ValueError, match="fit replaces scale and lower"):
        from_mesh(mm, dx=0.02, fit=((0, 0, 0), (1, 1, 1)), scale=0.001)
    with pytest.raises(ValueError, match="fit lower must have 3 components"):
        from_mesh(mm, dx=0.02, fit=((0, 0), (1, 1)))


def test_group_words_and_too_few_particles_for_kmeans():
    mesh = trimesh.creation.box((0.4, 0.1, 0.1))
    assert torch.equal(from_mesh(mesh, dx=0.02, groups="kmeans:3").group, from_mesh(mesh, dx=0.02, groups=3).group)
    scene, _ = three_box_scene()
    assert [g.name for g in from_mesh(scene, dx=0.02, groups="regex:^leg_").groups] == ["leg_left", "leg_right"]
    # dx just below the object's size: two particles, four groups asked for
    with pytest.raises(ValueError, match=r"too few particles for 4 k-means groups: only 2 particle\(s\) lie inside "
                                         r"the mesh at dx=0.39.*use a smaller dx \(about 0.0215 gives some 100"):
        from_mesh(mesh, dx=0.39, particles_per_cell=1, groups="kmeans:4")
    with pytest.raises(ValueError, match="k-means groups are written 'kmeans:K'"):
        from_mesh(mesh, dx=0.02, groups="kmeans4")


# ------------------------------------------------------------------ bad input
def test_missing_and_unsupported_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="mesh file not found"):
        from_mesh(tmp_path / "nothing.glb", dx=0.02)
    bad = tmp_path / "robot.xyzw"
    bad.write_text("hello")
    with pytest.raises(ValueError, match=r"unsupported mesh format '.xyzw'.*trimesh reads: .*glb"):
        from_mesh(bad, dx=0.02)
    png = tmp_path / "robot.png"
    png.write_bytes(b"")
    with pytest.raises(ValueError, match="is an image.*from_image"):
        from_mesh(png, dx=0.02)
    junk = tmp_path / "junk.stl"
    junk.write_bytes(b"\x00\x01garbage")
    with pytest.raises(ValueError, match="could not read|holds no triangle mesh"):
        from_mesh(junk, dx=0.02)


def test_not_watertight_repaired_or_refused_with_strict():
    b = trimesh.creation.box((0.2, 0.2, 0.2))
    one_hole = trimesh.Trimesh(b.vertices, b.faces[1:], process=False)
    assert not one_hole.is_watertight
    r = from_mesh(one_hole, dx=0.02, strict=True)  # repaired by fill_holes: no warning, no refusal
    assert r.n_particles == 20 ** 3
    c = trimesh.creation.cylinder(radius=0.1, height=0.3, sections=16)
    tube = trimesh.Trimesh(c.vertices, c.faces[np.abs(c.face_normals[:, 2]) < 0.5])
    with pytest.raises(ValueError, match=r"not watertight: 32 open edges around 2 holes .*strict=True"):
        from_mesh(tube, dx=0.02, strict=True)
    with pytest.warns(OpenMeshWarning, match=r"32 open edges around 2 holes \(hole area about 0.0612, 33% of"):
        open_tube = from_mesh(tube, dx=0.02)
    # the open ends are closed smoothly: nearly all of the solid cylinder is filled
    full = from_mesh(c, dx=0.02)
    assert 0.9 * full.n_particles < open_tube.n_particles <= full.n_particles


def holey_sphere():
    """An icosphere and the same surface with three small patches of faces (holes of 6 faces) removed."""
    closed = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    centres = closed.triangles_center
    drop = np.zeros(len(closed.faces), bool)
    for d in ((1, 0.2, 0.1), (-0.3, 1, 0.2), (0.1, -0.4, -1)):
        d = np.array(d) / np.linalg.norm(d)
        vertex = closed.vertices[np.argmax(closed.vertices @ d)]
        drop |= np.isin(closed.faces, np.flatnonzero(np.all(closed.vertices == vertex, axis=1))).any(1)
    return closed, trimesh.Trimesh(closed.vertices, closed.faces[~drop], process=False), drop


def test_open_mesh_imports_like_the_closed_one():
    closed, holey, drop = holey_sphere()
    assert drop.sum() >= 15 and not holey.is_watertight
    with pytest.raises(ValueError, match="not watertight: .* open edges around 3 holes"):
        from_mesh(holey, dx=0.02, particles_per_cell=4, strict=True)
    with pytest.warns(OpenMeshWarning, match=r"open edges around 3 holes \(hole area about .*% of the surface area"):
        r = from_mesh(holey, dx=0.02, particles_per_cell=4)
    ref = from_mesh(closed, dx=0.02, particles_per_cell=4)
    # the same lattice, and the same points but for a few next to the holes
    a = {tuple(p) for p in np.round(ref.positions.numpy() / 0.005 - 0.5).astype(int)}
    b = {tuple(p) for p in np.round(r.positions.numpy() / 0.005 - 0.5).astype(int)}
    assert b <= a
    assert len(a - b) <= 0.002 * len(a)
    missing = np.array(sorted(a - b)) * 0.005 + 0.0025 if a - b else np.zeros((0, 3))
    hole_centres = closed.triangles_center[drop]
    for p in missing:
        assert np.linalg.norm(hole_centres - p, axis=1).min() < 0.03
    assert r.n_particles == pytest.approx(ref.n_particles, rel=0.002)


def test_winding_numbers_of_open_mesh_match_solid_angle_sum():
    """The scan-plus-caps inside test equals summing solid angles over every triangle."""
    _, holey, _ = holey_sphere()
    caps, how = _inside.boundary_caps(holey.vertices, holey.faces)
    assert how.holes == 3 and how.open_edges == caps.shape[0] == 3 * 6
    lower, h, counts = np.array([-0.105, -0.1, -0.095]), 0.0125, (17, 17, 16)
    fast = _inside.inside_indices(holey.triangles, lower, h, counts, caps)
    ijk = np.stack(np.unravel_index(np.arange(np.prod(counts)), counts), 1)
    pts = lower + (ijk + np.array([*_inside._RAY_SHIFT, 0.0])) * h
    w = _inside.winding_numbers(holey.triangles, pts)
    assert np.array_equal(fast, np.flatnonzero(np.abs(w) > 0.5))
    assert np.abs(w[fast]).min() > 0.5 and 0 < fast.size < pts.shape[0]
    # a closed surface: 1 inside, 0 outside
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    assert np.allclose(_inside.winding_numbers(sphere.triangles, [[0, 0, 0], [0.02, 0.05, 0], [0.3, 0, 0]]),
                       [1, 1, 0], atol=1e-9)


def test_dx_too_large_empty_and_too_many():
    small = trimesh.creation.box((0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match=r"dx=0.5 is larger than the object \(extents \[0.1, 0.1, 0.1\]\)"):
        from_mesh(small, dx=0.5)
    # two specks far apart: the lattice between them catches neither
    scene = trimesh.Scene()
    for x in (-0.11, 0.11):
        m = trimesh.creation.box((0.004, 0.004, 0.004))
        m.apply_translation((x, 0, 0))
        scene.add_geometry(m)
    with pytest.raises(ValueError, match="no particle lies inside the mesh.*use a smaller dx"):
        from_mesh(scene, dx=0.05)
    big = trimesh.creation.box((1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match=r"extents \[1.0, 1.0, 1.0\], volume 1\) would make about 8,000,000,000 "
                                         r"particles.*max_particles=5,000,000.*shrink it: scale=0.001 for "
                                         r"millimetres, or fit=\(lower, upper\)"):
        from_mesh(big, dx=0.001)
    with pytest.raises(ValueError, match=r"would make about 1,000 particles.*max_particles=999"):
        from_mesh(small, dx=0.02, max_particles=999)
    with pytest.raises(ValueError, match="dx must be a finite number > 0"):
        from_mesh(small, dx=-1.0)
    with pytest.raises(TypeError, match="groups must be None, 'parts', 'colors'"):
        from_mesh(small, dx=0.02, groups=1.5)


def test_help_of_robot_from_mesh_is_the_full_documentation():
    import pydoc
    text = pydoc.render_doc(Robot.from_mesh, renderer=pydoc.plaintext)
    assert Robot.from_mesh is from_mesh
    for word in ("strict", "fit: ``(lower, upper)``", "kmeans:K", "OpenMeshWarning", "particles_per_cell: int = 2"):
        assert word in text.replace("'", "")
