"""The ChainQueen paper's Fig. 7: gradients through the simulator vs model-free RL (stable-baselines3 PPO) on the finger.

Both sides solve the task of the gymnasium environment ``torchmpm/Finger-v1``
(``torchmpm.envs.FINGER``): the soft finger, a goal drawn per episode from the
same box, 40 actions per episode, each held for 20 simulation steps of
dt = 0.125 ms. The loss both sides share is the **mean over an episode of the
head's distance to its goal after each action** (in the environment: minus the
episode's return divided by its length), measured for both the same way: the
policy's deterministic actions on 16 fixed test goals, before training and
every few iterations (gradients) or every 1,024 environment steps (PPO). The
evaluations count neither as simulated steps nor as wall time.

- Gradients: the paper's closed-loop controller ``a = tanh(W z + b)``
  (:class:`torchmpm.controllers.ClosedLoopController`, one layer on the
  observation and goal, queried once per action and held, as the environment
  does), trained with Adam through ``Simulator.rollout`` + ``backward()`` on
  ``--batch`` random goals per iteration. Its simulated steps count each forward
  step as 1 and each backward as its measured cost in forward steps: at the
  start one rollout is timed without gradients and with forward + backward, and
  every simulated step of training costs ``(forward + backward) / forward`` steps.
- RL: ``stable_baselines3.PPO("MlpPolicy", gymnasium.make("torchmpm/Finger-v1"), seed=s)``
  with its default settings (a 64-64 MLP, rollouts of 2,048 actions); its
  simulated steps are environment steps x 20.

Each side runs ``--seeds`` seeds; the curves are the medians over seeds. The
level compared is PPO's best median loss: the script prints the simulated
steps PPO took to reach it, the steps the gradients took to first reach it, and
their ratio. Plots (loss vs simulated steps, loss vs wall time):
``rl_vs_gradients_steps.png`` and ``rl_vs_gradients_wall.png`` in ``--out``.

Needs stable-baselines3 (``pip install stable-baselines3``), which only this
example uses. Run: ``python examples/rl_vs_gradients.py`` (about 20 minutes on
2 shared cores); ``--quick`` only checks that it runs (seconds).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "benchmarks"))

import torchmpm  # noqa: E402,F401  (registers the gymnasium ids)
from torchmpm.controllers import ClosedLoopController  # noqa: E402
from torchmpm.envs.stepping import Hold  # noqa: E402
from torchmpm.simulator import Simulator  # noqa: E402
from torchmpm.tasks import finger_distance, finger_goals, finger_simulator  # noqa: E402

ENV_ID = "torchmpm/Finger-v1"


@dataclass
class Curve:
    """One training run's loss against cost: ``steps``, ``wall`` and ``loss`` are ``[P]`` per recorded point."""

    steps: np.ndarray
    wall: np.ndarray
    loss: np.ndarray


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
    p.add_argument("--seeds", type=int, default=3, help="seeds per method, 0 .. seeds-1 (default 3)")
    p.add_argument("--ppo-steps", type=int, default=20480,
                   help="PPO environment steps per seed (default 20480: 10 rollouts of 2,048)")
    p.add_argument("--ppo-n-steps", type=int, default=2048, help="PPO's n_steps, actions per rollout (default 2048)")
    p.add_argument("--iters", type=int, default=40, help="gradient iterations per seed (default 40)")
    p.add_argument("--batch", type=int, default=8, help="goals per gradient iteration (default 8)")
    p.add_argument("--lr", type=float, default=0.03, help="Adam's learning rate (default 0.03, as finger2d.py)")
    p.add_argument("--eval-every", type=int, default=1, help="gradient iterations between evaluations (default 1)")
    p.add_argument("--ppo-eval-every", type=int, default=1024,
                   help="PPO environment steps between evaluations (default 1024)")
    p.add_argument("--test-goals", type=int, default=16, help="fixed goals every evaluation uses (default 16)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "media"),
                   help="folder of the plots (default examples/media)")
    p.add_argument("--save-curves", default=None, metavar="PATH",
                   help="also write every seed's curves to PATH (.npz), for --load-curves")
    p.add_argument("--load-curves", default=None, metavar="PATH",
                   help="report and plot the curves of an earlier --save-curves instead of training")
    p.add_argument("--quick", action="store_true", help="1 seed, 2 iterations of 2 goals, 128 PPO steps: seconds")
    args = p.parse_args(argv)
    if args.quick:
        args.seeds, args.ppo_steps, args.ppo_n_steps, args.iters, args.batch = 1, 128, 64, 2, 2
        args.eval_every, args.ppo_eval_every, args.test_goals = 1, 64, 2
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

