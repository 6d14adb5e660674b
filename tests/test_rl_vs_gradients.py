"""examples/rl_vs_gradients.py: the gradient side optimises the environment's own loss, and the script runs.

- The seam: the loss the gradient side differentiates (``episode_loss``, through ``Simulator.rollout``)
  equals, for the same controller and goal, minus the return over the length of an episode of
  ``gymnasium.make("torchmpm/Finger-v1")``, the loss the PPO side records; for ``--task walker``, minus
  the return of an episode of ``gymnasium.make("torchmpm/Walker-v1")`` (the distance walked).
- ``--quick`` runs both sides (finger, and ``--task walker``), prints the measured backward cost and the
  ratio line, and writes both plots.
"""
import importlib.util
import os
import re
import subprocess
import sys

import numpy as np
import pytest
import torch

pytest.importorskip("stable_baselines3")
gymnasium = pytest.importorskip("gymnasium")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(ROOT, "examples", "rl_vs_gradients.py")


def _example():
    spec = importlib.util.spec_from_file_location("rl_vs_gradients", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def _episode_return(env, ctrl, obs):
    """``(summed reward, actions)`` of one episode of ``env`` from ``obs`` under ``ctrl``, which must end by
    its time limit."""
    total, length, done = 0.0, 0, False
    with torch.no_grad():
        while not done:
            action = ctrl(length, torch.from_numpy(obs).unsqueeze(0))[0].numpy()
            obs, reward, terminated, truncated, info = env.step(action)
            total, length, done = total + reward, length + 1, terminated or truncated
    assert info["truncation_reason"].startswith("time limit"), info
    return total, length


def test_gradient_loss_is_the_environments_loss():
    ex = _example()
    env = gymnasium.make(ex.ENV_ID)
    episode = ex.environment_episode(env)
    assert (episode.substeps, episode.actions) == (20, 40)
    sim = ex.finger_simulator(dt=episode.dt)
    # A controller far from rest, so the finger moves and the distance changes along the episode.
    ctrl = ex.ClosedLoopController(sim.observation_dim(with_target=True), sim.n_actuators, init_scale=3.0,
                                   generator=torch.Generator().manual_seed(3))
    goal = np.array([0.4, 0.36])
    obs, _ = env.reset(seed=0, options={"goal": goal})
    total, length = _episode_return(env, ctrl, obs)
    with torch.no_grad():
        mine = float(ex.episode_loss(sim, ctrl, torch.tensor(goal[None], dtype=torch.float32), episode))
    env.close()
    assert length == episode.actions
    assert mine == pytest.approx(-total / length, rel=1e-4)


def test_walker_gradient_loss_is_the_environments_loss():
    ex = _example()
    task = ex.TASKS["walker"]
    env = gymnasium.make(task.env_id)
    episode = ex.environment_episode(env)
    assert (episode.substeps, episode.actions) == (40, 64)
    sim = task.make_simulator(episode.dt)
    # A controller far from rest, so the walker's legs move and it travels.
    ctrl = ex.ClosedLoopController(sim.observation_dim(), sim.n_actuators, init_scale=3.0,
                                   generator=torch.Generator().manual_seed(3))
    obs, _ = env.reset(seed=0)
    total, length = _episode_return(env, ctrl, obs)
    with torch.no_grad():
        mine = float(ex.episode_loss(sim, ctrl, None, episode, task))
    env.close()
    assert length == episode.actions
    assert abs(total) > 1e-3  # it moved: the comparison is not of two zeros
    assert mine == pytest.approx(-total, rel=1e-4, abs=1e-7)


def _quick(tmp_path, *extra):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""), OMP_NUM_THREADS="1")
    res = subprocess.run([sys.executable, SCRIPT, "--quick", "--out", str(tmp_path), *extra], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, f"exit {res.returncode}\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    cost = re.search(r"a training step costs (\S+) forward steps", res.stdout)
    assert cost and float(cost.group(1)) > 1.0, res.stdout
    assert re.search(r"^ratio of simulated steps \(PPO / gradients\) to reach PPO's best loss: "
                     r"(\d+\.\d|not reached by gradients|undefined)", res.stdout, re.M), res.stdout
    return res.stdout


def test_quick_run_prints_the_ratio_and_writes_the_plots(tmp_path):
    _quick(tmp_path)
    for name in ("rl_vs_gradients_steps.png", "rl_vs_gradients_wall.png"):
        assert (tmp_path / name).stat().st_size > 1000


def test_quick_walker_run_prints_the_ratio_and_writes_its_plots(tmp_path):
    out = _quick(tmp_path, "--task", "walker")
    assert "task torchmpm/Walker-v1: 64 actions x 40 steps" in out, out
    assert "minus the distance walked" in out, out
    for name in ("rl_vs_gradients_walker_steps.png", "rl_vs_gradients_walker_wall.png"):
        assert (tmp_path / name).stat().st_size > 1000
    assert not (tmp_path / "rl_vs_gradients_steps.png").exists()  # the finger's plots are left alone
