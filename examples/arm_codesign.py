"""Co-design a soft two-link arm: per-step actuation and per-particle stiffness, after the ChainQueen paper.

The arm (``torchmpm.robot.arm2d``: a pinned base, two links each split into a
left/right pair of actuators with vertical fibres, a passive joint between
them; Neo-Hookean, initial Young's modulus E0 = 1000, nu = 0.3, density 1)
must bring its end effector (the particles in the top 3 cm) onto a goal ball
off to its left and stop there: zero final velocity. Grid 64^2, dt 2e-4,
gravity 9.8, actuation strength 40.

Decision variables, as in the paper's shooting-method formulation: the
activation of each of the 4 actuators at every step (``ActuationTable``,
clamped to (-1, 1) by a tanh), and, for the co-designed arm, each particle's
Young's modulus within 30%-400% of E0 (``Simulator(E_bounds=...)``, stored as
log E so it stays positive). The paper minimises the actuation cost
``sum_i u_i^T u_i dt`` subject to reaching the goal with zero velocity
(NLOPT's SLSQP); here the constraints are penalties and the optimiser is Adam:

    loss = 100 |tip - goal|^2 + mean_p |v_p|^2 + 0.1 sum_i u_i^T u_i dt

Three arms get the same number of iterations: fixed stiffness at 100% and at
300% of E0 (actuation only, the paper's comparison designs) and the
co-designed one. For each the final reach error, mean squared velocity and
actuation cost are reported; the co-designed arm's final loss is the
``final loss`` line.

Run: ``python examples/arm_codesign.py --out out/arm_codesign``. Shortest run
that shows the result: ``--iters 15`` (measured: reach error co-designed 0.070,
fixed 100% 0.103, fixed 300% 0.160). ``--iters 1 --steps 20`` only checks that
the script runs (the tests use it).
"""
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import Run, parser, pick_steps  # noqa: E402

from torchmpm.controllers import ActuationTable  # noqa: E402
from torchmpm.render import render_frame_2d  # noqa: E402
from torchmpm.robot import arm2d  # noqa: E402
from torchmpm.simulator import Grid, Simulator, Walls  # noqa: E402

E0 = 1000.0
GOAL = (0.30, 0.40)
GOAL_RADIUS = 0.02
W_REACH, W_VEL, W_ACT = 100.0, 1.0, 0.1


def main() -> None:
    p = parser(__doc__, iters=60, steps=800, lr=0.25)
    p.add_argument("--strength", type=float, default=40.0, help="actuation strength (default 40)")
    p.add_argument("--goal", type=float, nargs=2, default=GOAL, help=f"goal ball centre (default {GOAL})")
    args = p.parse_args()
    run = Run(args, "arm_codesign")
    robot = arm2d(E=E0)
    y = robot.positions[:, 1]
    tip = (y > y.max() - 0.03).to(run.device)
    goal = torch.tensor(args.goal, device=run.device)
    dt = 2e-4

    def make(scale: float, codesign: bool):
        sim = Simulator.from_robot(robot, grid=Grid(1 / 64, 64), walls=Walls(friction=float("inf")), dt=dt,
                                   gravity=-9.8, strength=args.strength, E=E0 * scale, E_bounds=(0.3 * E0, 4.0 * E0),
                                   dtype=torch.float32, device=run.device)
        if codesign:
            sim.make_parameter("E")
        table = ActuationTable(args.steps, sim.n_actuators, squash=True).to(run.device)
        return sim, table

    def evaluate(sim, table, record=()):
        res = sim.rollout(None, args.steps, table, record=("activation",) + tuple(record))
        reach = (res.state.x[0, tip].mean(0) - goal).norm()
        vel2 = (res.state.v[0] ** 2).sum(-1).mean()
        cost = (res.activations ** 2).sum() * dt
        loss = W_REACH * reach ** 2 + W_VEL * vel2 + W_ACT * cost
        return loss, {"reach error": reach, "mean squared velocity": vel2, "actuation cost": cost}, res

    designs = [("fixed 100% E0", 1.0, False), ("fixed 300% E0", 3.0, False), ("co-designed", 1.0, True)]
    results, tiles_x, tiles_c = {}, [], []
    for name, scale, codesign in designs:
        sim, table = make(scale, codesign)
        opt = torch.optim.Adam(list(table.parameters()) + list(sim.parameters()), lr=args.lr)
        run.print(f"-- {name}")
        losses_before = len(run.losses)
        for it in run.iterations(desc=name.split()[0]):
            opt.zero_grad()
            loss, _, _ = evaluate(sim, table)
            loss.backward()
            opt.step()
            sim.clamp_parameters_()
            run.log(it, loss)
        if codesign:
            curve = run.losses[losses_before:]
        with torch.no_grad():
            loss, parts, res = evaluate(sim, table, record=("x",))
        parts = {k: float(v) for k, v in parts.items()}
        parts["loss"] = float(loss)
        E = sim.E.detach().cpu()
        parts["E range (x E0)"] = [float(E.min()) / E0, float(E.max()) / E0]
        results[name] = parts
        run.print(f"{name}: " + ", ".join(f"{k} {v:.4g}" for k, v in parts.items() if isinstance(v, float)))
        tiles_x.append(res["x"][:, 0].cpu())
        tiles_c.append(stiffness_colors(E))
    # The loss curve shows the co-designed arm; the fixed arms' curves are in result.json.
    all_losses = run.losses
    run.metrics["loss curves"] = {"all iterations, fixed 100%, fixed 300%, co-designed in order": all_losses}
    run.losses = curve
    idx = pick_steps(args.steps, args.frames)
    dom = ((0.05, 0.75), (0.0, 0.7))
    gap = np.full((240, 3, 3), 255, np.uint8)
    frames = []
    for t in idx:
        imgs = []
        for xs, col in zip(tiles_x, tiles_c):
            img = render_frame_2d(xs[t], colors=col, domain=dom, resolution=(240, 240), radius=1.6, floor=3 / 64)
            ring(img, args.goal, GOAL_RADIUS, dom)
            imgs += [img, gap]
        frames.append(np.concatenate(imgs[:-1], 1))
    metrics = {name: r for name, r in results.items()}
    metrics["co-designed actuation cost / fixed 100% cost"] = (results["co-designed"]["actuation cost"]
                                                              / max(results["fixed 100% E0"]["actuation cost"], 1e-12))
    run.finish(results["co-designed"]["loss"], frames, metrics, still_image=frames[-1])


def stiffness_colors(E: torch.Tensor) -> np.ndarray:
    """Lighter = stiffer (as in the paper's figure): log E from 30% to 400% of E0 mapped to dark..light blue."""
    s = ((torch.log(E / E0) - np.log(0.3)) / (np.log(4.0) - np.log(0.3))).clamp(0, 1).numpy()[:, None]
    dark, light = np.array([0.05, 0.15, 0.45]), np.array([0.70, 0.85, 1.00])
    return dark * (1 - s) + light * s


def ring(img: np.ndarray, center, radius: float, dom) -> None:
    H, W = img.shape[:2]
    (x0, x1), (y0, y1) = dom
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    wx = x0 + jj / W * (x1 - x0)
    wy = y1 - ii / H * (y1 - y0)
    d = np.sqrt((wx - center[0]) ** 2 + (wy - center[1]) ** 2)
    img[(d <= radius) & (d >= radius - 1.5 * (x1 - x0) / W)] = (200, 30, 30)


if __name__ == "__main__":
    main()
