"""The examples and the accuracy benchmark run end to end (tiny sizes) and write their outputs.

Every example is started as its own process (all at once, so the imports
overlap) with one iteration and a few steps; each test then checks that its
process exited 0, printed ``final loss: VALUE`` as its last line, and wrote its
video and loss curve into its output folder (``walker2d_min``, the ~30-line
walker, writes only its loss curve).
"""
import math
import os
import runpy
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXAMPLES = os.path.join(ROOT, "examples")
TINY = ["--iters", "1", "--steps", "20", "--frames", "4"]
RUNS = {
    "walker2d": TINY,
    "walker2d_closed_loop": TINY,
    "finger2d": TINY + ["--batch", "2"],
    "crawler3d": TINY,
    "arm_codesign": TINY,
    "system_id": TINY,
    "viscoelastic_id": TINY,
    "sand_friction_id": TINY,
    "mesh_robot": TINY + ["--video", "gif"],
    "walker2d_min": ["--iters", "1", "--steps", "20"],
    "gripper2d": TINY,
    "gripper_rigid_cube": TINY,
    "walker_pushes_box": TINY,
    "walker_terrain": TINY,
    "crawler_terrain": TINY,
    "walker_sand": ["--iters", "2", "--steps", "30", "--frames", "4"],
    "walker_sand_friction": ["--iters", "2", "--steps", "30", "--frames", "4"],
}
OUTPUTS = {"walker2d_min": ("loss_curve.png",)}


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Start every example (and the quick accuracy table) in parallel; name -> (out dir, Popen)."""
    base = tmp_path_factory.mktemp("examples")
    procs = {}
    for name, args in RUNS.items():
        out = base / name
        cmd = [sys.executable, os.path.join(EXAMPLES, name + ".py"), *args, "--out", str(out)]
        procs[name] = (out, subprocess.Popen(cmd, cwd=ROOT, env=_env(), stdout=subprocess.PIPE,
                                             stderr=subprocess.PIPE, text=True))
    cmd = [sys.executable, os.path.join(ROOT, "benchmarks", "accuracy.py"), "--quick"]
    procs["accuracy"] = (None, subprocess.Popen(cmd, cwd=ROOT, env=_env(), stdout=subprocess.PIPE,
                                                stderr=subprocess.PIPE, text=True))
    yield procs
    for _, p in procs.values():
        if p.poll() is None:
            p.kill()


def _finish(proc, timeout=600):  # every example starts at once: on 2 cores they share them
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, f"exit {proc.returncode}\n--- stdout\n{out[-3000:]}\n--- stderr\n{err[-3000:]}"
    return out


@pytest.mark.parametrize("name", sorted(RUNS))
def test_example_runs_and_writes_outputs(runs, name):
    out_dir, proc = runs[name]
    stdout = _finish(proc)
    last = stdout.strip().splitlines()[-1]
    assert last.startswith("final loss: "), last
    assert math.isfinite(float(last.split(":", 1)[1]))
    ext = "gif" if "gif" in RUNS[name] else "mp4"
    for f in OUTPUTS.get(name, (f"video.{ext}", "loss_curve.png", "still.png", "result.json")):
        path = out_dir / f
        assert path.is_file() and path.stat().st_size > 0, f"{name} did not write {f}"


def test_mesh_robot_imports_the_generated_quadruped(runs):
    out_dir, proc = runs["mesh_robot"]
    stdout = _finish(proc)
    assert (out_dir / "quadruped.glb").is_file()
    assert "leg_front_left" in stdout and "leg_back_right" in stdout


def test_accuracy_quick_table(runs):
    _, proc = runs["accuracy"]
    stdout = _finish(proc)
    rows = {line.split()[0]: line for line in stdout.splitlines() if line[:2] in ("A1", "A2", "C ")}
    assert {"A1", "A2", "C"} <= set(rows)
    # float64 gradients against the analytic values: exact to rounding
    f64 = [line for line in stdout.splitlines() if "float64  analytic" in line]
    assert f64 and all(float(v.rstrip("*")) < 1e-12 for line in f64 for v in line.split()[-2:])


@pytest.mark.parametrize("name", sorted(RUNS))
def test_example_help(name, capsys, monkeypatch):
    monkeypatch.setattr(sys, "argv", [name + ".py", "--help"])
    with pytest.raises(SystemExit) as exc:
        runpy.run_path(os.path.join(EXAMPLES, name + ".py"), run_name="__main__")
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for flag in ("--iters", "--steps", "--device", "--out"):
        assert flag in text
