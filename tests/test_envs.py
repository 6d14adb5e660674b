"""The gymnasium environments (torchmpm.envs): the checker, vector conventions and autoreset, batch equality,
gradients, steps that never raise inside the action space (v1), the old dynamics (v0), registration, PPO, and
the pusher task's free body (observed, rewarded, reset, batch-invariant, differentiable)."""
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

gymnasium = pytest.importorskip("gymnasium", reason="gymnasium is the optional 'rl' extra: pip install gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import torchmpm.envs as envs  # noqa: E402
from torchmpm import tasks  # noqa: E402
from torchmpm.envs.registration import register_envs  # noqa: E402
from torchmpm.envs.stepping import Hold  # noqa: E402
from torchmpm.simulator import State  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
V1_IDS = ["torchmpm/Walker-v1", "torchmpm/Finger-v1"]
ALL_IDS = ["torchmpm/Walker-v0", "torchmpm/Walker-v1", "torchmpm/Finger-v0", "torchmpm/Finger-v1",
           "torchmpm/Pusher-v1"]

# check_env's only complaint may be about the velocity components of the observation,
# which have no physical bound (Box low/high = -inf/inf).
ALLOWED = ("minimum value is -infinity", "maximum value is infinity")


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_single_env_passes_gymnasiums_checker(env_id):
    env = gymnasium.make(env_id, render_mode="rgb_array").unwrapped  # with a spec: render modes get checked too
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    other = [str(w.message) for w in caught if not any(a in str(w.message) for a in ALLOWED)]
    assert not other, other
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3


def test_vector_env_spaces_random_actions_and_next_step_autoreset():
    n, T = 3, 3
    env = envs.FingerVectorEnv(n, max_episode_steps=T)
    assert env.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
    assert env.single_action_space.shape == (2,) and env.action_space.shape == (n, 2)
    assert env.single_observation_space.shape == (10,) and env.observation_space.shape == (n, 10)
    obs0, info = env.reset(seed=0)
    assert obs0 in env.observation_space and info == {}
    goals = [obs0[:, -2:]]
    env.action_space.seed(0)
    for t in range(2 * T + 2):
        obs, rew, term, trunc, info = env.step(env.action_space.sample())
        assert obs in env.observation_space and obs.dtype == np.float32
        assert rew.shape == (n,) and rew.dtype == np.float64 and np.isfinite(rew).all()
        assert not term.any()
        ends = t % (T + 1) == T - 1  # steps T-1, 2T, ... end an episode (truncation)
        assert (trunc == ends).all(), (t, trunc)
        if ends:  # each truncation says why, in gymnasium's vector info form
            assert info["_truncation_reason"].all()
            assert list(info["truncation_reason"]) == [f"time limit: {T} steps"] * n
        else:
            assert info == {}
        if t % (T + 1) == T:  # the step after the end restarts: rest state, a new goal, reward 0
            assert (rew == 0).all() and np.array_equal(obs[:, :-2], obs0[:, :-2])
            assert not np.array_equal(obs[:, -2:], goals[-1])
            goals.append(obs[:, -2:])
        else:
            assert (rew < 0).all() and np.array_equal(obs[:, -2:], goals[-1])  # minus a distance; same goal
    assert len(goals) == 3
    env.close()


@pytest.mark.parametrize("env_id", ["torchmpm/Walker-v0", "torchmpm/Walker-v1"])
def test_vector_env_via_make_vec(env_id):
    env = gymnasium.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point")
    assert env.unwrapped.spec_task.env_id == env_id
    obs, _ = env.reset(seed=1)
    assert obs.shape == (2, 16)
    obs, rew, term, trunc, _ = env.step(np.zeros((2, 4), dtype=np.float32))
    assert rew.shape == (2,) and not term.any() and not trunc.any()


def test_vector_env_element_i_is_the_single_env_seeded_seed_plus_i():
    n, seed = 3, 7
    vec = envs.FingerVectorEnv(n)
    obs_v, _ = vec.reset(seed=seed)
    singles = [envs.FingerEnv() for _ in range(n)]
    obs_s = [e.reset(seed=seed + i)[0] for i, e in enumerate(singles)]
    assert np.array_equal(obs_v, np.stack(obs_s))  # same goals
    rng = np.random.default_rng(0)
    for _ in range(3):
        a = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        obs_v, rew_v, *_ = vec.step(a)
        for i, e in enumerate(singles):
            obs, rew, *_ = e.step(a[i])
            assert np.array_equal(obs_v[i], obs) and rew_v[i] == rew  # bitwise: batch-invariant kernels


def test_step_torch_gradient_matches_finite_differences():
    # Short-horizon differentiable RL: d(return of 2 steps)/d(policy gain), float64, against central differences.
    env = envs.FingerVectorEnv(2, dtype=torch.float64, substeps=5)

    def ret(gain: torch.Tensor) -> torch.Tensor:
        obs, _ = env.reset(seed=3)
        obs = torch.as_tensor(obs, dtype=torch.float64)
        total = 0.0
        for _ in range(2):
            action = torch.tanh(gain * (obs[:, -2:] - obs[:, :2]))  # head towards the goal
            obs, rew, term, trunc, info = env.step_torch(action)
            total = total + rew.sum()
        return total

    gain = torch.tensor(3.0, dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(ret(gain), gain)
    h = 1e-5
    with torch.no_grad():
        fd = (ret(gain + h) - ret(gain - h)) / (2 * h)
    assert abs(float(g)) > 1e-8
    assert float(g) == pytest.approx(float(fd), rel=1e-5)
    assert env.episodes.state.x.grad_fn is None  # the no-grad rerun left no graph
    ret(gain)
    assert env.episodes.state.x.grad_fn is not None
    env.detach()
    assert env.episodes.state.x.grad_fn is None


def test_step_torch_gradient_through_subdivided_and_stopped_envs():
    # Environment 0 steps as usual, 1 is fast enough to run as two half steps, 2 is beyond max_subdivisions
    # and stops: d(rewards)/d(policy gain) through the row gathers and scatters, against central differences.
    env = envs.FingerVectorEnv(3, dtype=torch.float64, substeps=5)

    def ret(gain: torch.Tensor) -> torch.Tensor:
        obs, _ = env.reset(seed=3)
        ep = env.episodes
        ep.state = _with_velocity(ep.state, torch.tensor([[[0.0, 0.0]], [[100.0, 0.0]], [[1e4, 0.0]]],
                                                         dtype=torch.float64))
        obs = torch.as_tensor(obs, dtype=torch.float64)
        action = torch.tanh(gain * (obs[:, -2:] - obs[:, :2]))
        _, rew, _, trunc, _ = env.step_torch(action)
        assert ep.subdivisions.tolist() == [1, 2, 0] and trunc.tolist() == [False, False, True]
        return (rew * torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)).sum()

    gain = torch.tensor(3.0, dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(ret(gain), gain)
    h = 1e-5
    with torch.no_grad():
        fd = (ret(gain + h) - ret(gain - h)) / (2 * h)
    assert abs(float(g)) > 1e-8
    assert float(g) == pytest.approx(float(fd), rel=1e-5)


def test_design_parameters_get_gradients_through_step_torch():
    env = envs.WalkerVectorEnv(2, substeps=4)
    mu = env.sim.make_parameter("mu", shared=True)
    env.reset(seed=0)
    _, rew, *_ = env.step_torch(torch.full((2, 4), 0.5))
    rew.sum().backward()
    assert mu.grad is not None and torch.isfinite(mu.grad).all() and mu.grad.abs() > 0


def test_bad_actions_and_order_are_refused():
    env = envs.WalkerEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4, dtype=np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        env.step(np.full(4, 1.5, dtype=np.float32))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([0, np.nan, 0, 0], dtype=np.float32))
    with pytest.raises(ValueError, match=r"shape \[1, 4\]"):
        env.step(np.zeros(3, dtype=np.float32))
    vec = envs.WalkerVectorEnv(2)
    with pytest.raises(RuntimeError, match="reset"):
        vec.step(np.zeros((2, 4), dtype=np.float32))
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \[2, 4\]"):
        vec.step(np.zeros((3, 4), dtype=np.float32))
    with pytest.raises(ValueError, match="seed"):
        vec.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="no goal"):
        vec.reset(options={"goal": [0.5, 0.4]})
    finger = envs.FingerVectorEnv(2)
    with pytest.raises(ValueError, match="goal box"):
        finger.reset(options={"goal": [0.9, 0.4]})
    with pytest.raises(ValueError, match=r"shape \[2\] or \[2, 2\]"):
        finger.reset(options={"goal": [0.5, 0.4, 0.1]})
    obs, _ = finger.reset(options={"goal": [0.5, 0.4]})
    assert np.allclose(obs[:, -2:], [0.5, 0.4])


