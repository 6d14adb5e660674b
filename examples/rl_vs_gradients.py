"""The ChainQueen paper's Fig. 7: gradients through the simulator vs model-free RL (stable-baselines3 PPO).

Both sides solve the task of one gymnasium environment (``--task``):

- ``finger`` (default), ``torchmpm/Finger-v1`` (``torchmpm.envs.FINGER``): the soft
  finger, a goal drawn per episode from the same box, 40 actions per episode, each
  held for 20 simulation steps of dt = 0.125 ms. The loss is the **mean over an
  episode of the head's distance to its goal after each action** (in the
  environment: minus the episode's return divided by its length), measured on 16
  fixed test goals.
- ``walker``, ``torchmpm/Walker-v1`` (``torchmpm.envs.WALKER``): DiffTaichi's
  walker, 64 actions per episode, each held for 40 steps of dt = 0.4 ms (1.024 s).
  The loss is **minus the distance walked in an episode** (the change of the
  particles' mean x; in the environment: minus the episode's return). The episode
  has no goal and no randomness, so the test is the one episode, and a gradient
  iteration is one episode (``--batch 1``).

Both sides are measured the same way: the policy's deterministic actions on the
test episodes, before training and every few iterations (gradients) or every
``--ppo-eval-every`` environment steps (PPO). The evaluations count neither as
simulated steps nor as wall time.

- Gradients: the paper's closed-loop controller ``a = tanh(W z + b)``
  (:class:`torchmpm.controllers.ClosedLoopController`, one layer on the
  environment's observation, queried once per action and held, as the environment
  does; no phase inputs, so it sees what PPO sees), trained with Adam through
  ``Simulator.rollout`` + ``backward()`` on ``--batch`` episodes per iteration. Its
  simulated steps count each forward step as 1 and each backward as its measured
  cost in forward steps: at the start one rollout is timed without gradients and
  with forward + backward, and every simulated step of training costs
  ``(forward + backward) / forward`` steps.
- RL: ``stable_baselines3.PPO("MlpPolicy", gymnasium.make(env_id), seed=s)``
  with its default settings (a 64-64 MLP, rollouts of 2,048 actions); its
  simulated steps are environment steps x substeps (20 finger, 40 walker).

Each side runs ``--seeds`` seeds; the curves are the medians over seeds. The
level compared is PPO's best median loss: the script prints the simulated
steps PPO took to reach it, the steps the gradients took to first reach it, and
their ratio. Plots (loss vs simulated steps, loss vs wall time):
``rl_vs_gradients_steps.png`` and ``rl_vs_gradients_wall.png`` in ``--out``
(``rl_vs_gradients_walker_*.png`` for the walker).

Needs stable-baselines3 (``pip install stable-baselines3``), which only this
example uses. Run: ``python examples/rl_vs_gradients.py`` (finger, about 20
minutes on 2 shared cores); ``python examples/rl_vs_gradients.py --task walker``
(walker: 2 seeds, 140 iterations against 32,768 PPO steps, about 40 minutes of one core);
``--quick`` only checks that it runs (seconds).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "benchmarks"))

import torchmpm  # noqa: E402,F401  (registers the gymnasium ids)
from torchmpm.controllers import ClosedLoopController  # noqa: E402
from torchmpm.envs.stepping import Hold  # noqa: E402
from torchmpm.simulator import Simulator  # noqa: E402
from torchmpm.tasks import (finger_distance, finger_goals, finger_simulator, walker_progress,  # noqa: E402
                            walker_simulator)

ENV_ID = "torchmpm/Finger-v1"  # the default task's environment


@dataclass
class Curve:
    """One training run's loss against cost: ``steps``, ``wall`` and ``loss`` are ``[P]`` per recorded point."""

    steps: np.ndarray
    wall: np.ndarray
    loss: np.ndarray


