"""Train a soft walker on sand together with the friction between its feet and the sand.

The scene is walker_sand.py's (the walker of walker2d.py on a Drucker-Prager
sand bed 0.04 deep, grid 64^2, dt 1e-3, 1,024 steps), with the walker and
the sand as two contact fields (``Robot.combine(walker, bed,
separate_fields=True)``; docs/physics.md, "Multi-field contact"): each has a
grid velocity field of its own, and they meet through a Coulomb contact at
the nodes they share, with the pair's friction coefficient c. The feet can
slip on the sand and lift off it instead of moving with it as one body.

c is learnable (``Simulator.make_parameter("field_friction")``, stored as its
logarithm, so it stays positive): the optimiser trains the open-loop
controller and c together (co-design of the gait and the foot's grip),
maximising the walker's mean x after the last step; the gradient with
respect to c goes through every step's field contact and its hand-derived
backward. The controller: plain SGD at learning rate 2.0 as in
walker_sand.py; log c: Adam at ``--friction-lr`` (default 0.05, about 5% of c
per iteration: dloss/dlog c is some 1e-3 of the controller's gradient, too
small a share for one SGD rate), from ``--friction`` (default 0.3).

Run: ``python examples/walker_sand_friction.py --out out/walker_sand_friction``;
quick look: ``--iters 2 --steps 50``.
"""
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import Run, parser  # noqa: E402

from torchmpm.controllers import SinusoidController  # noqa: E402

from walker_sand import build, finish  # noqa: E402


def main() -> None:
    p = parser(__doc__, iters=20, steps=1024, lr=2.0)
    p.add_argument("--friction", type=float, default=0.3, help="initial foot-sand friction coefficient (default 0.3)")
    p.add_argument("--friction-lr", type=float, default=0.05, help="Adam's learning rate for log c (default 0.05)")
    args = p.parse_args()
    run = Run(args, "walker_sand_friction")
    sim = build(run.device, field_friction=args.friction)
    walker = sim.field == 0
    raw_c = sim.make_parameter("field_friction")
    ctrl = SinusoidController(sim.n_actuators, dt=sim.dt, n_sin=4, omega=20.0, init_scale=0.01,
                              generator=torch.Generator().manual_seed(args.seed)).to(run.device)
    opt = torch.optim.SGD(ctrl.parameters(), lr=args.lr)
    opt_c = torch.optim.Adam([raw_c], lr=args.friction_lr)

    def loss_of(state):
        return -state.x[0, walker, 0].mean()

    for it in run.iterations():
        opt.zero_grad()
        opt_c.zero_grad()
        loss = loss_of(sim.rollout(None, args.steps, ctrl).state)
        loss.backward()
        run.print(f"iteration {it}: c = {float(sim.field_friction.detach()):.4f}, "
                  f"dloss/dlog c = {float(raw_c.grad):+.4g}")
        opt.step()
        opt_c.step()
        run.log(it, loss)

    finish(run, sim, ctrl, walker, args.steps, args.frames, loss_of,
           {"foot-sand friction c, initial -> learned": [args.friction, float(sim.field_friction.detach())]})


if __name__ == "__main__":
    main()
