"""Train DiffTaichi's diffmpm3d quadruped (16 actuators) to crawl along +x.

The full scene (``--full``) is DiffTaichi's ``diffmpm3d.py``: grid 64^3,
dx = 1/64, dt = 2e-3, 512 steps; the crawler3d() robot (four legs of four
actuated blocks each and a passive three-block body, 30,495 particles at 3
particles per cell per axis); Neo-Hookean with mu = lambda = 10, particle
volume 1 and mass 1; actuation along z (fibre diag(0, 0, 1)) of strength 5;
gravity 10 downwards; walls 3 cells thick with friction coefficient 1.5
(DiffTaichi's floor; its side walls are sticky, which the robot never reaches);
4-sine open-loop controller with omega 40, W ~ 0.01 N(0, 1); loss = minus the
mean x of all particles after the last step; plain SGD, learning rate 30.
DiffTaichi reaches a loss of about -0.6 within 20 iterations at full size.

The default is a reduced scene for a CPU: the same robot and physics on a
32^3 grid (dx = 1/32) at 2 particles per cell per axis (about 1,000
particles), 512 steps and 30 iterations. Actuation convention: torchmpm's ``F S`` with
``S = strength * a * e_z e_z^T`` is DiffTaichi's ``F A F^T`` Kirchhoff term with
``A = diag(0, 0, 1) * act * 5`` (see walker2d.py). One difference: DiffTaichi's
3D script sets ``use_apic = False``; torchmpm always transfers APIC.

Run: ``python examples/crawler3d.py --out out/crawler3d``; full size:
``--full`` (slow on a CPU: about 30 times the work per step). Shortest run
that shows it crawl: ``--iters 10`` (measured: loss -0.250 -> -0.368, 0.118
travelled). ``--iters 1 --steps 20`` only checks that the script runs.
"""
import math
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import Run, final_rollout, frames_3d, parser, train_forward  # noqa: E402

from torchmpm.controllers import SinusoidController  # noqa: E402
from torchmpm.render import Camera  # noqa: E402
from torchmpm.robot import crawler3d  # noqa: E402
from torchmpm.simulator import Grid, Simulator, Walls  # noqa: E402


def main(name: str = "crawler3d", doc: str = __doc__, ground=None) -> None:
    """The training run. ``ground(dx) -> (colliders, lift)``: a terrain for the robot to cross and
    how far to raise the robot above the walls' floor so that it starts clear of it."""
    p = parser(doc, iters=30, steps=512, lr=30.0)
    p.add_argument("--full", action="store_true",
                   help="DiffTaichi's full size: grid 64^3, 3 particles per cell per axis, 512 steps")
    p.add_argument("--grid", type=int, default=None, help="grid nodes per axis (default 32, 64 with --full)")
    p.add_argument("--ppc", type=int, default=None, help="particles per cell per axis (default 2, 3 with --full)")
    p.add_argument("--checkpoint-every", type=int, default=None, help="gradient checkpointing segment length")
    args = p.parse_args()
    if args.full and "--steps" not in sys.argv:
        args.steps = 512
    n = args.grid or (64 if args.full else 32)
    ppc = args.ppc or (3 if args.full else 2)
    run = Run(args, name)
    dx = 1.0 / n
    colliders, lift = ground(dx) if ground is not None else (None, 0.0)
    # DiffTaichi puts the robot at y = 0.05, just above its floor (3 cells of 1/64); keep that gap on any grid.
    robot = crawler3d(dx=dx, particles_per_cell=ppc, offset=(0.1, 3.2 * dx + lift, 0.3))
    sim = Simulator.from_robot(robot, grid=Grid(dx, n), walls=Walls(bound=3, friction=1.5), dt=2e-3, gravity=-10.0,
                               material="neo_hookean", mu=10.0, lam=10.0, mass=1.0, volume=1.0, strength=5.0,
                               colliders=colliders, dtype=torch.float32, device=run.device)
    run.print(f"{name}: {sim.n_particles} particles, grid {n}^3, {args.steps} steps")
    ctrl = SinusoidController(sim.n_actuators, dt=sim.dt, n_sin=4, omega=40.0, init_scale=0.01,
                              generator=torch.Generator().manual_seed(args.seed)).to(run.device)
    opt = torch.optim.SGD(ctrl.parameters(), lr=args.lr)

    def loss_of(state):
        return -state.x[0, :, 0].mean()

    train_forward(run, sim, ctrl, opt, args.steps, loss_of, checkpoint_every=args.checkpoint_every)

    res, xs, acts = final_rollout(sim, ctrl, args.steps, min(args.frames, 80))
    final = float(loss_of(res.state))
    cam = Camera(eye=(0.45, 0.55, 1.45), target=(0.45, 0.08, 0.45), fov=32.0)
    frames = frames_3d(xs, groups=sim.group.cpu(), activations=acts, camera=cam,
                       radius=0.6 * dx / ppc, floor=3 * dx, colliders=colliders)
    metrics = {"particles": sim.n_particles, "grid": n,
               "loss at iteration 0": run.losses[0] if run.losses else math.nan,
               "mean x travelled": -final - float(sim.positions[:, 0].mean()),
               "s/iteration (wall)": run.seconds_per_iteration().get("wall_mean", math.nan)}
    run.finish(final, frames, metrics)


if __name__ == "__main__":
    main()
