"""The ``python -m torchmpm.robot`` command line."""
import os
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch
import trimesh

from torchmpm.robot import Robot
from torchmpm.robot.__main__ import main

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run([sys.executable, "-m", "torchmpm.robot", *map(str, args)], capture_output=True,
                          text=True, env=env, timeout=120)


def three_box_glb(path):
    scene = trimesh.Scene()
    for name, ext, centre in (("body", (0.3, 0.1, 0.1), (0, 0.1, 0)), ("leg_left", (0.04, 0.1, 0.04), (-0.1, 0, 0)),
                              ("leg_right", (0.04, 0.1, 0.04), (0.1, 0, 0))):
        m = trimesh.creation.box(ext)
        m.apply_translation(centre)
        scene.add_geometry(m, geom_name=name, node_name=name)
    scene.export(path)
    return path


def test_cli_voxelize_mesh_subprocess(tmp_path):
    glb = three_box_glb(tmp_path / "robot.glb")
    out, png = tmp_path / "robot.npz", tmp_path / "robot.png"
    res = run_cli("voxelize", glb, "--dx", "0.02", "--out", out, "--preview", png, "--lower", "0.2", "0.1", "0.3")
    assert res.returncode == 0, res.stderr
    r = Robot.load(out)
    counts = r.group_counts()
    assert sorted(counts) == ["body", "leg_left", "leg_right"]
    assert f"{r.n_particles} particles, dim 3" in res.stdout
    for name, c in counts.items():
        assert f"{name}: {c} particles" in res.stdout
    assert c == pytest.approx(0.04 * 0.1 * 0.04 / 0.01 ** 3, rel=0.03)
    assert r.bounding_box()[0].tolist() == pytest.approx([0.2, 0.1, 0.3], abs=0.01)
    img = iio.imread(png)
    assert img.shape[1:] == (3 * 512, 3) and img.shape[0] > 512  # three panels, a legend under them
    # group colours differ from the white background and from each other
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 3
    assert "warning" not in res.stderr  # placed in the unit box, three groups


def test_cli_voxelize_image_subprocess(tmp_path):
    img = np.full((60, 80, 3), 255, dtype=np.uint8)
    img[10:50, 10:30] = (255, 0, 0)
    img[10:50, 30:70] = (0, 0, 255)
    iio.imwrite(tmp_path / "robot.png", img)
    res = run_cli("voxelize", tmp_path / "robot.png", "--dx", "0.02", "--pixel-size", "0.005",
                  "--out", tmp_path / "r.npz", "--preview", tmp_path / "p.png")
    assert res.returncode == 0, res.stderr
    r = Robot.load(tmp_path / "r.npz")
    assert r.dim == 2 and r.group_counts() == {"color_0000ff": 400, "color_ff0000": 200}
    assert "600 particles, dim 2" in res.stdout and "color_ff0000: 200 particles" in res.stdout
    assert iio.imread(tmp_path / "p.png").shape[1:] == (512, 3)


def test_cli_errors_subprocess(tmp_path):
    res = run_cli("voxelize", tmp_path / "missing.stl", "--dx", "0.02")
    assert res.returncode == 1 and "error: mesh file not found" in res.stderr
    assert res.stdout == ""


def test_cli_in_process(tmp_path, capsys):
    stl = tmp_path / "box.stl"
    trimesh.creation.box((0.2, 0.1, 0.1)).export(stl)
    assert main(["voxelize", str(stl), "--dx", "0.02", "--groups", "kmeans:2", "--kind", "pneumatic",
                 "--out", str(tmp_path / "b.npz")]) == 0
    text = capsys.readouterr().out
    assert "2000 particles" in text and "cluster_0: 1000 particles (pneumatic" in text
    assert main(["info", str(tmp_path / "b.npz")]) == 0
    assert "2000 particles" in capsys.readouterr().out
    assert main(["design", "walker2d", "--preview", str(tmp_path / "w.png")]) == 0
    text = capsys.readouterr().out
    assert "2976 particles" in text and "leg_0: 288 particles" in text
    assert main(["voxelize", str(stl), "--dx", "0.0001"]) == 1
    assert "would make about 16,000,000," in capsys.readouterr().err
    assert main(["voxelize", str(stl), "--dx", "5"]) == 1
    assert "larger than the object" in capsys.readouterr().err
    (tmp_path / "x.abc").write_text("?")
    assert main(["voxelize", str(tmp_path / "x.abc"), "--dx", "0.02"]) == 1
    assert "unsupported mesh format" in capsys.readouterr().err


def test_cli_image_lower_places_the_object_not_the_image(tmp_path):
    """--lower puts the object's lower corner there (as for meshes): a white margin changes nothing."""
    tight = np.full((40, 60, 3), 255, dtype=np.uint8)
    tight[:, :20] = (255, 0, 0)
    tight[:, 20:] = (0, 0, 255)
    margin = np.full((100, 150, 3), 255, dtype=np.uint8)
    margin[30:70, 50:110] = tight
    robots = []
    for name, img in (("tight", tight), ("margin", margin)):
        iio.imwrite(tmp_path / f"{name}.png", img)
        assert main(["voxelize", str(tmp_path / f"{name}.png"), "--dx", "0.02", "--pixel-size", "0.005",
                     "--lower", "0.2", "0.1", "--out", str(tmp_path / f"{name}.npz")]) == 0
        robots.append(Robot.load(tmp_path / f"{name}.npz"))
    a, b = robots
    assert torch.equal(a.positions, b.positions) and torch.equal(a.group, b.group)
    lo, hi = a.bounding_box()
    h = 0.01  # the lattice spacing: particles sit half of it inside the object's edges
    assert lo.tolist() == pytest.approx([0.2 + h / 2, 0.1 + h / 2], abs=1e-9)
    assert hi.tolist() == pytest.approx([0.2 + 0.3 - h / 2, 0.1 + 0.2 - h / 2], abs=1e-9)


