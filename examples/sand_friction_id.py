"""System identification: recover the friction angle of sand from the observed collapse of a column.

A square column of Drucker-Prager sand (2D, plane strain; side 0.1, E = 2000,
nu = 0.3, density 1) stands against the left wall and collapses under gravity
onto a floor with Coulomb friction 0.5. The "truth" is simulated with a
friction angle of 35 degrees; only the particle positions every 100 steps are
observed. Starting from 25 degrees, Adam on the angle (in degrees, betas 0.5
and 0.9, step size decaying by 0.95 per iteration; gradients through the whole collapse: every
return map onto the Drucker-Prager cone and every Hencky stress) recovers it
by matching the observed collapse:

    loss = mean over observations and particles of |x - x_observed|^2 / dx^2

Grid 48^2, dx 1/48, dt from the sound speed, 2000 steps (0.23 s, the column
has slumped and stopped), float64, 100 particles. Calls ``torchmpm.mpm_step``
directly with ``material="sand"`` and a per-particle ``friction_angle``.

Run: ``python examples/sand_friction_id.py --out out/sand_friction_id``; quick look: ``--iters 2 --steps 50``.
"""
import math
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import Run, frames_2d, parser, pick_steps  # noqa: E402

import torchmpm  # noqa: E402

TRUE_ANGLE = 35.0
RES, BOUND = 48, 3
E, NU, RHO, SIDE = 2000.0, 0.3, 1.0, 0.1
OBSERVE_EVERY = 100


def main() -> None:
    p = parser(__doc__, iters=40, steps=2000, lr=1.0)
    p.add_argument("--init", type=float, default=25.0, help="initial guess of the friction angle in degrees")
    args = p.parse_args()
    run = Run(args, "sand_friction_id")
    dev, dtype = run.device, torch.float64
    dx = 1.0 / RES
    s = dx / 2
    n = int(round(SIDE / s))
    i, j = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
    wall = BOUND * dx
    x0 = torch.stack([wall + (i.flatten() + 0.5) * s, wall + (j.flatten() + 0.5) * s], -1).to(dev, dtype)[None]
    N = x0.shape[1]
    mu, lam = E / (2 * (1 + NU)), E * NU / ((1 + NU) * (1 - 2 * NU))
    dt = 0.3 * dx / (math.sqrt((lam + 2 * mu) / RHO) + 2.0)
    kw = dict(mass=RHO * s * s, volume=s * s, mu=mu, lam=lam, dx=dx, dt=dt, grid_res=RES, gravity=(0.0, -9.8),
              bound=BOUND, friction=0.5, material="sand")
    eye = torch.eye(2, device=dev, dtype=dtype)

    def simulate(angle: torch.Tensor, keep_frames=None):
        """Positions every OBSERVE_EVERY steps, ``[K, N, 2]`` (and frames at ``keep_frames``)."""
        x, v = x0, torch.zeros_like(x0)
        C, F = x.new_zeros(1, N, 2, 2), eye.expand(1, N, 2, 2).contiguous()
        phi = angle.expand(N)
        obs, frames = [], []
        for t in range(args.steps):
            x, v, C, F = torchmpm.mpm_step(x, v, C, F, friction_angle=phi, **kw)
            if (t + 1) % OBSERVE_EVERY == 0 or t == args.steps - 1:
                obs.append(x[0])
            if keep_frames is not None and t in keep_frames:
                frames.append(x[0].detach().clone())
        return torch.stack(obs), frames

    with torch.no_grad():
        observed, _ = simulate(torch.tensor(TRUE_ANGLE, device=dev, dtype=dtype))
    run.print(f"truth: friction angle {TRUE_ANGLE} degrees; runout {float(observed[-1][:, 0].max() - wall):.4f}")

    angle = torch.tensor(args.init, device=dev, dtype=dtype, requires_grad=True)
    opt = torch.optim.Adam([angle], lr=args.lr, betas=(0.5, 0.9))
    decay = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=0.95)
    angles = []

    def loss_of(pred):
        return ((pred - observed) ** 2).sum(-1).mean() / dx ** 2

    for it in run.iterations():
        opt.zero_grad()
        pred, _ = simulate(angle)
        loss = loss_of(pred)
        loss.backward()
        angles.append(float(angle))
        opt.step()
        decay.step()
        with torch.no_grad():
            angle.clamp_(1.0, 89.0)  # the model's range is (0, 90) degrees
        run.log(it, loss, angle=angles[-1])

    keep = set(pick_steps(args.steps, args.frames))
    with torch.no_grad():
        pred, xs = simulate(angle.detach(), keep_frames=keep)
        final = float(loss_of(pred))
    frames = frames_2d(torch.stack(xs), domain=((0.0, 0.5), (0.0, 0.25)), resolution=(200, 400), radius=2.5)
    recovered = float(angle)
    metrics = {"true friction angle": TRUE_ANGLE, "initial guess": args.init, "recovered friction angle": recovered,
               "error in degrees": abs(recovered - TRUE_ANGLE),
               "runout (observed, recovered)": [float(observed[-1][:, 0].max() - wall),
                                                float(pred[-1][:, 0].max() - wall)],
               "angle by iteration": angles}
    run.finish(final, frames, metrics)


if __name__ == "__main__":
    main()