# ---------------------------------------------------------------------- v1: never raises inside the action space


def _random_episode(env, seed: int, steps: int):
    """Step ``env`` (single) with its action space's samples; returns the steps' infos and the last observation."""
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    infos = []
    for _ in range(steps):
        obs, rew, term, trunc, info = env.step(env.action_space.sample())
        assert np.isfinite(obs).all() and np.isfinite(rew)
        infos.append(info)
        assert bool(trunc) == ("truncation_reason" in info)  # a truncation carries its reason
        if term or trunc:
            break
    return infos, obs


@pytest.mark.parametrize("env_id", V1_IDS)
def test_v1_full_random_episode_ends_by_its_time_limit(env_id):
    # The defect: v0's walker raised the stability check's ValueError after 15 random actions.
    env = gymnasium.make(env_id)
    T = env.unwrapped.episodes.max_episode_steps
    infos, _ = _random_episode(env, 0, T + 1)
    assert len(infos) == T
    assert infos[-1]["truncation_reason"] == f"time limit: {T} steps"


@pytest.mark.parametrize("env_id,seed", [("torchmpm/Walker-v1", 1), ("torchmpm/Walker-v1", 2),
                                         ("torchmpm/Finger-v1", 1), ("torchmpm/Finger-v1", 2)])
def test_v1_random_actions_from_other_seeds(env_id, seed):
    steps = 16 if "Walker" in env_id else 20  # past the 15 actions that broke Walker-v0
    infos, _ = _random_episode(gymnasium.make(env_id), seed, steps)
    assert all("truncation_reason" not in i or i["truncation_reason"].startswith("time limit") for i in infos)


