"""Optimise the trajectory of a 2D gripper's two rigid fingers to pick up a soft ball.

The ball: a Neo-Hookean disc (radius 0.06, E 300, nu 0.3, density 1, 185
particles) resting on the floor of a 64^2 grid (dx = 1/64, dt = 5e-4, gravity
9.8 down). The fingers: two sticky boxes (half extents 0.012 x 0.05) either side
of it, each a ``LearnableTrajectory`` whose parameters are its velocity at every
step (the pose is their integral, so pose and velocity stay consistent). The
initial guess closes the fingers for the first third of the rollout and then
raises them; the loss is the squared distance of the ball's centre of mass to
the target height at the last step, plus a small penalty on the change of
velocity between steps (smooth motion). Adam, learning rate 0.05: the gradients
reach the finger velocities through the collider pass of every step.

Run: ``python examples/gripper2d.py --out out/gripper2d``; quick look:
``--iters 2 --steps 60``.
"""
import math
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import Run, frames_2d, parser, pick_steps  # noqa: E402

from torchmpm import colliders as C  # noqa: E402
from torchmpm.colliders.motion import ColliderGroup, LearnableTrajectory  # noqa: E402
from torchmpm.simulator import Grid, Simulator, Walls  # noqa: E402

DX, DT = 1 / 64, 5e-4
RADIUS, CENTER_X = 0.06, 0.5
LIFT = 0.08  # target: the ball's centre this much above where it starts


def ball():
    h = DX / 2
    n = int(2 * RADIUS / h) + 2
    ax = (torch.arange(n, dtype=torch.float64) - (n - 1) / 2) * h
    p = torch.stack(torch.meshgrid(ax, ax, indexing="ij"), -1).reshape(-1, 2)
    p = p[p.norm(dim=1) < RADIUS]
    return p + torch.tensor([CENTER_X, 3 * DX + RADIUS + 0.002], dtype=torch.float64)


def finger_trajectory(side: int, steps: int) -> LearnableTrajectory:
    """The finger on ``side`` (-1 left, +1 right): closing for a third of the steps, then lifting."""
    gap = RADIUS + 0.012 + 0.006
    finger = C.Box([0.012, 0.05], position=[CENTER_X + side * gap, 3 * DX + RADIUS + 0.002], friction=float("inf"))
    close = steps // 3
    u = torch.zeros(steps, 2, dtype=torch.float64)
    u[:close, 0] = -side * 0.012 / (close * DT)       # move inwards 0.012 (a slight squeeze)
    u[close:, 1] = 1.2 * LIFT / ((steps - close) * DT)  # then up, a little more than the target
    return LearnableTrajectory(finger, steps, DT, velocity=u, rotate=False, dtype=torch.float64)


def main() -> None:
    p = parser(__doc__, iters=40, steps=300, lr=0.05)
    args = p.parse_args()
    run = Run(args, "gripper2d")
    x0 = ball()
    fingers = ColliderGroup(finger_trajectory(-1, args.steps), finger_trajectory(+1, args.steps))
    sim = Simulator(x0, grid=Grid(DX, 64), walls=Walls(bound=3, friction=0.5), dt=DT, gravity=-9.8, E=300.0, nu=0.3,
                    density=1.0, colliders=fingers, dtype=torch.float64, device=run.device)
    run.print(f"gripper2d: {sim.n_particles} particles, {args.steps} steps, "
              f"{sum(q.numel() for q in fingers.parameters())} trajectory parameters")
    target = float(x0[:, 1].mean()) + LIFT
    opt = torch.optim.Adam(fingers.parameters(), lr=args.lr)

    def loss_of(state, smooth: bool = True):
        miss = (state.x[0, :, 1].mean() - target) ** 2 / LIFT ** 2
        if not smooth:
            return miss
        jerk = sum(((t.velocity[1:] - t.velocity[:-1]) ** 2).sum() for t in fingers.modules_)
        return miss + 1e-4 * jerk

    for it in run.iterations():
        opt.zero_grad()
        loss = loss_of(sim.rollout(None, args.steps).state)
        loss.backward()
        opt.step()
        run.log(it, loss)

    keep = set(pick_steps(args.steps, args.frames))
    xs, poses = [], []
    with torch.no_grad():
        res = sim.rollout(None, args.steps, callback=lambda t, s: (xs.append(s.x[0].clone()), poses.append(
            [c.with_pose(position=c.t.detach()) for c in fingers.at(t)])) if t in keep else None)
    final = float(loss_of(res.state, smooth=False))
    frames = frames_2d(torch.stack(xs), domain=((0.25, 0.75), (0.0, 0.5)), floor=3 * DX, resolution=(256, 256),
                       radius=1.4, colliders=lambda k: poses[k],
                       markers=[(0.3, target, 5, (0.85, 0.2, 0.2)), (0.7, target, 5, (0.85, 0.2, 0.2))])
    height = float(res.state.x[0, :, 1].mean())
    metrics = {"loss at iteration 0": run.losses[0] if run.losses else math.nan,
               "target height": target, "final height": height,
               "lifted": height - float(x0[:, 1].mean()),
               "s/iteration (wall)": run.seconds_per_iteration().get("wall_mean", math.nan)}
    run.finish(final, frames, metrics)


if __name__ == "__main__":
    main()