def episode_loss(sim: Simulator, controller: ClosedLoopController, goals: torch.Tensor,
                 episode: Episode) -> torch.Tensor:
    """The shared loss of ``B`` episodes, one per goal (``goals [B, 2]``): mean over goals and actions of the
    head's distance to the goal after each action; the controller is queried once per action and held,
    as the environment holds an action for its substeps. Scalar, differentiable."""
    state = sim.initial_state(goals.shape[0])
    distances = []
    for k in range(episode.actions):
        action = controller(k, sim.observe(state, goals))
        state = sim.rollout(state, episode.substeps, Hold(action)).state
        distances.append(finger_distance(sim, state, goals))
    return torch.stack(distances).mean()


def backward_cost(sim: Simulator, controller: ClosedLoopController, goals: torch.Tensor, episode: Episode,
                  repeats: int) -> Tuple[float, float, float]:
    """``(forward s, forward + backward s, ratio)`` of one batched episode, each the fastest of ``repeats``
    timings after one warm-up; ``ratio`` is what one simulated step of training costs in forward steps."""
    def forward() -> None:
        with torch.no_grad():
            episode_loss(sim, controller, goals, episode)

    def forward_backward() -> None:
        episode_loss(sim, controller, goals, episode).backward()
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
    spent evaluating, which the curves leave out: only training counts as cost."""

    def __init__(self, sim: Simulator, episode: Episode, goals: torch.Tensor) -> None:
        self.sim, self.episode, self.goals = sim, episode, goals
        self.seconds = 0.0

    def __call__(self, controller) -> float:
        t = time.perf_counter()
        with torch.no_grad():
            loss = float(episode_loss(self.sim, controller, self.goals, self.episode))
        self.seconds += time.perf_counter() - t
        return loss


def train_gradients(sim: Simulator, episode: Episode, seed: int, args: argparse.Namespace,
                    step_cost: float, evaluate: Evaluation) -> Curve:
    """Adam on the closed-loop controller through the simulator, on ``args.batch`` random goals per iteration;
    a point before training and every ``args.eval_every`` iterations: the test loss, the simulated steps so
    far (``iterations x batch x episode x step_cost``), the training wall time so far."""
    controller = ClosedLoopController(sim.observation_dim(with_target=True), sim.n_actuators, init_scale=0.01,
                                      generator=torch.Generator().manual_seed(seed))
    opt = torch.optim.Adam(controller.parameters(), lr=args.lr)
    goal_gen = torch.Generator().manual_seed(10_000 + seed)
    per_iteration = args.batch * episode.sim_steps * step_cost
    points = [(0.0, 0.0, evaluate(controller))]
    evaluate.seconds = 0.0
    t0 = time.perf_counter()
    for it in range(1, args.iters + 1):
        opt.zero_grad()
        episode_loss(sim, controller, finger_goals(args.batch, goal_gen), episode).backward()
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


def train_ppo(sb3, seed: int, args: argparse.Namespace, episode: Episode, evaluate: Evaluation) -> Curve:
    """stable-baselines3 PPO (defaults but ``n_steps``) on ``ENV_ID``; a point before training and every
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

    env = gymnasium.make(ENV_ID)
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
         x_name: str) -> None:
    """Both median curves against ``x`` and PPO's best level as a line, labelled, in a PNG at ``path``."""
    from xy_plot import plot_xy

    from torchmpm.viz import draw_text

    x_hi = float(max(x_grad.max(), x_ppo.max()))
    lines = [(x_grad, grad.loss), (x_ppo, ppo.loss), ([0.0, x_hi], [level, level])]
    y_lo, y_hi = float(min(grad.loss.min(), level)), float(max(grad.loss.max(), ppo.loss.max()))
    pad = 0.05 * (y_hi - y_lo) or 0.01
    img = plot_xy(path, lines, x_range=(0.0, x_hi), y_range=(y_lo - pad, y_hi + pad),
                  size=(420, 640)).astype(float) / 255
    left = 640 - 200  # the legend in the top right corner, where loss curves that fall rarely are
    draw_text(img, f"LOSS VS {x_name}", 24, left)
    draw_text(img, "BLUE: GRADIENTS", 40, left, color=(0.12, 0.47, 0.71))
    draw_text(img, "RED: PPO", 56, left, color=(0.84, 0.15, 0.16))
    draw_text(img, "GREEN: PPO BEST", 72, left, color=(0.17, 0.63, 0.17))
    import imageio.v3 as iio

    iio.imwrite(path, (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8), extension=".png")