@pytest.mark.parametrize("env_id,n,steps", [("torchmpm/Walker-v1", 4, 11), ("torchmpm/Finger-v1", 2, 42)])
def test_v1_vector_random_actions(env_id, n, steps):
    # make_vec of v0's walker with 4 environments raised after 10 steps. The finger runs past one autoreset.
    env = gymnasium.make_vec(env_id, num_envs=n)
    obs, _ = env.reset(seed=5)
    env.action_space.seed(5)
    truncations = 0
    for _ in range(steps):
        obs, rew, term, trunc, info = env.step(env.action_space.sample())
        assert obs.shape == env.observation_space.shape and np.isfinite(obs).all() and np.isfinite(rew).all()
        if trunc.any():
            assert np.array_equal(info["_truncation_reason"], trunc)
            assert all(isinstance(r, str) and r for r in info["truncation_reason"][trunc])
            truncations += int(trunc.sum())
        else:
            assert "truncation_reason" not in info
    assert truncations == (n if steps > env.unwrapped.episodes.max_episode_steps else 0)


def _with_velocity(state: State, dv) -> State:
    return State(state.x, state.v + torch.as_tensor(dv, dtype=state.v.dtype), state.C, state.F, state.Jp)


def test_v1_unstable_state_truncates_with_the_reason_instead_of_raising():
    env = envs.WalkerEnv()
    env.reset(seed=0)
    ep = env.episodes
    before = ep.state
    ep.state = _with_velocity(before, [1000.0, 0.0])  # needs a time step ~50x smaller: beyond max_subdivisions
    obs, rew, term, trunc, info = env.step(np.zeros(4, dtype=np.float32))
    assert trunc and not term
    assert info["truncation_reason"].startswith("unstable:") and "max_subdivisions=8" in info["truncation_reason"]
    assert np.isfinite(obs).all() and np.isfinite(rew)
    assert torch.equal(ep.state.x, before.x)  # stopped where it was
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4, dtype=np.float32))
    # The same state in v0 raises: the old dynamics.
    old = envs.WalkerEnv(version=0)
    old.reset(seed=0)
    old.episodes.state = _with_velocity(old.episodes.state, [1000.0, 0.0])
    with pytest.raises(ValueError, match="too large"):
        old.step(np.zeros(4, dtype=np.float32))


