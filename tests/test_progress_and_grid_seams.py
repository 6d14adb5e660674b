"""Two seams a user meets first: progress in a log (not a terminal), and a robot built for another grid."""
import io
import warnings

import pytest
import torch

import torchmpm
from torchmpm.progress import ProgressBar
from torchmpm.robot import beds, shapes


def test_asked_for_progress_prints_plain_lines_when_not_a_terminal():
    out = io.StringIO()  # not a TTY, as a log file, a pipe or a notebook
    with ProgressBar(40, "rollout", enabled=True, stream=out) as bar:
        for _ in range(40):
            bar.update()
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert len(lines) == 10 and lines[-1].startswith("rollout: 100%") and "40/40" in lines[-1]


def test_default_progress_stays_silent_off_a_terminal():
    out = io.StringIO()
    with ProgressBar(40, "rollout", stream=out) as bar:
        for _ in range(40):
            bar.update()
    assert out.getvalue() == ""


def test_rollout_progress_true_reaches_a_captured_stderr(capsys):
    pos = torch.rand(10, 2, dtype=torch.float64) * 0.2 + 0.4
    sim = torchmpm.Simulator(pos, grid=torchmpm.Grid(1 / 16, 16), dt=1e-4, E=100.0, nu=0.3, density=1.0,
                             dtype=torch.float64)
    sim.rollout(None, 20, progress=True)
    err = capsys.readouterr().err
    assert "rollout: 100%" in err and "20/20" in err


def test_a_bed_built_for_a_finer_grid_warns_with_the_fix():
    bed = beds.sand_bed([0.1, 0.1], [0.9, 0.2])  # the builders' default dx = 1/64
    with pytest.warns(UserWarning, match=r"about 4.0 particles per cell per axis .* Pass dx=0.03125 to the builders"):
        torchmpm.Simulator.from_robot(bed, grid=torchmpm.Grid(1 / 32, 32), dt=1e-4, dtype=torch.float64)
    matched = beds.sand_bed([0.1, 0.1], [0.9, 0.2], dx=1 / 32)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        torchmpm.Simulator.from_robot(matched + shapes.box([0.3, 0.25], [0.1, 0.1], dx=1 / 32),
                                      grid=torchmpm.Grid(1 / 32, 32), dt=1e-4, dtype=torch.float64)
