"""The valid particle box (torchmpm.domain): its numbers, the kernel's rule at the edges, one message."""
import math

import pytest
import torch

import torchmpm
import torchmpm.reference
from torchmpm.domain import check_inside_box, outside_box, particle_box
from torchmpm.robot import Robot
from torchmpm.simulator import Simulator
from torchmpm.simulator import Grid

STEPS = [torchmpm.reference.mpm_step] + ([torchmpm.mpm_step] if torchmpm.available() else [])


def test_box_numbers():
    # dx/2 <= x < (R - 1.5) dx; with walls max(b, 0.5) dx <= x < min(R - 1 - b, R - 1.5) dx.
    assert particle_box(1 / 128, 128, dim=2) == [(0.00390625, 0.98828125)] * 2
    assert particle_box(0.1, (10, 20)) == [(0.05, 0.1 * 8.5), (0.05, 0.1 * 18.5)]
    assert particle_box(0.1, (10, 20), bound=3) == [(0.30000000000000004, 0.6000000000000001), (0.30000000000000004, 1.6)]
    assert particle_box(0.5, 8, bound=0, dim=3) == [(0.25, 3.25)] * 3
    with pytest.raises(ValueError, match="needs dim"):
        particle_box(0.1, 10)


def _edges(dx: float, R: int, dtype: torch.dtype):
    lo, hi = torch.tensor(0.5 * dx, dtype=dtype), torch.tensor((R - 1.5) * dx, dtype=dtype)
    down = lambda t: torch.nextafter(t, torch.tensor(-math.inf, dtype=dtype))  # noqa: E731
    up = lambda t: torch.nextafter(t, torch.tensor(math.inf, dtype=dtype))  # noqa: E731
    return [down(lo), lo, up(lo), down(hi), hi, up(hi)]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("dx,R", [(1 / 16, 16), (0.1, 12), (1 / 3, 9)])
def test_rule_matches_the_step_at_the_edges(dtype, dx, R):
    """outside_box says out exactly when the step refuses the particle, one ulp either side of each edge."""
    for value in _edges(dx, R, dtype):
        x = torch.tensor([[[float(value), 0.5 * R * dx]]], dtype=dtype)
        predicted = bool(outside_box(x, dx, R)[0, 0])
        for step in STEPS:
            args = (x, torch.zeros_like(x), torch.zeros(1, 1, 2, 2, dtype=dtype), torch.eye(2, dtype=dtype)[None, None])
            try:
                step(*args, mass=1.0, volume=1.0, mu=1.0, lam=1.0, dx=dx, dt=1e-4, grid_res=R, gravity=(0.0, 0.0))
                refused = False
            except ValueError as exc:
                assert "outside the grid" in str(exc)
                refused = True
            assert refused == predicted, (step, float(value), dtype)
    lo, hi = particle_box(dx, R, dim=1)[0]
    assert not bool(outside_box(torch.tensor([[lo]], dtype=torch.float64), dx, R)[0])
    assert bool(outside_box(torch.tensor([[hi]], dtype=torch.float64), dx, R)[0])


def test_message_gives_the_box_per_axis():
    x = torch.tensor([[0.5, 0.5], [0.001, 0.5], [0.99, 0.2]])
    with pytest.raises(ValueError) as info:
        check_inside_box(x, 1 / 128, 128)
    msg = str(info.value)
    assert msg.startswith("2 of 3 particles lie outside the simulation domain (first: particle 1 at [0.001, 0.5], "
                          "out on axis 0)")
    assert "x must lie in [0.00390625, 0.988281) on every axis" in msg
    assert "covers" not in msg
    with pytest.raises(ValueError, match=r"particle 0 of batch 1 .*\[0.00390625, 0.988281\) on axis 0, "
                                         r"\[0.00390625, 0.488281\) on axis 1"):
        check_inside_box(torch.stack((x[:1] * 0.5, x[:1])), 1 / 128, (128, 64))
    with pytest.raises(ValueError, match=r"bound=3, x must lie in \[0.0234375, 0.96875\) .*inside the walls"):
        check_inside_box(x[:1] * 0.01, 1 / 128, 128, bound=3)
    with pytest.raises(ValueError, match="non-finite|outside"):
        check_inside_box(torch.tensor([[math.nan, 0.5]]), 1 / 128, 128)
    with pytest.raises(ValueError, match="dx must be a finite number > 0"):
        check_inside_box(x, 0.0, 128)
    with pytest.raises(ValueError, match="bound must be an int >= 0"):
        check_inside_box(x, 1 / 128, 128, bound=-1)
    check_inside_box(x[:1], 1 / 128, 128)  # inside: no error


def test_robot_and_simulator_state_the_same_rule():
    """The same particles are refused by Robot.check_inside(bound=None) and Simulator.from_robot, with the same box."""
    dx = 1 / 16
    ij = torch.stack(torch.meshgrid(torch.arange(4), torch.arange(4), indexing="ij"), -1).reshape(-1, 2)
    robot = Robot(0.85 + (ij.double() + 0.5) * dx / 2, particle_volume=(dx / 2) ** 2, E=10.0)
    box = "x must lie in [0.03125, 0.90625) on every axis"
    with pytest.raises(ValueError, match=r"12 of 16 particles .*" + box.replace("[", r"\[").replace(")", r"\)")):
        robot.check_inside(dx, 16, bound=None)
    with pytest.raises(ValueError, match=r"12 of 16 particles .*" + box.replace("[", r"\[").replace(")", r"\)")):
        Simulator.from_robot(robot, grid=Grid(dx, 16), dt=1e-3, step_fn=torchmpm.reference.mpm_step)
    # the walls shrink the box for a robot's starting position only
    with pytest.raises(ValueError, match=r"16 of 16 particles .*bound=3, x must lie in \[0.1875, 0.75\)"):
        robot.check_inside(dx, 16)
    inside = robot.translate((-0.4, -0.4))
    inside.check_inside(dx, 16)
    Simulator.from_robot(inside, grid=Grid(dx, 16), dt=1e-3, step_fn=torchmpm.reference.mpm_step)