def test_v1_fast_state_runs_as_smaller_steps_of_the_same_simulated_time():
    # At 20 per unit time the walker crosses 1.3 cells per 0.4 ms step: each step runs as two of 0.2 ms,
    # bitwise what a 0.2 ms simulator does in 80 steps.
    env = envs.WalkerEnv()
    env.reset(seed=0)
    start = _with_velocity(env.episodes.state, [20.0, 0.0])
    env.episodes.state = start
    a = np.full(4, 0.5, dtype=np.float32)
    obs, rew, term, trunc, info = env.step(a)
    assert not trunc and info == {}
    assert env.episodes.subdivisions.tolist() == [2]
    fine = tasks.walker_simulator(dt=2e-4)
    with torch.no_grad():
        want = fine.rollout(start, 80, Hold(torch.from_numpy(a)[None])).state
    assert torch.equal(env.episodes.state.x, want.x) and torch.equal(env.episodes.state.v, want.v)


def test_v1_particle_leaving_the_grid_truncates_with_the_reason():
    env = envs.WalkerEnv()
    env.reset(seed=0)
    ep = env.episodes
    # With the stability check off nothing is subdivided: at 3000 per unit time the body jumps 1.2 to the
    # right, off the grid, in one step; the next step refuses it, and the chunk is replayed step by step
    # to the last valid state.
    ep.sim.cfl_limit = None
    start = _with_velocity(ep.state, [3000.0, 0.0])
    ep.state = start
    obs, rew, term, trunc, info = env.step(np.zeros(4, dtype=np.float32))
    assert trunc and info["truncation_reason"].startswith("left the domain:"), info
    assert np.isfinite(obs).all()
    assert torch.equal(ep.state.x, start.x)
    # A state already off the grid stops at once.
    env.reset(seed=0)
    x = ep.state.x.clone()
    x[0, 0, 0] = 1.5
    ep.state = State(x, *ep.state[1:])
    _, _, _, trunc, info = env.step(np.zeros(4, dtype=np.float32))
    assert trunc and info["truncation_reason"].startswith("left the domain: 1 particle(s)")


def test_v1_vector_truncates_only_the_unstable_env_and_restarts_it_next_step():
    n = 3
    env = envs.WalkerVectorEnv(n)
    obs0, _ = env.reset(seed=0)
    ep = env.episodes
    ep.state = _with_velocity(ep.state, torch.tensor([[[0.0, 0.0]], [[1000.0, 0.0]], [[20.0, 0.0]]]))
    a = np.zeros((n, 4), dtype=np.float32)
    obs, rew, term, trunc, info = env.step(a)
    assert trunc.tolist() == [False, True, False] and info["_truncation_reason"].tolist() == [False, True, False]
    assert info["truncation_reason"][1].startswith("unstable:") and info["truncation_reason"][0] is None
    assert ep.subdivisions.tolist() == [1, 0, 2] and np.isfinite(obs).all()
    obs, rew, term, trunc, info = env.step(a)  # next-step autoreset of environment 1 only
    assert not trunc.any() and info == {}
    assert np.array_equal(obs[1], obs0[1]) and rew[1] == 0 and ep.elapsed.tolist() == [2, 0, 2]


