"""DiffTaichi's diffmpm walker, trained with torchmpm's Simulator in ~30 lines.

Fixed corotated, mu = lam = 10, p_mass = p_vol = 1, sticky walls, gravity 3.8
down, dt 1e-3, dx 1/128, 1024 steps, 4-sine open-loop controller (omega 20),
actuation strength 4, loss = -mean x at the last step, plain SGD lr 0.1.
Writes the loss curve into ``--out``; prints the loss of every iteration, then
``final loss: VALUE`` (the trained controller's rollout) last, like every example.
Shortest run that shows it walk: ``--iters 20`` (measured: loss -0.251 -> -0.385);
``--iters 2 --steps 50`` only checks that it runs.
"""
import argparse
import os

import torch

from torchmpm.controllers import SinusoidController
from torchmpm.render import plot_loss_curve
from torchmpm.robot import walker2d
from torchmpm.simulator import Grid, Simulator, Walls

p = argparse.ArgumentParser(description="DiffTaichi's diffmpm walker in ~30 lines (walker2d.py is the full demo).")
p.add_argument("--iters", type=int, default=30, help="optimisation iterations (default 30)")
p.add_argument("--steps", type=int, default=1024, help="simulation steps per rollout (default 1024)")
p.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda (default cpu)")
p.add_argument("--out", default="out/walker2d_min", help="output folder for loss_curve.png (default out/walker2d_min)")
p.add_argument("--reference", action="store_true", help="use torchmpm.reference.mpm_step")
args = p.parse_args()
torch.manual_seed(0)

step_fn = None
if args.reference:
    from torchmpm.reference import mpm_step as step_fn
sim = Simulator.from_robot(walker2d(dx=1 / 128), grid=Grid(1 / 128, 128), walls=Walls(bound=3, friction=float("inf")),
                           dt=1e-3, gravity=-3.8, material="fixed_corotated", mu=10.0, lam=10.0, mass=1.0,
                           volume=1.0, strength=4.0, step_fn=step_fn, dtype=torch.float32, device=args.device)
ctrl = SinusoidController(sim.n_actuators, dt=sim.dt, n_sin=4, omega=20.0, init_scale=0.01).to(args.device)
opt = torch.optim.SGD(ctrl.parameters(), lr=0.1)


def loss_of(state):  # minus the mean x of all particles after the last step
    return -state.x[0, :, 0].mean()


losses = []
for it in range(args.iters):
    opt.zero_grad()
    loss = loss_of(sim.rollout(None, args.steps, ctrl).state)
    loss.backward()
    opt.step()
    losses.append(loss.item())
    print(f"iter {it:3d}  loss {losses[-1]:.5f}")
with torch.no_grad():
    final = loss_of(sim.rollout(None, args.steps, ctrl).state).item()
os.makedirs(args.out, exist_ok=True)
plot_loss_curve(losses + [final], os.path.join(args.out, "loss_curve.png"))
print(f"final loss: {final:.6g}")
