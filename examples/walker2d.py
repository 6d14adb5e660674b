"""Train DiffTaichi's diffmpm 2D walker to walk right (the main demo).

The scene is DiffTaichi's ``diffmpm.py``: grid 128^2, dx = 1/128, dt = 1e-3,
1,024 steps; the walker2d() robot (a passive body on four actuated legs,
2,976 particles); fixed corotated with mu = lambda = 10, particle volume 1 and
mass 1; gravity 3.8 downwards; sticky walls 3 cells thick; an open-loop
controller a_i(t) = tanh(sum_j W_ij sin(20 t dt + 2 pi j / 4) + b_i) with
W ~ 0.01 N(0, 1), b = 0; loss = minus the mean x of all particles after the
last step; plain SGD, learning rate 0.1.

Actuation convention. DiffTaichi adds ``F A F^T`` with ``A = [[0, 0], [0, 1]] * act``
and ``act = actuation[t, i] * 4`` to the Kirchhoff stress (``cauchy`` in its
code, ``cauchy = P F^T`` of the material plus the actuation). torchmpm adds
``F S`` to the first Piola-Kirchhoff stress with ``S = strength * a * d d^T``
(docs/physics.md), i.e. ``F S F^T`` to the Kirchhoff stress. With the legs' fibre
d = e_y and strength 4, ``S = A`` exactly: torchmpm's activation ``a`` is
DiffTaichi's ``actuation[t, i]``, same sign (a > 0: tensile fibre stress, the
leg contracts along y; a < 0: it extends). The rest of the step (the
-4 dt V inv_dx^2 stress term in the affine momentum, APIC, sticky walls) is
the same, so iteration 0 reproduces DiffTaichi's loss of about -0.25.

Iterations: 100, as DiffTaichi (loss -0.25 -> -0.50 at iteration 99); one
iteration (1,024 steps forward and backward) takes about 1 s on one CPU core
(examples/README.md; docs/benchmarks.md, "Walker iteration"). The step kernels
are nearly all of it:
``Simulator.rollout`` runs this open-loop rollout as one autograd node whose
loops are C++ (torchmpm/simulator/open_loop.py). ``--iters 60`` already reaches -0.46.

Run: ``python examples/walker2d.py --out out/walker2d``. Shortest run that
shows it walk: ``--iters 30`` (measured: loss -0.251 -> -0.398, 0.150
travelled); the rollout must stay 1,024 steps (with ``--steps 512`` it moves
0.016 in 30 iterations). ``--iters 1 --steps 20`` only checks that it runs.
"""
import argparse
import math
import os
import sys
from typing import Callable, Optional

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import Run, final_rollout, frames_2d, parser, train_forward  # noqa: E402

from torchmpm.controllers import SinusoidController  # noqa: E402
from torchmpm.simulator import Grid, Simulator, Walls  # noqa: E402
from torchmpm.tasks import walker_simulator  # noqa: E402

DX = 1 / 128


def build(device, dtype=torch.float32, colliders=None) -> Simulator:
    """The scene above (``torchmpm.tasks.walker_simulator``, which the benchmarks and RL environments share),
    with optional ``colliders`` (walker_terrain.py's ground)."""
    return walker_simulator(round(1 / DX), dtype=dtype, device=device, colliders=colliders)


def main(name: str = "walker2d", doc: str = __doc__, colliders=None,
         add_arguments: Optional[Callable[[argparse.ArgumentParser], None]] = None) -> None:
    """The training run; ``colliders`` (e.g. terrain, walker_terrain.py) are drawn in the video too.

    ``colliders`` may also be a function of the parsed arguments (for options
    that ``add_arguments`` adds to the parser).
    """
    p = parser(doc, iters=100, steps=1024, lr=0.1)
    p.add_argument("--checkpoint-every", type=int, default=None,
                   help="gradient checkpointing segment length (default: keep every step)")
    if add_arguments is not None:
        add_arguments(p)
    args = p.parse_args()
    if callable(colliders):
        colliders = colliders(args)
    run = Run(args, name)
    sim = build(run.device, colliders=colliders)
    ctrl = SinusoidController(sim.n_actuators, dt=sim.dt, n_sin=4, omega=20.0, init_scale=0.01,
                              generator=torch.Generator().manual_seed(args.seed)).to(run.device)
    opt = torch.optim.SGD(ctrl.parameters(), lr=args.lr)

    def loss_of(state):
        return -state.x[0, :, 0].mean()

    train_forward(run, sim, ctrl, opt, args.steps, loss_of, checkpoint_every=args.checkpoint_every)

    # The trained controller's rollout: final loss, and the frames of the video.
    res, xs, acts = final_rollout(sim, ctrl, args.steps, args.frames)
    final = float(loss_of(res.state))
    frames = frames_2d(xs, groups=sim.group.cpu(), activations=acts, domain=((0.0, 1.0), (0.0, 0.32)),
                       floor=3 * DX, resolution=(206, 640), radius=1.6, colliders=colliders)
    spi = run.seconds_per_iteration()
    metrics = {"loss at iteration 0": run.losses[0] if run.losses else math.nan,
               "loss at the last iteration": run.losses[-1] if run.losses else math.nan,
               "mean x travelled": -final - float(sim.positions[:, 0].mean()),
               "s/iteration (wall)": spi.get("wall_mean", math.nan)}
    run.finish(final, frames, metrics)


if __name__ == "__main__":
    main()