def report(grad_runs: Sequence[Curve], ppo_runs: Sequence[Curve], args: argparse.Namespace) -> None:
    """Prints the table and the ratio line, and writes the two plots."""
    grad, ppo = median_curve(grad_runs), median_curve(ppo_runs)
    best = int(np.argmin(ppo.loss))
    level = float(ppo.loss[best])
    print(f"\nloss = mean over an episode of the head's distance to the goal, on {args.test_goals} fixed test "
          "goals (deterministic actions); medians over seeds; wall = training only")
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
    plot(os.path.join(args.out, "rl_vs_gradients_steps.png"), grad.steps, ppo.steps, grad, ppo, level,
         "SIMULATED STEPS")
    plot(os.path.join(args.out, "rl_vs_gradients_wall.png"), grad.wall, ppo.wall, grad, ppo, level,
         "WALL SECONDS")
    print(f"plots: {os.path.join(args.out, 'rl_vs_gradients_steps.png')}, "
          f"{os.path.join(args.out, 'rl_vs_gradients_wall.png')}")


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

    torch.set_num_threads(args.threads)
    probe = gymnasium.make(ENV_ID)
    episode = environment_episode(probe)
    probe.close()
    sim = finger_simulator(dt=episode.dt)  # the environment's scene at its time step
    print(f"task {ENV_ID}: {episode.actions} actions x {episode.substeps} steps of dt = {episode.dt:g}; "
          f"stable-baselines3 {sb3.__version__}")

    timing_ctrl = ClosedLoopController(sim.observation_dim(with_target=True), sim.n_actuators, init_scale=0.01,
                                       generator=torch.Generator().manual_seed(0))
    t_f, t_fb, step_cost = backward_cost(sim, timing_ctrl, finger_goals(args.batch, torch.Generator().manual_seed(0)),
                                         episode, repeats=1 if args.quick else 2)
    print(f"one episode of {args.batch} goals: forward {t_f:.2f} s, forward + backward {t_fb:.2f} s: "
          f"a training step costs {step_cost:.2f} forward steps")

    evaluate = Evaluation(sim, episode, finger_goals(args.test_goals, torch.Generator().manual_seed(1234)))
    grad_runs, ppo_runs = [], []
    for seed in range(args.seeds):
        c = train_gradients(sim, episode, seed, args, step_cost, evaluate)
        print(f"gradients seed {seed}: loss {c.loss[0]:.4f} -> {c.loss[-1]:.4f} in {c.wall[-1]:.0f} s", flush=True)
        grad_runs.append(c)
    for seed in range(args.seeds):
        c = train_ppo(sb3, seed, args, episode, evaluate)
        print(f"PPO seed {seed}: loss {c.loss[0]:.4f} -> {c.loss[-1]:.4f} in {c.wall[-1]:.0f} s", flush=True)
        ppo_runs.append(c)
    if args.save_curves:
        save_curves(args.save_curves, grad_runs, ppo_runs)
    report(grad_runs, ppo_runs, args)


if __name__ == "__main__":
    main()