# ---------------------------------------------------------------------- v0: the old dynamics


def test_v0_steps_are_the_old_unguarded_rollouts():
    env = envs.WalkerEnv(version=0)
    assert env.sim.dt == 1e-3 and env.episodes.substeps == 16 and env.spec_task.guard is None
    env.reset(seed=0)
    sim = tasks.walker_simulator()
    state = sim.initial_state(1)
    rng = np.random.default_rng(0)
    with torch.no_grad():
        for _ in range(3):
            a = rng.uniform(-1, 1, 4).astype(np.float32)
            obs, *_ = env.step(a)
            state = sim.rollout(state, 16, Hold(torch.from_numpy(a)[None])).state
            assert np.array_equal(obs, sim.observe(state)[0].numpy())


# ---------------------------------------------------------------------- registration


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_ids_are_registered_by_import_torchmpm_in_a_fresh_process():
    out = _python("import gymnasium, torchmpm\n"
                  "env = gymnasium.make('torchmpm/Walker-v1'); obs, _ = env.reset(seed=0); print(obs.shape)\n"
                  "print(sorted(k for k in gymnasium.registry if k.startswith('torchmpm/')))")
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == ["(16,)", str(sorted(ALL_IDS))]
    # Without importing torchmpm first: gymnasium's module prefix imports it.
    out = _python("import sys, gymnasium\nassert 'torchmpm' not in sys.modules\n"
                  "env = gymnasium.make('torchmpm:torchmpm/Finger-v1'); print(env.reset(seed=0)[0].shape)")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "(10,)"


def test_import_torchmpm_without_gymnasium():
    # gymnasium blocked: torchmpm and the gymnasium-free parts of torchmpm.envs import; the adapters say what is
    # missing.
    out = _python("import sys\nsys.modules['gymnasium'] = None\nimport torchmpm, torchmpm.envs as e\n"
                  "print(e.EpisodeBatch(e.WALKER, 1).obs_dim)\n"
                  "try:\n    e.WalkerEnv\nexcept ImportError as exc:\n    print(exc)")
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == ["16", "torchmpm.envs.WalkerEnv needs gymnasium: pip install gymnasium "
                                             "(or the extra: pip install -e '.[rl]')"]


def test_register_envs_registers_each_id_once():
    for env_id in ALL_IDS:
        gymnasium.registry.pop(env_id, None)
    register_envs()
    register_envs()  # again: already registered, left as they are
    for env_id in ALL_IDS:
        spec = gymnasium.spec(env_id)
        assert spec.kwargs == {"version": int(env_id[-1])}
        assert spec.entry_point.startswith("torchmpm.envs.single:")
        assert spec.vector_entry_point.startswith("torchmpm.envs.vector:")
    with pytest.raises(ValueError, match=r"no walker environment of version 7; versions: \[0, 1\]"):
        envs.WalkerEnv(version=7)


# ---------------------------------------------------------------------- the pusher: a free rigid body in an environment


