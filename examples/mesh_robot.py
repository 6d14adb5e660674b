"""Import a multi-part mesh as a 3D soft robot (its leg parts as actuators) and teach it to move forward.

``examples/assets/make_quadruped.py`` writes a GLB of five named boxes: a body
and four legs ``leg_front_left`` ... ``leg_back_right`` (by default into the
output folder; ``--mesh`` takes any mesh file instead). ``Robot.from_mesh``
fills it with lattice particles and, with ``groups=re.compile("^leg_")``,
turns every part whose name starts with ``leg_`` into an actuator group with a
vertical fibre (``fiber=(0, 1, 0)``); the body stays passive.

Scene: grid 32^3 (dx 1/32), 2 particles per cell per axis (about 1,600
particles), dt 2e-3, 256 steps; Neo-Hookean with E = 100, nu = 0.25 (mu =
lambda = 40: four times DiffTaichi's walkers, so the long body does not sag
onto the floor) and density 1; gravity 10; walls with friction 1.5; actuation
strength 20. An open-loop 4-sine controller (omega 20)
is trained with Adam to maximise the mean x of the particles after the last
step.

Run: ``python examples/mesh_robot.py --out out/mesh_robot``. Shortest run that
shows it crawl: ``--iters 10`` (measured: loss -0.250 -> -0.346, 0.096
travelled). ``--iters 1 --steps 20`` only checks that the script runs.
"""
import math
import os
import re
import sys

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "assets"))
from _common import Run, final_rollout, frames_3d, parser, train_forward  # noqa: E402
import make_quadruped  # noqa: E402

from torchmpm.controllers import SinusoidController  # noqa: E402
from torchmpm.viz import Camera  # noqa: E402
from torchmpm.robot import Robot  # noqa: E402
from torchmpm.simulator import Grid, Simulator, Walls  # noqa: E402


def main() -> None:
    p = parser(__doc__, iters=30, steps=256, lr=0.1)
    p.add_argument("--mesh", default=None, help="mesh file to import (default: write the quadruped GLB into --out)")
    p.add_argument("--grid", type=int, default=32, help="grid nodes per axis (default 32)")
    args = p.parse_args()
    run = Run(args, "mesh_robot")
    mesh = args.mesh or make_quadruped.write(os.path.join(run.out, "quadruped.glb"))
    dx = 1.0 / args.grid
    robot = Robot.from_mesh(mesh, dx, groups=re.compile(r"^leg_"), fiber=(0.0, 1.0, 0.0), E=100.0, nu=0.25,
                            density=1.0, lower=(0.1, 3.2 * dx, 0.5 - 0.08))
    run.print(f"{mesh}: {robot.n_particles} particles, groups {robot.group_counts()}")
    sim = Simulator.from_robot(robot, grid=Grid(dx, args.grid), walls=Walls(bound=3, friction=1.5), dt=2e-3,
                               gravity=-10.0, strength=20.0, dtype=torch.float32, device=run.device)
    ctrl = SinusoidController(sim.n_actuators, dt=sim.dt, n_sin=4, omega=20.0, init_scale=0.01,
                              generator=torch.Generator().manual_seed(args.seed)).to(run.device)
    opt = torch.optim.Adam(ctrl.parameters(), lr=args.lr)

    def loss_of(state):
        return -state.x[0, :, 0].mean()

    train_forward(run, sim, ctrl, opt, args.steps, loss_of)

    res, xs, acts = final_rollout(sim, ctrl, args.steps, min(args.frames, 80))
    final = float(loss_of(res.state))
    cam = Camera(eye=(0.45, 0.6, 1.5), target=(0.45, 0.12, 0.5), fov=32.0)
    frames = frames_3d(xs, groups=sim.group.cpu(), activations=acts, camera=cam,
                       radius=0.6 * dx / 2, floor=3 * dx)
    metrics = {"particles": sim.n_particles, "actuator groups": [g.name for g in robot.groups],
               "loss at iteration 0": run.losses[0] if run.losses else math.nan,
               "mean x travelled": -final - float(sim.positions[:, 0].mean()),
               "s/iteration (wall)": run.seconds_per_iteration().get("wall_mean", math.nan)}
    run.finish(final, frames, metrics)


if __name__ == "__main__":
    main()
