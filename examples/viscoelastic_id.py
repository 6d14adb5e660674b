"""System identification of a viscoelastic material: recover Young's modulus and the viscosity together.

A soft block (2D, 0.2 x 0.1, Neo-Hookean, nu = 0.3, density 1) is dropped from 0.05 above a floor with
friction 0.5; it lands, bounces and rings, and its Kelvin-Voigt viscosity ``eta`` damps the ringing
(docs/physics.md "Viscous damping"). The "truth" is simulated with E = 2000 and eta = 0.02; only the
particles' positions every 25 steps are observed. Starting from E = 1400 and eta = 0.03, Adam on
``log E`` and on ``eta`` (``Simulator.make_parameter``: E is stored by its log, the viscosity as it is,
with a step size scaled to its initial value) through every step of the drop matches the observed
motion:

    loss = mean over frames and particles of |x(t; E, eta) - x_observed(t)|^2 / dx^2

Grid 64^2, dx 1/64, dt 1e-4, 1,600 steps (0.16 s: the fall, the impact and the ringing); float64.

Run: ``python examples/viscoelastic_id.py --out out/viscoelastic_id``; quick look: ``--iters 5``.
"""
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import Run, frames_2d, parser, pick_steps  # noqa: E402

from torchmpm import Grid, Simulator, Walls  # noqa: E402
from torchmpm.materials import NeoHookean  # noqa: E402
from torchmpm.robot import box  # noqa: E402

TRUE_E, TRUE_ETA = 2000.0, 0.02
DX, DT, RES = 1 / 64, 1e-4, 64
OBSERVE_EVERY = 25


def make_sim(E: float, eta: float, dtype, device) -> Simulator:
    block = box((0.4, 3 * DX + 0.05), (0.2, 0.1), dx=DX, E=E, nu=0.3, density=1.0)
    return Simulator.from_robot(block, grid=Grid(DX, RES), walls=Walls(friction=0.5), dt=DT, gravity=-9.8,
                                material=NeoHookean(viscosity=eta), dtype=dtype, device=device)


def observe(sim: Simulator, steps: int, keep=None):
    """Positions every OBSERVE_EVERY steps and after the last ``[K, N, 2]`` (and the frames at steps ``keep``)."""
    res = sim.rollout(None, steps, record=("x",))
    xs = res["x"][:, 0]
    picks = sorted(set(range(OBSERVE_EVERY - 1, steps, OBSERVE_EVERY)) | {steps - 1})  # the last step always
    obs = xs[picks]
    frames = None if keep is None else xs[sorted(keep)]
    return obs, frames


def main() -> None:
    p = parser(__doc__, iters=40, steps=1600, lr=0.05)
    p.add_argument("--init-E", type=float, default=1400.0)
    p.add_argument("--init-eta", type=float, default=0.03)
    args = p.parse_args()
    run = Run(args, "viscoelastic_id")
    dtype = torch.float64
    with torch.no_grad():
        observed, _ = observe(make_sim(TRUE_E, TRUE_ETA, dtype, run.device), args.steps)
    sim = make_sim(args.init_E, args.init_eta, dtype, run.device)
    run.print(f"truth: E {TRUE_E:g}, eta {TRUE_ETA:g}; start: E {args.init_E:g}, eta {args.init_eta:g}; "
              f"{sim.n_particles} particles, {args.steps} steps, {observed.shape[0]} observed frames")
    raw_E = sim.make_parameter("E", shared=True)          # log E
    raw_eta = sim.make_parameter("viscosity", shared=True)  # eta itself
    # Little momentum and a decaying step: E and eta pull on the same ringing, and full Adam momentum
    # makes them circle each other.
    opt = torch.optim.Adam([{"params": [raw_E], "lr": args.lr},
                            {"params": [raw_eta], "lr": args.lr * args.init_eta}], betas=(0.5, 0.9))
    schedule = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=0.93)
    history = []
    for it in run.iterations():
        opt.zero_grad()
        pred, _ = observe(sim, args.steps)
        loss = ((pred - observed) ** 2).sum(-1).mean() / DX ** 2
        loss.backward()
        E, eta = float(sim.quantity("E").detach().mean()), float(sim.quantity("viscosity").detach().mean())
        history.append((E, eta))
        opt.step()
        schedule.step()
        run.log(it, loss, E=E, eta=eta)

    keep = set(pick_steps(args.steps, args.frames))
    with torch.no_grad():
        pred, xs = observe(sim, args.steps, keep)
        final = float(((pred - observed) ** 2).sum(-1).mean() / DX ** 2)
    E, eta = float(sim.quantity("E").detach().mean()), float(sim.quantity("viscosity").detach().mean())
    frames = frames_2d(xs, domain=((0.2, 0.8), (0.0, 0.3)), resolution=(200, 400), radius=1.8)
    metrics = {"true E": TRUE_E, "true eta": TRUE_ETA, "recovered E": E, "recovered eta": eta,
               "relative error E": abs(E - TRUE_E) / TRUE_E, "relative error eta": abs(eta - TRUE_ETA) / TRUE_ETA,
               "E, eta by iteration": history}
    run.finish(final, frames, metrics)


if __name__ == "__main__":
    main()