@dataclass(frozen=True)
class Task:
    """One side-by-side task: its environment, its scene and the loss both sides share.

    ``action_loss(sim, before, after, goals)`` is ``[B]``, the loss after one action (minus the environment's
    reward of that action); an episode's loss is their mean over actions (``mean_over_actions``) or their sum,
    then the mean over the batch. ``goals(n, generator)`` is ``[n, dim]`` or None (a task without goals, whose
    episode is deterministic: one test episode). ``defaults``: the command line's defaults for this task.
    """

    name: str
    env_id: str
    make_simulator: Callable[[float], Simulator]
    goals: Callable[[int, torch.Generator], Optional[torch.Tensor]]
    action_loss: Callable[[Simulator, "object", "object", Optional[torch.Tensor]], torch.Tensor]
    mean_over_actions: bool
    loss_name: str
    defaults: Dict[str, object]

    @property
    def with_goals(self) -> bool:
        return self.goals(1, torch.Generator().manual_seed(0)) is not None


def _finger_loss(sim, before, after, goals):
    return finger_distance(sim, after, goals)


def _walker_loss(sim, before, after, goals):
    return -walker_progress(before, after)


TASKS: Dict[str, Task] = {
    "finger": Task("finger", "torchmpm/Finger-v1", lambda dt: finger_simulator(dt=dt), finger_goals, _finger_loss,
                   True, "mean over an episode of the head's distance to the goal",
                   dict(seeds=3, ppo_steps=20480, iters=40, batch=8, eval_every=1, test_goals=16)),
    "walker": Task("walker", "torchmpm/Walker-v1", lambda dt: walker_simulator(dt=dt), lambda n, g: None,
                   _walker_loss, False, "minus the distance walked in an episode (change of the mean x)",
                   dict(seeds=2, ppo_steps=32768, iters=140, batch=1, eval_every=2, test_goals=1)),
}


