"""Teach DiffTaichi's 2D walker to push a free rigid box along the floor.

The walker of ``walker2d.py`` (fixed corotated, mu = lam = 10, 2,976 particles of mass
1, sticky walls, gravity 3.8 down, dt 1e-3, dx 1/128, the 4-sine open-loop controller,
actuation strength 4) with a free rigid box (``torchmpm.bodies``; half extent 0.03,
mass 1,500, friction 0.5 against the grid and 0.2 against the floor) standing just in
front of it. The box moves only by the impulses the grid gives it and its contact
with the floor. The loss is minus the box's x plus the walker's mean x at the last
step (the walker's term gives a gradient before the two touch); plain SGD, learning
rate 0.1. The gradients reach the controller through the box's Newton-Euler
integration, its impulses from the grid and every step of the walker.

Run: ``python examples/walker_pushes_box.py --out out/walker_pushes_box``; quick look:
``--iters 1 --steps 20``.
"""
import math
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import Run, frames_2d, parser, pick_steps  # noqa: E402

from torchmpm.bodies import RigidBodies, RigidBody, coupled_rollout  # noqa: E402
from torchmpm.colliders import Box  # noqa: E402
from torchmpm.controllers import SinusoidController  # noqa: E402
from torchmpm.robot import walker2d  # noqa: E402
from torchmpm.simulator import Grid, Simulator, Walls  # noqa: E402
from torchmpm.step import prepare_step  # noqa: E402

DX = 1 / 128
FLOOR = 3 * DX
HALF = 0.03


def main() -> None:
    p = parser(__doc__, iters=20, steps=1024, lr=0.1)
    args = p.parse_args()
    run = Run(args, "walker_pushes_box")
    sim = Simulator.from_robot(walker2d(dx=DX), grid=Grid(DX, 128), walls=Walls(bound=3, friction=float("inf")),
                               dt=1e-3, gravity=-3.8, material="fixed_corotated", mu=10.0, lam=10.0, mass=1.0,
                               volume=1.0, strength=4.0, dtype=torch.float64, device=run.device)
    ctrl = SinusoidController(sim.n_actuators, dt=sim.dt, n_sin=4, omega=20.0, init_scale=0.01).to(torch.float64)
    state0 = sim.initial_state()
    front = float(state0.x[0, :, 0].max())
    box = Box([HALF, HALF], position=[front + HALF + 2 * DX, FLOOR + HALF], friction=0.5)
    bodies = RigidBodies([RigidBody(box, mass=1500.0, contact_friction=0.2)])
    step = prepare_step(*state0[:4], **sim.step_kwargs(), **sim.scene_kwargs())
    x_start = front + HALF + 2 * DX
    run.print(f"walker_pushes_box: {sim.n_particles} walker particles, a free box of mass 1500, {args.steps} steps")
    opt = torch.optim.SGD(ctrl.parameters(), lr=args.lr)

    def rollout(steps, record=None):
        table = ctrl.activation_table(0, steps, 1)
        stress = lambda t: sim.actuation_stress(table[t])  # noqa: E731
        if record is None:
            return coupled_rollout(step, tuple(state0[:4]), bodies, bodies.initial_state(), steps, actuation=stress)
        s, bs = tuple(state0[:4]), bodies.initial_state()
        for t in range(steps):
            s, bs = coupled_rollout(step, s, bodies, bs, 1, actuation=lambda _, t=t: stress(t))
            record(t, s, bs)
        return s, bs

    for it in run.iterations():
        opt.zero_grad()
        s, bs = rollout(args.steps)
        loss = -(bs.t[0, 0, 0] + s[0][0, :, 0].mean())
        loss.backward()
        opt.step()
        run.log(it, loss, pushed=float(bs.t[0, 0, 0].detach()) - x_start)

    keep = set(pick_steps(args.steps, args.frames))
    xs, poses = [], []

    def record(t, s, bs):
        if t in keep:
            xs.append(s[0][0].detach().clone())
            poses.append([box.with_pose(position=bs.t[0, 0].detach(), rotation=bs.Q[0, 0].detach())])

    with torch.no_grad():
        s, bs = rollout(args.steps, record)
    final = float(-(bs.t[0, 0, 0] + s[0][0, :, 0].mean()))
    frames = frames_2d(torch.stack(xs), domain=((0.0, 1.0), (0.0, 0.5)), floor=FLOOR, resolution=(512, 256),
                       radius=1.2, colliders=lambda k: poses[k])
    metrics = {"loss at iteration 0": run.losses[0] if run.losses else math.nan,
               "box pushed": float(bs.t[0, 0, 0]) - x_start,
               "walker travelled": float(s[0][0, :, 0].mean() - state0.x[0, :, 0].mean()),
               "s/iteration (wall)": run.seconds_per_iteration().get("wall_mean", math.nan)}
    run.finish(final, frames, metrics)


if __name__ == "__main__":
    main()