def test_pusher_observation_holds_the_box_and_the_reward_is_its_progress():
    env = envs.PusherEnv(max_episode_steps=3)
    obs0 = obs = env.reset(seed=0)[0]
    sim, eb = env.sim, env.episodes
    assert sim.bodies is not None and obs.shape == (16 + 7,) and obs in env.observation_space
    box = eb.state.bodies
    assert np.allclose(obs[16:18], box.t[0, 0].numpy()) and np.allclose(obs[18:20], [1.0, 0.0])  # centre, (cos, sin)
    # The box rests on the floor, in front of the walker.
    assert float(box.t[0, 0, 1]) == pytest.approx(sim.bound * sim.dx + tasks.PUSHER_BOX_HALF, abs=1e-6)
    assert float(box.t[0, 0, 0]) > float(eb.state.x[0, :, 0].max())
    rng = np.random.default_rng(1)
    for t in range(3):
        before = eb.state
        obs, rew, term, trunc, info = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        after = eb.state
        want = (after.bodies.t[0, 0, 0] - before.bodies.t[0, 0, 0]
                + tasks.PUSHER_WALKER_WEIGHT * (after.x[0, :, 0].mean() - before.x[0, :, 0].mean()))
        assert rew == pytest.approx(float(want), rel=1e-6, abs=1e-12)
        assert np.allclose(obs[16:18], after.bodies.t[0, 0].numpy()) and np.allclose(obs[20:22], after.bodies.u[0, 0].numpy())
        assert trunc == (t == 2) and not term
    assert info["truncation_reason"] == "time limit: 3 steps"
    # The box stays on the floor (its contact holds it up) and reset puts it back.
    assert abs(float(eb.state.bodies.t[0, 0, 1]) - float(box.t[0, 0, 1])) < 0.2 * sim.dx
    assert not np.array_equal(obs[16:], obs0[16:]), "the box must have moved for the reset to mean anything"
    assert np.array_equal(env.reset(seed=0)[0], obs0)


def test_pusher_vector_env_element_i_is_the_single_env_and_autoreset_restores_the_box():
    n, seed, T = 2, 3, 2
    vec = envs.PusherVectorEnv(n, max_episode_steps=T)
    obs_v, _ = vec.reset(seed=seed)
    singles = [envs.PusherEnv(max_episode_steps=T) for _ in range(n)]
    for i, e in enumerate(singles):
        e.reset(seed=seed + i)
    first = obs_v.copy()
    rng = np.random.default_rng(0)
    for t in range(T):
        a = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
        obs_v, rew_v, term, trunc, _ = vec.step(a)
        for i, e in enumerate(singles):
            obs, rew, *_ = e.step(a[i])
            assert np.array_equal(obs_v[i], obs) and rew_v[i] == rew  # bitwise, the box included
    assert trunc.all()
    obs_v, rew_v, *_ = vec.step(np.zeros((n, 4), dtype=np.float32))  # next-step autoreset
    assert np.array_equal(obs_v, first) and (rew_v == 0).all()


def test_pusher_step_torch_gradient_reaches_the_action_through_the_box():
    env = envs.PusherEnv(dtype=torch.float64, substeps=20)
    env.reset(seed=0)
    eb = env.episodes
    b = eb.state.bodies  # the box moved against the walker's front (1.5 cells closer): the grid joins them
    eb.state = eb.state._replace(bodies=b._replace(t=b.t - torch.tensor([1.5 * env.sim.dx, 0.0], dtype=b.t.dtype)))
    a = torch.full((4,), 0.5, dtype=torch.float64, requires_grad=True)
    before = env.episodes.state.bodies.t[0, 0, 0]
    obs, rew, *_ = env.step_torch(a)
    (g,) = torch.autograd.grad(obs[16], a)  # the box's x after the step
    assert torch.isfinite(g).all() and float(g.abs().max()) > 0
    assert float(obs[16]) != float(before), "the walker must touch the box for this test to mean anything"


# ---------------------------------------------------------------------- a real RL library


def test_stable_baselines3_ppo_trains_on_finger_v1():
    # v0: PPO drove the finger to a particle speed of 33.8 within 5,120 steps and the stability check stopped it.
    sb3 = pytest.importorskip("stable_baselines3")
    env = gymnasium.make("torchmpm/Finger-v1")
    model = sb3.PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=2, seed=0, device="cpu")
    model.learn(total_timesteps=320)  # 5 rollouts and updates, 8 episodes of 40 steps
    episodes = list(model.ep_info_buffer)  # SB3's Monitor: one entry per finished episode
    assert [e["l"] for e in episodes] == [40] * 8 and all(np.isfinite(e["r"]) for e in episodes)
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (2,) and env.action_space.contains(action)