@dataclass(frozen=True)
class Episode:
    """What an episode of the environment is: ``actions`` per episode, each held for ``substeps`` steps of ``dt``."""

    dt: float
    substeps: int
    actions: int

    @property
    def sim_steps(self) -> int:
        return self.actions * self.substeps


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    """The command line; ``--quick`` shrinks every size to a run of seconds."""
    first = __doc__.strip().split("\n\n")[0]
    p = argparse.ArgumentParser(description=first, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=sorted(TASKS), default="finger",
                   help="finger (torchmpm/Finger-v1, default) or walker (torchmpm/Walker-v1)")
    p.add_argument("--seeds", type=int, default=None, help="seeds per method, 0 .. seeds-1 (finger 3, walker 2)")
    p.add_argument("--ppo-steps", type=int, default=None,
                   help="PPO environment steps per seed (finger 20480: 10 rollouts of 2,048; walker 32768: 16)")
    p.add_argument("--ppo-n-steps", type=int, default=2048, help="PPO's n_steps, actions per rollout (default 2048)")
    p.add_argument("--iters", type=int, default=None, help="gradient iterations per seed (finger 40, walker 140)")
    p.add_argument("--batch", type=int, default=None,
                   help="episodes (goals) per gradient iteration (finger 8; walker 1: its episode is deterministic)")
    p.add_argument("--lr", type=float, default=0.03, help="Adam's learning rate (default 0.03, as finger2d.py)")
    p.add_argument("--eval-every", type=int, default=None,
                   help="gradient iterations between evaluations (finger 1, walker 2)")
    p.add_argument("--ppo-eval-every", type=int, default=1024,
                   help="PPO environment steps between evaluations (default 1024)")
    p.add_argument("--test-goals", type=int, default=None,
                   help="fixed goals every evaluation uses (finger 16; the walker has none: 1 test episode)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "media"),
                   help="folder of the plots (default examples/media)")
    p.add_argument("--save-curves", default=None, metavar="PATH",
                   help="also write every seed's curves to PATH (.npz), for --load-curves")
    p.add_argument("--load-curves", default=None, metavar="PATH",
                   help="report and plot the curves of an earlier --save-curves instead of training")
    p.add_argument("--quick", action="store_true", help="1 seed, 2 iterations of 2 goals, 128 PPO steps: seconds")
    args = p.parse_args(argv)
    task = TASKS[args.task]
    for name, value in task.defaults.items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    if not task.with_goals and args.test_goals != 1:
        p.error(f"the {args.task} task has no goals: its test is one episode (--test-goals 1)")
    if args.quick:
        args.seeds, args.ppo_steps, args.ppo_n_steps, args.iters = 1, 128, 64, 2
        args.batch = 2 if task.with_goals else 1
        args.eval_every, args.ppo_eval_every, args.test_goals = 1, 64, 2 if task.with_goals else 1
    for name in ("seeds", "ppo_steps", "ppo_n_steps", "iters", "batch", "eval_every", "ppo_eval_every",
                 "test_goals", "threads"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.eval_every > args.iters or args.ppo_eval_every > args.ppo_steps:
        p.error("--eval-every must not exceed --iters, nor --ppo-eval-every --ppo-steps")
    if args.ppo_steps % args.ppo_n_steps:
        p.error(f"--ppo-steps ({args.ppo_steps}) must be a multiple of --ppo-n-steps ({args.ppo_n_steps}): "
                "PPO collects whole rollouts")
    return args


def import_sb3():
    """stable_baselines3, or exit with how to install it (the library itself never imports it)."""
    try:
        import stable_baselines3
    except ImportError:
        sys.exit("rl_vs_gradients.py needs stable-baselines3 for its RL side: pip install stable-baselines3")
    return stable_baselines3


def environment_episode(env) -> Episode:
    """The episode of the gymnasium environment ``env`` (``gymnasium.make(ENV_ID)``), read from it."""
    inner = env.unwrapped
    return Episode(dt=inner.sim.dt, substeps=inner.episodes.substeps, actions=inner.episodes.max_episode_steps)


# ---------------------------------------------------------------------------------------------- gradients

def episode_loss(sim: Simulator, controller: ClosedLoopController, goals: Optional[torch.Tensor],
                 episode: Episode, task: Optional[Task] = None, batch: int = 1) -> torch.Tensor:
    """The shared loss of ``B`` episodes of ``task`` (default the finger), one per goal (``goals [B, 2]``) or,
    for a task without goals (``goals`` None), ``batch`` of them: the task's loss after each action, its mean
    (finger: the head's distance to the goal) or sum (walker: minus the distance walked) over the actions,
    then the mean over the episodes; the controller is queried once per action and held, as the environment
    holds an action for its substeps. Scalar, differentiable."""
    task = task or TASKS["finger"]
    state = sim.initial_state(batch if goals is None else goals.shape[0])
    losses = []
    for k in range(episode.actions):
        action = controller(k, sim.observe(state, goals))
        after = sim.rollout(state, episode.substeps, Hold(action)).state
        losses.append(task.action_loss(sim, state, after, goals))
        state = after
    per_action = torch.stack(losses)  # [actions, B]
    return (per_action.mean(0) if task.mean_over_actions else per_action.sum(0)).mean()


def backward_cost(sim: Simulator, controller: ClosedLoopController, goals: Optional[torch.Tensor],
                  episode: Episode, repeats: int, task: Optional[Task] = None,
                  batch: int = 1) -> Tuple[float, float, float]:
    """``(forward s, forward + backward s, ratio)`` of one batched episode, each the fastest of ``repeats``
    timings after one warm-up; ``ratio`` is what one simulated step of training costs in forward steps."""
    def forward() -> None:
        with torch.no_grad():
            episode_loss(sim, controller, goals, episode, task, batch)

    def forward_backward() -> None:
        episode_loss(sim, controller, goals, episode, task, batch).backward()
        controller.zero_grad()

    forward()
    t_f, t_fb = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        forward()
        t_f.append(time.perf_counter() - t)
        t = time.perf_counter()
        forward_backward()
        t_fb.append(time.perf_counter() - t)
    return min(t_f), min(t_fb), min(t_fb) / min(t_f)


class Evaluation:
    """The shared loss of a policy on fixed test goals (deterministic actions, no gradients), and the wall time
    spent evaluating, which the curves leave out: only training counts as cost. ``goals`` None: one episode
    of a task without goals."""

    def __init__(self, sim: Simulator, episode: Episode, goals: Optional[torch.Tensor],
                 task: Optional[Task] = None) -> None:
        self.sim, self.episode, self.goals, self.task = sim, episode, goals, task
        self.seconds = 0.0

    def __call__(self, controller) -> float:
        t = time.perf_counter()
        with torch.no_grad():
            loss = float(episode_loss(self.sim, controller, self.goals, self.episode, self.task))
        self.seconds += time.perf_counter() - t
        return loss


def train_gradients(sim: Simulator, episode: Episode, seed: int, args: argparse.Namespace,
                    step_cost: float, evaluate: Evaluation, task: Optional[Task] = None) -> Curve:
    """Adam on the closed-loop controller through the simulator, on ``args.batch`` random goals (episodes) per iteration;
    a point before training and every ``args.eval_every`` iterations: the test loss, the simulated steps so
    far (``iterations x batch x episode x step_cost``), the training wall time so far."""
    task = task or TASKS["finger"]
    controller = ClosedLoopController(sim.observation_dim(with_target=task.with_goals), sim.n_actuators,
                                      init_scale=0.01, generator=torch.Generator().manual_seed(seed))
    opt = torch.optim.Adam(controller.parameters(), lr=args.lr)
    goal_gen = torch.Generator().manual_seed(10_000 + seed)
    per_iteration = args.batch * episode.sim_steps * step_cost
    points = [(0.0, 0.0, evaluate(controller))]
    evaluate.seconds = 0.0
    t0 = time.perf_counter()
    for it in range(1, args.iters + 1):
        opt.zero_grad()
        episode_loss(sim, controller, task.goals(args.batch, goal_gen), episode, task, args.batch).backward()
        opt.step()
        if it % args.eval_every == 0:
            loss = evaluate(controller)
            points.append((it * per_iteration, time.perf_counter() - t0 - evaluate.seconds, loss))
    return Curve(*(np.asarray(c, dtype=float) for c in zip(*points)))


# ---------------------------------------------------------------------------------------------- PPO

class PolicyController:
    """A stable-baselines3 policy's deterministic action as a torchmpm controller, to evaluate it batched."""

    uses_observation = True

    def __init__(self, model) -> None:
        self.model = model

    def __call__(self, t: int, obs: torch.Tensor) -> torch.Tensor:
        """``obs [B, obs_dim]`` (as the environment observes) -> ``[B, n_actuators]`` in the action space."""
        action, _ = self.model.predict(obs.detach().cpu().numpy().astype(np.float32), deterministic=True)
        return torch.as_tensor(action, dtype=obs.dtype)


def train_ppo(sb3, seed: int, args: argparse.Namespace, episode: Episode, evaluate: Evaluation,
              env_id: str = ENV_ID) -> Curve:
    """stable-baselines3 PPO (defaults but ``n_steps``) on ``env_id``; a point before training and every
    ``args.ppo_eval_every`` environment steps: the test loss, the simulated steps so far (environment steps x
    substeps), the training wall time so far."""
    import gymnasium
    from stable_baselines3.common.callbacks import BaseCallback

    class TestLosses(BaseCallback):
        """Evaluates the policy every ``args.ppo_eval_every`` environment steps."""

        def __init__(self) -> None:
            super().__init__()
            self.points: List[Tuple[float, float, float]] = []
            self.t0 = 0.0

        def _on_training_start(self) -> None:
            self.points.append((0.0, 0.0, evaluate(PolicyController(self.model))))
            evaluate.seconds = 0.0
            self.t0 = time.perf_counter()

        def _on_step(self) -> bool:
            if self.num_timesteps % args.ppo_eval_every == 0:
                loss = evaluate(PolicyController(self.model))
                self.points.append((self.num_timesteps * episode.substeps,
                                    time.perf_counter() - self.t0 - evaluate.seconds, loss))
            return True

    env = gymnasium.make(env_id)
    batch_size = min(64, args.ppo_n_steps)  # PPO's default minibatch, which must not exceed a rollout
    model = sb3.PPO("MlpPolicy", env, seed=seed, n_steps=args.ppo_n_steps, batch_size=batch_size, device="cpu",
                    verbose=0)
    log = TestLosses()
    model.learn(total_timesteps=args.ppo_steps, callback=log)
    env.close()
    return Curve(*(np.asarray(c, dtype=float) for c in zip(*log.points)))


# ---------------------------------------------------------------------------------------------- comparison

def median_curve(curves: Sequence[Curve]) -> Curve:
    """Pointwise median over seeds (every seed records the same number of points)."""
    return Curve(*(np.median(np.stack([getattr(c, f) for c in curves]), axis=0) for f in ("steps", "wall", "loss")))


def first_reaching(curve: Curve, level: float) -> Optional[int]:
    """Index of the first point with ``loss <= level``, or None."""
    hit = np.flatnonzero(curve.loss <= level)
    return int(hit[0]) if hit.size else None


def plot(path: str, x_grad: np.ndarray, x_ppo: np.ndarray, grad: Curve, ppo: Curve, level: float,
         x_name: str, legend_row: int = 24) -> None:
    """Both median curves against ``x`` and PPO's best level as a line, labelled (the legend's top at pixel row
    ``legend_row``, right), in a PNG at ``path``."""
    from xy_plot import plot_xy

    from torchmpm.viz import draw_text

    x_hi = float(max(x_grad.max(), x_ppo.max()))
    lines = [(x_grad, grad.loss), (x_ppo, ppo.loss), ([0.0, x_hi], [level, level])]
    y_lo, y_hi = float(min(grad.loss.min(), level)), float(max(grad.loss.max(), ppo.loss.max()))
    pad = 0.05 * (y_hi - y_lo) or 0.01
    img = plot_xy(path, lines, x_range=(0.0, x_hi), y_range=(y_lo - pad, y_hi + pad),
                  size=(420, 640)).astype(float) / 255
    left = 640 - 200  # the legend on the right, by default at the top, where loss curves that fall rarely are
    draw_text(img, f"LOSS VS {x_name}", legend_row, left)
    draw_text(img, "BLUE: GRADIENTS", legend_row + 16, left, color=(0.12, 0.47, 0.71))
    draw_text(img, "RED: PPO", legend_row + 32, left, color=(0.84, 0.15, 0.16))
    draw_text(img, "GREEN: PPO BEST", legend_row + 48, left, color=(0.17, 0.63, 0.17))
    import imageio.v3 as iio

    iio.imwrite(path, (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8), extension=".png")


def report(grad_runs: Sequence[Curve], ppo_runs: Sequence[Curve], args: argparse.Namespace) -> None:
    """Prints the table and the ratio line, and writes the two plots."""
    grad, ppo = median_curve(grad_runs), median_curve(ppo_runs)
    best = int(np.argmin(ppo.loss))
    level = float(ppo.loss[best])
    task = TASKS[args.task]
    tested = f"on {args.test_goals} fixed test goals" if task.with_goals else "on the one test episode"
    print(f"\nloss = {task.loss_name}, {tested} (deterministic actions); medians over seeds; "
          "wall = training only")
    print(f"{'method':<10} {'seed':>5} {'first loss':>11} {'best loss':>10} {'last loss':>10} "
          f"{'sim steps':>11} {'wall s':>8}")
    for name, runs, med in (("gradients", grad_runs, grad), ("PPO", ppo_runs, ppo)):
        for s, c in list(enumerate(runs)) + [("med", med)]:
            print(f"{name:<10} {s:>5} {c.loss[0]:>11.4f} {c.loss.min():>10.4f} {c.loss[-1]:>10.4f} "
                  f"{c.steps[-1]:>11.0f} {c.wall[-1]:>8.1f}")
    print(f"\nlevel: PPO's best median loss {level:.4f}, reached at {ppo.steps[best]:.0f} simulated steps "
          f"({ppo.wall[best]:.0f} s)")
    hit = first_reaching(grad, level)
    if hit is None:
        print(f"gradients reach {level:.4f}: not within {args.iters} iterations "
              f"({grad.steps[-1]:.0f} simulated steps; best median loss {grad.loss.min():.4f})")
        print("ratio of simulated steps (PPO / gradients) to reach PPO's best loss: not reached by gradients")
    elif hit == 0:
        print(f"gradients reach {level:.4f} before training: the untrained controller is already there")
        print("ratio of simulated steps (PPO / gradients) to reach PPO's best loss: undefined (0 gradient steps)")
    else:
        print(f"gradients reach {level:.4f} after {grad.steps[hit]:.0f} simulated steps ({grad.wall[hit]:.0f} s)")
        print(f"ratio of simulated steps (PPO / gradients) to reach PPO's best loss: "
              f"{ppo.steps[best] / grad.steps[hit]:.1f} (wall time: {ppo.wall[best] / grad.wall[hit]:.1f})")
    os.makedirs(args.out, exist_ok=True)
    steps_png, wall_png = plot_paths(args)
    row = 24 if args.task == "finger" else 150  # the walker's PPO curve lies along the top
    plot(steps_png, grad.steps, ppo.steps, grad, ppo, level, "SIMULATED STEPS", row)
    plot(wall_png, grad.wall, ppo.wall, grad, ppo, level, "WALL SECONDS", row)
    print(f"plots: {steps_png}, {wall_png}")


def plot_paths(args: argparse.Namespace) -> Tuple[str, str]:
    """``(loss vs steps, loss vs wall)`` PNG paths in ``args.out``: ``rl_vs_gradients[_walker]_{steps,wall}.png``."""
    stem = "rl_vs_gradients" if args.task == "finger" else f"rl_vs_gradients_{args.task}"
    return os.path.join(args.out, f"{stem}_steps.png"), os.path.join(args.out, f"{stem}_wall.png")


def save_curves(path: str, grad_runs: Sequence[Curve], ppo_runs: Sequence[Curve]) -> None:
    """Every seed's curves as arrays ``{method}_{seed}_{field}`` in a .npz at ``path``."""
    arrays = {f"{m}_{i}_{f}": getattr(c, f) for m, runs in (("grad", grad_runs), ("ppo", ppo_runs))
              for i, c in enumerate(runs) for f in ("steps", "wall", "loss")}
    np.savez(path, **arrays)


def load_curves(path: str) -> Tuple[List[Curve], List[Curve]]:
    """The ``(gradient, PPO)`` curves that :func:`save_curves` wrote."""
    data = np.load(path)
    runs = {m: [Curve(*(data[f"{m}_{i}_{f}"] for f in ("steps", "wall", "loss")))
                for i in range(sum(1 for k in data.files if k.startswith(f"{m}_") and k.endswith("_loss")))]
            for m in ("grad", "ppo")}
    return runs["grad"], runs["ppo"]


def main(argv: Optional[Sequence[str]] = None) -> None:
    args = parse_args(argv)
    if args.load_curves:
        report(*load_curves(args.load_curves), args)
        return
    sb3 = import_sb3()
    import gymnasium

    task = TASKS[args.task]
    torch.set_num_threads(args.threads)
    probe = gymnasium.make(task.env_id)
    episode = environment_episode(probe)
    probe.close()
    sim = task.make_simulator(episode.dt)  # the environment's scene at its time step
    print(f"task {task.env_id}: {episode.actions} actions x {episode.substeps} steps of dt = {episode.dt:g}; "
          f"stable-baselines3 {sb3.__version__}")

    timing_ctrl = ClosedLoopController(sim.observation_dim(with_target=task.with_goals), sim.n_actuators,
                                       init_scale=0.01, generator=torch.Generator().manual_seed(0))
    t_f, t_fb, step_cost = backward_cost(sim, timing_ctrl, task.goals(args.batch, torch.Generator().manual_seed(0)),
                                         episode, repeats=1 if args.quick else 2, task=task, batch=args.batch)
    print(f"one episode of batch {args.batch}: forward {t_f:.2f} s, forward + backward {t_fb:.2f} s: "
          f"a training step costs {step_cost:.2f} forward steps")

    evaluate = Evaluation(sim, episode, task.goals(args.test_goals, torch.Generator().manual_seed(1234)), task)
    grad_runs, ppo_runs = [], []
    for seed in range(args.seeds):
        c = train_gradients(sim, episode, seed, args, step_cost, evaluate, task)
        print(f"gradients seed {seed}: loss {c.loss[0]:.4f} -> {c.loss[-1]:.4f} in {c.wall[-1]:.0f} s", flush=True)
        grad_runs.append(c)
    for seed in range(args.seeds):
        c = train_ppo(sb3, seed, args, episode, evaluate, task.env_id)
        print(f"PPO seed {seed}: loss {c.loss[0]:.4f} -> {c.loss[-1]:.4f} in {c.wall[-1]:.0f} s", flush=True)
        ppo_runs.append(c)
    if args.save_curves:
        save_curves(args.save_curves, grad_runs, ppo_runs)
    report(grad_runs, ppo_runs, args)


if __name__ == "__main__":
    main()
