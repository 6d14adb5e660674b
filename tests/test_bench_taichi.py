"""benchmarks/bench_taichi.py --table --quick runs end to end: both sides agree (the script exits non-zero when a
check fails) and it prints the table against Taichi and the material costs. Needs taichi (skipped without it);
the first run compiles Taichi's kernels for a few minutes, later runs take about a minute (its offline cache)."""
import os
import subprocess
import sys

import pytest

pytest.importorskip("taichi")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_bench_taichi_table_quick():
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, os.path.join(ROOT, "benchmarks", "bench_taichi.py"), "--table", "--quick"]
    run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=1800)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-4000:]
    for row in ("| Taichi's own mpm128 scene", "| the same, forward + backward", "| Drucker-Prager sand, 32,768",
                "| cube3d-8k neo-Hookean, forward / backward", "| mpm128, DiffTaichi restructure |",
                "| fixed_corotated |", "| mixed (ids 0-6 interleaved) |"):
        assert row in run.stdout, run.stdout
