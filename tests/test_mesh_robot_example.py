"""examples/mesh_robot.py on inputs it has never seen: a one-part STL in millimetres and a voxelized .npz.

Each run trains one iteration of a few steps and must print what it chose (groups and their sizes,
the fit box, the mass) and both distances: the trained one and the zero-actuation one.
"""
import os
import re
import subprocess
import sys

import pytest
import trimesh

from torchmpm.robot.__main__ import main as robot_cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(ROOT, "examples", "mesh_robot.py")
TINY = ["--iters", "1", "--steps", "12", "--frames", "2", "--video", "gif"]


def _run(args, out):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""), OMP_NUM_THREADS="1")
    res = subprocess.run([sys.executable, SCRIPT, *args, *TINY, "--out", str(out)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, f"exit {res.returncode}\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    return res.stdout


def _distances(stdout):
    trained = re.search(r"^mean x travelled \(trained\): (\S+)$", stdout, re.M)
    passive = re.search(r"^mean x travelled \(zero actuation\): (\S+)$", stdout, re.M)
    assert trained and passive, stdout
    return float(trained.group(1)), float(passive.group(1))


@pytest.fixture(scope="module")
def capsule_stl(tmp_path_factory):
    """A capsule 84 mm long lying along x (the direction of travel), in millimetres, as STL."""
    path = tmp_path_factory.mktemp("mesh") / "capsule_mm.stl"
    capsule = trimesh.creation.capsule(height=60.0, radius=12.0)
    capsule.apply_transform(trimesh.transformations.rotation_matrix(1.5707963267948966, (0, 1, 0)))
    capsule.export(path)
    return path


def test_single_part_mm_stl_with_fit_and_legs(capsule_stl, tmp_path):
    fit = "0.1,0.1,0.4:0.4,0.4,0.6"
    stdout = _run(["--mesh", str(capsule_stl), "--fit", fit, "--groups", "legs:4"], tmp_path / "out")
    # the fit box and the mass are printed; the capsule fills the box's 0.3 in x
    head = stdout.splitlines()[0]
    assert "fit box (0.1, 0.1, 0.4) .. (0.4, 0.4, 0.6)" in head and "mass " in head, head
    assert re.search(r"\d+ particles", head)
    # four clusters, each said to become a leg or stay passive; the legs are the groups
    clusters = re.findall(r"^  cluster_(\d): (\d+) particles, mean height \S+ -> (leg_\d|passive)$", stdout, re.M)
    assert sorted(c[0] for c in clusters) == ["0", "1", "2", "3"], stdout
    legs = {c[2]: int(c[1]) for c in clusters if c[2] != "passive"}
    assert legs and len(legs) < 4
    groups = re.search(r"^actuator groups: (\{.*\}), (\d+) passive$", stdout, re.M)
    assert groups and eval(groups.group(1)) == legs  # noqa: S307 - our own printed dict
    assert int(groups.group(2)) == sum(int(c[1]) for c in clusters if c[2] == "passive")
    _distances(stdout)


def test_voxelized_npz(capsule_stl, tmp_path):
    npz = tmp_path / "capsule.npz"
    assert robot_cli(["voxelize", str(capsule_stl), "--dx", "0.02", "--scale", "0.001", "--lower", "0.2", "0.2",
                      "0.2", "--groups", "kmeans:3", "--out", str(npz)]) == 0
    stdout = _run(["--mesh", str(npz)], tmp_path / "out")
    assert "groups: saved" in stdout
    assert re.search(r"^actuator groups: \{'cluster_0': \d+, 'cluster_1': \d+, 'cluster_2': \d+\}, 0 passive$",
                     stdout, re.M), stdout
    assert "fit box (0.1, 0.1, 0.42) .. (0.4, 0.5, 0.58)" in stdout  # the default box of the 32^3 domain
    _distances(stdout)
    # and regrouped by legs:K
    stdout = _run(["--mesh", str(npz), "--groups", "legs:2"], tmp_path / "out2")
    assert re.search(r"^  cluster_1: \d+ particles, mean height \S+ -> (leg_0|passive)$", stdout, re.M), stdout
    _distances(stdout)


def test_a_mesh_robot_trains_on_a_sand_bed_from_the_command_line(capsule_stl, tmp_path):
    stdout = _run(["--mesh", str(capsule_stl), "--groups", "legs:4", "--bed", "sand:friction_angle=30"],
                  tmp_path / "out")
    bed = re.search(r"^bed: (\d+) particles of sand \(sand:friction_angle=30\), 0.05 deep$", stdout, re.M)
    assert bed and int(bed.group(1)) > 0, stdout
    robot = int(re.search(r"(\d+) particles, fit box", stdout).group(1))
    assert re.search(rf"^particles: {robot + int(bed.group(1))}$", stdout, re.M), stdout
    _distances(stdout)
