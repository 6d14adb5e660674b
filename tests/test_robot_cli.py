"""The ``python -m torchmpm.robot`` command line."""
import os
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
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
    assert img.shape == (512, 3 * 512, 3)
    # group colours differ from the white background and from each other
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 3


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
    assert iio.imread(tmp_path / "p.png").shape == (512, 512, 3)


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