def test_cli_defaults_warn_outside_unit_box_and_no_groups(tmp_path, capsys):
    stl = tmp_path / "box.stl"
    trimesh.creation.box((0.2, 0.1, 0.1)).export(stl)  # centred on the origin: half of it below 0
    assert main(["voxelize", str(stl), "--dx", "0.02", "--out", str(tmp_path / "b.npz")]) == 0
    err = capsys.readouterr().err
    assert "warning: the robot's bounding box (-0.095, -0.045, -0.045) .. (0.095, 0.045, 0.045) is not inside " \
           "the unit box [0, 1]^3" in err and "--lower X Y Z or --fit X0 Y0 Z0 X1 Y1 Z1" in err
    assert "warning: the robot has no actuator groups: all 2000 particles are passive; --groups kmeans:K" in err
    assert main(["voxelize", str(stl), "--dx", "0.02", "--lower", "0.1", "0.1", "0.1", "--groups", "2"]) == 0
    assert "warning" not in capsys.readouterr().err


def test_cli_fit_fiber_strict_and_kmeans_words(tmp_path, capsys):
    stl = tmp_path / "mm.stl"
    trimesh.creation.box((200.0, 100.0, 100.0)).export(stl)  # a CAD file in millimetres
    assert main(["voxelize", str(stl), "--dx", "0.02"]) == 1
    err = capsys.readouterr().err
    assert "extents [200.0, 100.0, 100.0]" in err and "scale=0.001" in err and "fit=(lower, upper)" in err
    out = tmp_path / "fit.npz"
    assert main(["voxelize", str(stl), "--dx", "0.02", "--fit", "0.1", "0.1", "0.1", "0.5", "0.9", "0.9",
                 "--groups", "kmeans:2", "--fiber", "0", "0", "2", "--out", str(out)]) == 0
    r = Robot.load(out)
    lo, hi = r.bounding_box()
    # 0.4 wide (x limits the scale, 1/500), so 0.2 x 0.2 in y and z, from the box's lower corner
    assert lo.tolist() == pytest.approx([0.105] * 3) and hi.tolist() == pytest.approx([0.495, 0.295, 0.295])
    assert r.n_particles == 40 * 20 * 20 and [g.fiber for g in r.groups] == [(0.0, 0.0, 1.0)] * 2
    # the same robot from Python, with the same words
    py = Robot.from_mesh(str(stl), dx=0.02, fit=((0.1, 0.1, 0.1), (0.5, 0.9, 0.9)), groups="kmeans:2",
                         fiber=(0, 0, 2))
    assert torch.equal(py.positions, r.positions) and torch.equal(py.group, r.group)
    assert main(["voxelize", str(stl), "--dx", "0.02", "--fit", "0", "0", "1", "1"]) == 1
    assert "--fit takes 6 numbers for a 3D object" in capsys.readouterr().err
    c = trimesh.creation.cylinder(radius=0.1, height=0.3, sections=16)
    tube = tmp_path / "tube.stl"
    trimesh.Trimesh(c.vertices, c.faces[np.abs(c.face_normals[:, 2]) < 0.5]).export(tube)
    assert main(["voxelize", str(tube), "--dx", "0.02", "--strict"]) == 1
    assert "not watertight: 32 open edges around 2 holes" in capsys.readouterr().err
    assert main(["voxelize", str(tube), "--dx", "0.02", "--lower", "0.1", "0.1", "0.1", "--groups", "2"]) == 0
    err = capsys.readouterr().err
    assert err.startswith("warning: part") and "32 open edges around 2 holes" in err


def test_preview_palette_labels_and_solid_thin_plates():
    """The preview uses the renderer's colours, names its views, and draws a one-particle plate solid."""
    from torchmpm.viz import GROUP_COLORS, PASSIVE_COLOR
    from torchmpm.robot import preview_image

    h = 0.004
    g = np.stack(np.meshgrid(np.arange(150), np.arange(1), np.arange(60), indexing="ij"), -1).reshape(-1, 3)
    plate = Robot(0.1 + g * h, particle_volume=h ** 3, group=np.where(g[:, 0] < 75, 0, -1),
                  groups=[("a", (1, 0, 0))])
    img = preview_image(plate, 256)
    assert img.shape[1] == 3 * 256 and img.shape[0] > 256
    top = img[:256, 512:].astype(int)  # the top view (x-z) sees the plate face-on
    blue = np.all(np.abs(top - np.round(GROUP_COLORS[0] * 255)) <= 1, -1)
    grey = np.all(np.abs(top - np.round(PASSIVE_COLOR * 255)) <= 1, -1)
    rows, cols = np.nonzero(blue | grey)
    box = (blue | grey)[rows.min():rows.max() + 1, cols.min():cols.max() + 1]
    assert box.size > 3000 and box.all()  # solid: no gaps between the particles' squares
    assert blue[:, :cols.min() + box.shape[1] // 2 - 2].sum() > 0 and not grey[:, :cols.min() + 5].any()
    # titles and the legend are drawn (dark text pixels above the plots and under them)
    dark = img.max(-1) < 80
    assert dark[:20].any() and dark[256:].any()
