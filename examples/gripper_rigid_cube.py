"""Optimise the trajectory of a 2D soft gripper to lift a free rigid cube.

The cube: a free rigid body (``torchmpm.bodies``), a box of half extent 0.035 and
density 1.5 resting on the floor of a 64^2 grid (dx = 1/64, dt = 2e-4, gravity 9.8
down). The gripper: two soft fingers (Neo-Hookean, E 1000, nu 0.3, density 1, Kelvin-Voigt viscosity 0.02), each
held at its top by a sticky box whose velocity at every step is learnable
(``LearnableTrajectory``). The fingers touch the cube through the grid (the cube's
friction against the grid 1.0); the cube is moved only by the impulses the grid
gives it and by its contact with the floor. The initial guess squeezes for the
first third of the rollout, then raises the fingers; the loss is the squared
distance of the cube's centre to the target height at the last step, plus a small
penalty on the change of velocity between steps. Adam, learning rate 0.05; the
gradients reach the finger velocities through the cube's Newton-Euler
integration, its impulses from the grid, the particles and the collider pass of
every step.

Run: ``python examples/gripper_rigid_cube.py --out out/gripper_rigid_cube``; quick look:
``--iters 2 --steps 100``.
"""
import math
import os
import sys
import warnings

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import Run, frames_2d, parser, pick_steps  # noqa: E402

from torchmpm import colliders as C  # noqa: E402
from torchmpm.bodies import RigidBodies, RigidBody, coupled_step  # noqa: E402
from torchmpm.colliders.motion import ColliderGroup, LearnableTrajectory  # noqa: E402
from torchmpm.physics import lame_parameters  # noqa: E402
from torchmpm.step import prepare_step  # noqa: E402

DX, DT = 1 / 64, 2e-4
FLOOR = 3 * DX
HALF, CENTER_X = 0.035, 0.5
LIFT = 0.06  # target: the cube's centre this much above where it starts
FINGER_W, FINGER_H, HOLD = 0.032, 0.11, 0.03  # finger width, height, the top part the holder grips


def finger_particles(side: int) -> torch.Tensor:
    h = DX / 2
    x0 = CENTER_X + side * (HALF + 0.004 + FINGER_W / 2)
    xs = torch.arange(x0 - FINGER_W / 2 + h / 2, x0 + FINGER_W / 2, h, dtype=torch.float64)
    ys = torch.arange(FLOOR + 0.01 + h / 2, FLOOR + 0.01 + FINGER_H, h, dtype=torch.float64)
    return torch.stack(torch.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)


def holder(side: int, steps: int) -> LearnableTrajectory:
    """The sticky box holding the top of the finger on ``side``: squeezing for a third of the steps, then lifting."""
    x0 = CENTER_X + side * (HALF + 0.004 + FINGER_W / 2)
    y0 = FLOOR + 0.01 + FINGER_H - HOLD / 2
    box = C.Box([FINGER_W / 2 + DX, HOLD / 2], position=[x0, y0], friction=float("inf"))
    close = steps // 3
    u = torch.zeros(steps, 2, dtype=torch.float64)
    u[:close, 0] = -side * 0.012 / (close * DT)
    u[close:, 1] = 1.3 * LIFT / ((steps - close) * DT)
    return LearnableTrajectory(box, steps, DT, velocity=u, rotate=False, dtype=torch.float64)


def main() -> None:
    p = parser(__doc__, iters=10, steps=400, lr=0.05)
    args = p.parse_args()
    run = Run(args, "gripper_rigid_cube")
    x0 = torch.cat((finger_particles(-1), finger_particles(+1))).unsqueeze(0)
    N = x0.shape[1]
    h = DX / 2
    mu, lam = lame_parameters(1000.0, 0.3)
    kw = dict(mass=torch.full((N,), h * h, dtype=torch.float64), volume=torch.full((N,), h * h, dtype=torch.float64),
              mu=torch.full((N,), mu, dtype=torch.float64), lam=torch.full((N,), lam, dtype=torch.float64), dx=DX,
              dt=DT, grid_res=64, gravity=(0.0, -9.8), bound=3, friction=0.5, viscosity=0.02)
    v0 = torch.zeros_like(x0)
    Cm = torch.zeros(1, N, 2, 2, dtype=torch.float64)
    F0 = torch.eye(2, dtype=torch.float64).expand(1, N, 2, 2).clone()
    step = prepare_step(x0, v0, Cm, F0, **kw)
    cube = C.Box([HALF, HALF], position=[CENTER_X, FLOOR + HALF], friction=1.0)
    bodies = RigidBodies([RigidBody(cube, density=1.5, contact_friction=0.5)], warn_light=False)
    holders = ColliderGroup(holder(-1, args.steps), holder(+1, args.steps))
    run.print(f"gripper_rigid_cube: {N} finger particles, a free cube of mass {float(bodies.bodies[0].mass):.4g}, "
              f"{args.steps} steps, {sum(q.numel() for q in holders.parameters())} trajectory parameters")
    y_start = FLOOR + HALF
    target = y_start + LIFT
    opt = torch.optim.Adam(holders.parameters(), lr=args.lr)

    def rollout(record=None):
        holders.prepare(0, args.steps)
        s, bs = (x0, v0, Cm, F0), bodies.initial_state()
        for t in range(args.steps):
            s, bs = coupled_step(step, *s, bodies, bs, colliders=holders.at(t))
            if record is not None:
                record(t, s, bs)
        return s, bs

    def loss_of(bs, smooth: bool = True):
        miss = (bs.t[0, 0, 1] - target) ** 2 / LIFT ** 2
        if not smooth:
            return miss
        jerk = sum(((t.velocity[1:] - t.velocity[:-1]) ** 2).sum() for t in holders.modules_)
        return miss + 1e-4 * jerk

    for it in run.iterations():
        opt.zero_grad()
        _, bs = rollout()
        loss = loss_of(bs)
        loss.backward()
        opt.step()
        run.log(it, loss, height=float(bs.t[0, 0, 1].detach()))

    keep = set(pick_steps(args.steps, args.frames))
    xs, poses = [], []

    def record(t, s, bs):
        if t in keep:
            xs.append(s[0][0].detach().clone())
            cube_now = cube.with_pose(position=bs.t[0, 0].detach(), rotation=bs.Q[0, 0].detach())
            poses.append([c.with_pose(position=c.t.detach()) for c in holders.at(t)] + [cube_now])

    with torch.no_grad():
        _, bs = rollout(record)
    final = float(loss_of(bs, smooth=False))
    frames = frames_2d(torch.stack(xs), domain=((0.3, 0.7), (0.0, 0.4)), floor=FLOOR, resolution=(256, 256),
                       radius=1.4, colliders=lambda k: poses[k],
                       markers=[(0.35, target, 5, (0.85, 0.2, 0.2)), (0.65, target, 5, (0.85, 0.2, 0.2))])
    height = float(bs.t[0, 0, 1])
    metrics = {"loss at iteration 0": run.losses[0] if run.losses else math.nan, "target height": target,
               "final height": height, "lifted": height - y_start,
               "s/iteration (wall)": run.seconds_per_iteration().get("wall_mean", math.nan)}
    run.finish(final, frames, metrics)


if __name__ == "__main__":
    with warnings.catch_warnings():
        main()
