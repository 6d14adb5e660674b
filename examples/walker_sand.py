"""Train a soft walker to walk right on a bed of sand (SoftZoo's locomotion on sand).

One step mixes two models (docs/physics.md): the walker of walker2d.py
(``torchmpm.robot.walker2d``, fixed corotated, four actuated legs) stands on a
Drucker-Prager sand bed (``torchmpm.robot.sand_bed``, friction angle 30
degrees) 0.04 deep over the whole floor; ``Robot.combine`` makes them one
scene, ``Simulator.from_robot`` one simulator with a material id per particle.
The legs push on the sand, which yields and flows: the gradient of the loss
goes through every return map onto the Drucker-Prager cone.

Scene: grid 64^2, dx = 1/64, dt = 1e-3, gravity 3.8 down, sticky walls 3
cells thick, every particle mu = lambda = 10, mass and volume 1 (DiffTaichi's
walker units, walker2d.py), actuation strength 4; the open-loop controller,
loss (minus the walker's mean x after the last step, the sand not counted)
and plain SGD are walker2d.py's, with learning rate 2.0 (at walker2d.py's 0.1
the loss moved from -0.2508 to -0.2531 in 40 iterations: the sand damps the
gradient of the gait).

Run: ``python examples/walker_sand.py --out out/walker_sand``; quick look:
``--iters 2 --steps 50``.
"""
import math
import os
import sys
from typing import Dict, Optional

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import Run, final_rollout, frames_2d, parser, train_forward  # noqa: E402

from torchmpm.controllers import SinusoidController  # noqa: E402
from torchmpm.materials import MATERIAL_IDS  # noqa: E402
from torchmpm.robot import Robot, sand_bed, walker2d  # noqa: E402
from torchmpm.simulator import Grid, Simulator, Walls  # noqa: E402

RES, BOUND = 64, 3
DX = 1.0 / RES
BED_DEPTH, FRICTION_ANGLE = 0.04, 30.0


def build(device, dtype=torch.float32, field_friction: Optional[float] = None) -> Simulator:
    """The walker on the sand bed (the scene above); the walker's particles come first.

    ``field_friction``: None, one body (the walker and the sand share the grid's velocity field);
    a number, the walker (field 0) and the sand (field 1) as two contact fields with that pair
    friction (walker_sand_friction.py).
    """
    floor = BOUND * DX
    bed = sand_bed((floor, floor), (1.0 - floor, floor + BED_DEPTH), friction_angle=FRICTION_ANGLE, dx=DX)
    walker = walker2d(dx=DX, offset=(0.1, floor + BED_DEPTH + 0.5 * DX))
    scene = Robot.combine(walker, bed, separate_fields=field_friction is not None)
    fields = {} if field_friction is None else {"field_friction": field_friction}
    return Simulator.from_robot(scene, grid=Grid(DX, RES), walls=Walls(bound=BOUND, friction=float("inf")), dt=1e-3,
                                gravity=-3.8, mu=10.0, lam=10.0, mass=1.0, volume=1.0, strength=4.0,
                                dtype=dtype, device=device, **fields)


def finish(run: Run, sim: Simulator, ctrl, walker: torch.Tensor, steps: int, frames: int, loss_of,
           extra: Optional[Dict[str, object]] = None) -> None:
    """The trained controller's rollout, its video and the metrics (``extra`` before the distance)."""
    res, xs, acts = final_rollout(sim, ctrl, steps, frames)
    final = float(loss_of(res.state))
    pictures = frames_2d(xs, groups=sim.group.cpu(), activations=acts, materials=sim.material_id.cpu(),
                         domain=((0.0, 1.0), (0.0, 0.36)), floor=BOUND * DX, resolution=(230, 640), radius=2.0)
    start = float(sim.positions[walker, 0].mean())
    spi = run.seconds_per_iteration()
    metrics = {"particles (walker, sand)": [int(walker.sum()), int((~walker).sum())],
               "loss at iteration 0": run.losses[0] if run.losses else math.nan,
               "loss at the last iteration": run.losses[-1] if run.losses else math.nan,
               **(extra or {}),
               "walker mean x travelled": -final - start,
               "s/iteration (wall)": spi.get("wall_mean", math.nan)}
    run.finish(final, pictures, metrics)


def main() -> None:
    p = parser(__doc__, iters=20, steps=1024, lr=2.0)
    args = p.parse_args()
    run = Run(args, "walker_sand")
    sim = build(run.device)
    walker = sim.material_id != MATERIAL_IDS["sand"]
    ctrl = SinusoidController(sim.n_actuators, dt=sim.dt, n_sin=4, omega=20.0, init_scale=0.01,
                              generator=torch.Generator().manual_seed(args.seed)).to(run.device)
    opt = torch.optim.SGD(ctrl.parameters(), lr=args.lr)

    def loss_of(state):
        return -state.x[0, walker, 0].mean()

    train_forward(run, sim, ctrl, opt, args.steps, loss_of)
    finish(run, sim, ctrl, walker, args.steps, args.frames, loss_of)


if __name__ == "__main__":
    main()
