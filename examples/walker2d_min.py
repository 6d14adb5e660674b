"""DiffTaichi's diffmpm walker, trained with torchmpm's Simulator in ~30 lines.

Fixed corotated, mu = lam = 10, p_mass = p_vol = 1, sticky walls, gravity 3.8
down, dt 1e-3, dx 1/128, 1024 steps, 4-sine open-loop controller (omega 20),
actuation strength 4, loss = -mean x at the last step, plain SGD lr 0.1.
Run tiny: ``python examples/walker2d_min.py --iters 2 --steps 50``.
"""
import argparse

import torch

from torchmpm.controllers import SinusoidController
from torchmpm.robot import walker2d
from torchmpm.simulator import Simulator

p = argparse.ArgumentParser()
p.add_argument("--iters", type=int, default=30)
p.add_argument("--steps", type=int, default=1024)
p.add_argument("--reference", action="store_true", help="use torchmpm.reference.mpm_step")
args = p.parse_args()
torch.manual_seed(0)

step_fn = None
if args.reference:
    from torchmpm.reference import mpm_step as step_fn
sim = Simulator.from_robot(walker2d(dx=1 / 128), dx=1 / 128, dt=1e-3, grid_res=128, gravity=-3.8, bound=3,
                           friction=float("inf"), material="fixed_corotated", mu=10.0, lam=10.0, mass=1.0,
                           volume=1.0, strength=4.0, step_fn=step_fn, dtype=torch.float32)
ctrl = SinusoidController(sim.n_actuators, dt=sim.dt, n_sin=4, omega=20.0, init_scale=0.01)
opt = torch.optim.SGD(ctrl.parameters(), lr=0.1)
for it in range(args.iters):
    opt.zero_grad()
    loss = -sim.rollout(None, args.steps, ctrl).state.x[0, :, 0].mean()
    loss.backward()
    opt.step()
    print(f"iter {it:3d}  loss {loss.item():.5f}")
