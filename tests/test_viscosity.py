"""Kelvin-Voigt viscosity (docs/physics.md, "Viscous damping") in the step, its gradients, the
stability check and the Simulator.

The step adds ``2 eta J D`` (``D = (C + C^T) / 2`` of the input C, ``J = det F``) to ``P F^T`` in
the affine momentum. Checked here: float64 gradcheck of the compiled step for every input
(viscosity included) over one and several steps, in four models, 2D and 3D; the compiled
step against the reference over a rollout of a mixed-material scene; ``viscosity=None``
bitwise the step without it, zeros the same to rounding; bitwise determinism across thread
counts; validation and the combined stability criterion; the Simulator's storage, learnable
viscosity and its fallback from the fused open-loop rollout; and the physics: a standing shear
wave decays as ``exp(-eta k^2 t / (2 rho))``.
"""
import importlib.util
import math
import os

import pytest
import torch

import torchmpm
from torchmpm import physics, reference
from torchmpm.materials import MATERIALS
from helpers import across_thread_counts

f64 = torch.float64
STATE = ("x", "v", "C", "F")
PARAMS = ("mass", "volume", "mu", "lam", "viscosity")
MODELS = ("neo_hookean", "fixed_corotated", "fluid", "sand")
HERE = os.path.dirname(os.path.abspath(__file__))


def _scene(dim: int, N: int = 8, B: int = 1, seed: int = 0, dtype=f64) -> dict:
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.rand(*s, generator=g, dtype=f64)  # noqa: E731
    n = lambda *s: torch.randn(*s, generator=g, dtype=f64)  # noqa: E731
    d = dict(x=0.38 + 0.22 * r(B, N, dim), v=0.3 * n(B, N, dim), C=0.5 * n(B, N, dim, dim),
             F=torch.eye(dim, dtype=f64) + 0.1 * n(B, N, dim, dim), mass=0.5 + r(N), volume=0.5 + r(N),
             mu=4.0 + r(N), lam=4.0 + r(N), viscosity=0.05 + 0.1 * r(N))
    return {k: t.to(dtype) for k, t in d.items()}


def _kw(dim: int, material, grid: int = 10, dt: float = 1e-3) -> dict:
    kw = dict(dx=1.0 / grid, dt=dt, grid_res=grid, gravity=(0.0, -9.8, 0.0)[:dim], bound=2, material=material)
    if isinstance(material, str) and material == "sand":
        kw["friction_angle"] = 30.0
    return kw


def _rollout(step, d: dict, kw: dict, steps: int, **extra) -> tuple:
    s = tuple(d[k] for k in STATE)
    params = {k: d[k] for k in PARAMS if k in d}
    for _ in range(steps):
        s = step(*s, **params, **kw, **extra)
    return s


@pytest.mark.parametrize("steps", [1, 3])
@pytest.mark.parametrize("material", MODELS)
@pytest.mark.parametrize("dim", [2, 3])
def test_gradcheck_every_input(dim, material, steps):
    """float64 gradcheck of the compiled step w.r.t. x, v, C, F, mass, volume, mu, lam and viscosity."""
    d = _scene(dim, seed=dim + steps)
    kw = _kw(dim, material)
    names = STATE + PARAMS
    leaves = [d[k].clone().requires_grad_() for k in names]

    def f(*ts):
        return _rollout(torchmpm.mpm_step, dict(zip(names, ts)), kw, steps)

    assert torch.autograd.gradcheck(f, leaves, eps=1e-6, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("material", MODELS)
@pytest.mark.parametrize("dim", [2, 3])
def test_gradients_equal_the_reference(dim, material):
    """The hand backward of the viscous term against autograd through the reference, 3 steps, B = 2."""
    d = _scene(dim, N=24, B=2, seed=3)
    d["viscosity"] = d["viscosity"].expand(2, -1) * torch.tensor([[1.0], [2.0]], dtype=f64)
    kw = _kw(dim, material)
    g = torch.Generator().manual_seed(9)
    grads = []
    for step in (torchmpm.mpm_step, reference.mpm_step):
        leaves = {k: t.clone().requires_grad_() for k, t in d.items()}
        out = _rollout(step, leaves, kw, 3)
        g.manual_seed(9)
        loss = sum((o * torch.randn(o.shape, generator=g, dtype=f64)).sum() for o in out)
        wrt = [leaves[k] for k in STATE + PARAMS]
        grads.append([torch.zeros_like(t) if g is None else g  # the fluid reads no mu
                      for t, g in zip(wrt, torch.autograd.grad(loss, wrt, allow_unused=True))])
    for name, a, b in zip(STATE + PARAMS, *grads):
        if material == "fluid" and name == "mu":
            assert float(a.abs().max()) == 0
            continue
        assert float((a - b).norm() / b.norm()) < 1e-11, name
    assert float(grads[0][-1].abs().max()) > 0  # the viscosity gets a gradient


def _mixed_scene(dim: int, N: int, seed: int = 1) -> tuple:
    # Every model, on a lattice block, with plastic parameters, snow's Jp and a viscosity per particle.
    g = torch.Generator().manual_seed(seed)
    x = 0.35 + 0.3 * torch.rand(1, N, dim, generator=g, dtype=f64)
    d = dict(x=x, v=0.2 * torch.randn(1, N, dim, generator=g, dtype=f64),
             C=torch.zeros(1, N, dim, dim, dtype=f64), F=torch.eye(dim, dtype=f64).expand(1, N, dim, dim).clone(),
             mass=torch.full((N,), 1e-3, dtype=f64), volume=torch.full((N,), 1e-3, dtype=f64),
             mu=torch.full((N,), 30.0, dtype=f64), lam=torch.full((N,), 40.0, dtype=f64),
             viscosity=0.002 * torch.rand(N, generator=g, dtype=f64))
    extra = dict(material=torch.arange(N) % len(MATERIALS), yield_stress=3.0, friction_angle=30.0,
                 Jp=torch.ones(N, dtype=f64))
    return d, extra


@pytest.mark.parametrize("dim", [2, 3])
def test_compiled_equals_reference_over_a_mixed_rollout(dim):
    """30 steps of a scene with every model and a viscosity: normwise relative difference < 1e-12."""
    d, extra = _mixed_scene(dim, 60 if dim == 2 else 90)
    kw = _kw(dim, None, grid=16, dt=2e-3)
    del kw["material"]
    states = []
    for step in (torchmpm.mpm_step, reference.mpm_step):
        s = tuple(d[k] for k in STATE)
        Jp = extra["Jp"]
        for _ in range(30):
            *s, Jp = step(*s, **{k: d[k] for k in PARAMS}, **kw, **{**extra, "Jp": Jp})
        states.append((*s, Jp))
    for name, a, b in zip(STATE + ("Jp",), *states):
        assert float((a - b).norm() / b.norm()) < 1e-12, name
    # The viscosity changed the motion (beyond the tolerance above).
    undamped = _rollout_without_viscosity(d, extra, kw)
    assert float((states[1][1] - undamped[1]).norm() / undamped[1].norm()) > 1e-6


def _rollout_without_viscosity(d, extra, kw):
    s = tuple(d[k] for k in STATE)
    Jp = extra["Jp"]
    for _ in range(30):
        *s, Jp = reference.mpm_step(*s, **{k: d[k] for k in PARAMS[:4]}, **kw, **{**extra, "Jp": Jp})
    return s


@pytest.mark.parametrize("material", ["neo_hookean", "fluid", "von_mises"])
def test_none_is_bitwise_the_step_without_it_and_zeros_agree_to_rounding(material):
    d = _scene(3, N=40, B=2, seed=4)
    kw = _kw(3, material)
    if material == "von_mises":
        kw["yield_stress"] = 0.5
    params = {k: d[k] for k in PARAMS[:4]}
    runs = {}
    cases = (("absent", {}), ("none", {"viscosity": None}), ("zeros", {"viscosity": torch.zeros(40, dtype=f64)}),
             ("zero", {"viscosity": 0.0}))
    for name, extra in cases:
        leaves = {k: t.clone().requires_grad_() for k, t in d.items() if k != "viscosity"}
        out = torchmpm.mpm_step(*(leaves[k] for k in STATE), **{k: leaves[k] for k in params}, **kw, **extra)
        loss = sum((o * (1.0 + torch.arange(o.numel(), dtype=f64).reshape(o.shape).sin())).sum() for o in out)
        runs[name] = [t.detach() for t in out] + list(torch.autograd.grad(loss, list(leaves.values())))
    assert all(torch.equal(a, b) for a, b in zip(runs["absent"], runs["none"]))
    for other in ("zeros", "zero"):
        for a, b in zip(runs[other], runs["absent"]):
            assert float((a - b).abs().max()) <= 1e-14 * float(b.abs().max()), other
    ref = reference.mpm_step(*(d[k] for k in STATE), **params, **kw)
    ref0 = reference.mpm_step(*(d[k] for k in STATE), **params, **kw, viscosity=0.0)
    assert all(float((a - b).abs().max()) <= 1e-14 * float(b.abs().max()) for a, b in zip(ref0, ref))


@pytest.mark.parametrize("material", ["fixed_corotated", "sand"])
def test_bitwise_across_thread_counts(material):
    d = _scene(3, N=3000, B=2, seed=5)
    d["x"] = 0.2 + 0.6 * torch.rand(2, 3000, 3, generator=torch.Generator().manual_seed(6), dtype=f64)
    kw = _kw(3, material, grid=24, dt=2e-4)

    def run():
        leaves = {k: t.clone().requires_grad_() for k, t in d.items()}
        out = _rollout(torchmpm.mpm_step, leaves, kw, 2)
        loss = sum((o * o).sum() for o in out)
        return list(out) + list(torch.autograd.grad(loss, list(leaves.values())))

    runs = across_thread_counts(run)
    for r in runs[1:]:
        assert all(torch.equal(a, b) for a, b in zip(runs[0], r))


@pytest.mark.parametrize("step", [torchmpm.mpm_step, reference.mpm_step])
def test_bad_viscosity_raises_naming_it(step):
    d = _scene(2, N=6, B=2)
    kw = _kw(2, "neo_hookean")
    args = (*(d[k] for k in STATE),)
    params = {k: d[k] for k in PARAMS[:4]}
    bad = torch.full((6,), 0.1, dtype=f64)
    bad[4] = -1.0
    with pytest.raises(ValueError, match=r"viscosity must be finite and >= 0.*1 particle\(s\).*-1.0 at particle 4"):
        step(*args, **params, **kw, viscosity=bad)
    nan = torch.full((2, 6), 0.1, dtype=f64)
    nan[1, 2] = float("nan")
    with pytest.raises(ValueError, match=r"viscosity must be finite.*particle 2 of batch 1"):
        step(*args, **params, **kw, viscosity=nan)
    with pytest.raises(ValueError, match="viscosity must be finite and >= 0"):
        step(*args, **params, **kw, viscosity=-0.5)
    with pytest.raises(ValueError, match=r"viscosity must have shape \[6\] or \[2, 6\]"):
        step(*args, **params, **kw, viscosity=torch.ones(5, dtype=f64))
    with pytest.raises(TypeError, match="viscosity has dtype torch.float32"):
        step(*args, **params, **kw, viscosity=torch.ones(6))


def test_prepared_step_is_bitwise_mpm_step():
    d = _scene(2, N=30, B=2, seed=7)
    kw = _kw(2, "fluid")
    results = []
    for prepared in (False, True):
        leaves = {k: t.clone().requires_grad_() for k, t in d.items()}
        params = {k: leaves[k] for k in PARAMS}
        s = tuple(leaves[k] for k in STATE)
        if prepared:
            step = torchmpm.step.prepare_step(*s, **params, **kw)
            assert step.open_loop_args() is None  # the fused rollout takes no viscosity
            for _ in range(3):
                s = step(*s)
        else:
            for _ in range(3):
                s = torchmpm.mpm_step(*s, **params, **kw)
        loss = sum((o * o).sum() for o in s)
        results.append(list(s) + list(torch.autograd.grad(loss, list(leaves.values()))))
    assert all(torch.equal(a, b) for a, b in zip(*results))


def test_stability_check_combines_the_terms_and_names_the_viscosity():
    N, dx = 10, 0.01
    kw = dict(mass=torch.full((N,), 1e-4, dtype=f64), volume=torch.full((N,), 1e-4, dtype=f64),
              mu=torch.full((N,), 10.0, dtype=f64), lam=torch.full((N,), 10.0, dtype=f64))
    c = math.sqrt(30.0)
    eta = torch.zeros(N, dtype=f64)
    # eta = 0: the elastic criterion.
    assert physics.max_stable_dt(dx=dx, **kw, viscosity=eta, dim=2) == pytest.approx(dx / c, rel=1e-12)
    eta[3] = 1.0
    rate = c / dx + 4 * 3 * 1.0 / (1.0 * dx * dx)
    dt_max = physics.max_stable_dt(dx=dx, **kw, viscosity=eta, dim=3)
    assert dt_max == pytest.approx(1.0 / rate, rel=1e-12)
    physics.check_stability(dt=dt_max, dx=dx, **kw, viscosity=eta, dim=3)  # the limit itself passes
    with pytest.raises(ValueError, match=r"mostly the viscosity: its term 4 dim dt eta / \(rho dx\^2\) is the larger"):
        physics.check_stability(dt=1.01 * dt_max, dx=dx, **kw, viscosity=eta, dim=3)
    # Both terms count: each alone passes at this dt, together they do not.
    dt = 0.6 * dx / c
    small = torch.full((N,), 0.5 * dx * dx / (8 * dt), dtype=f64)  # the viscous term alone: 0.5 cells per step
    physics.check_stability(dt=dt, dx=dx, **kw)
    physics.check_stability(dt=dt, dx=dx, **{**kw, "mu": 0.0 * kw["mu"], "lam": 0.0 * kw["lam"]}, viscosity=small,
                            dim=2)
    with pytest.raises(ValueError, match=r"viscosity adds 4 dim dt eta / \(rho dx\^2\) = 0.5.*mostly the wave speed"):
        physics.check_stability(dt=dt, dx=dx, **kw, viscosity=small, dim=2)
    with pytest.raises(ValueError, match="dim must be 2 or 3 where a viscosity is given"):
        physics.check_stability(dt=dt, dx=dx, **kw, viscosity=small)


def _simulator(**extra):
    from torchmpm import Grid, Simulator

    g = torch.Generator().manual_seed(0)
    pos = 0.4 + 0.2 * torch.rand(40, 2, generator=g, dtype=f64)
    group = (torch.arange(40) % 2).long()
    return Simulator(pos, grid=Grid(1 / 16, 16), dt=1e-3, E=30.0, nu=0.3, density=1.0, group=group,
                     fibers=torch.tensor([[1.0, 0.0], [0.0, 1.0]]), dtype=f64, **extra)


def test_simulator_passes_the_viscosity_and_learns_it_from_zero():
    sim = _simulator(viscosity=0.0)
    p = sim.make_parameter("viscosity")
    state = sim.initial_state(2)
    state = type(state)(state.x, state.v + 0.3, torch.randn(state.C.shape, dtype=f64,
                                                            generator=torch.Generator().manual_seed(1)), state.F)
    final = sim.rollout(state, 5).state
    loss = final.v.square().sum()
    (g,) = torch.autograd.grad(loss, p)
    assert float(g.abs().max()) > 0
    # The same steps by hand with the stored viscosity.
    s = tuple(state)[:4]
    kw = dict(sim.step_kwargs(), **sim.scene_kwargs())
    for _ in range(5):
        s = torchmpm.mpm_step(*s, **kw, viscosity=torch.zeros(40, dtype=f64))
    assert all(torch.equal(a, b) for a, b in zip(final.fields()[:4], s))
    with torch.no_grad():
        p.fill_(0.01)
    damped = sim.rollout(state, 5).state
    assert float((damped.v - final.v).detach().abs().max()) > 0
    with pytest.raises(ValueError, match="viscosity must lie in the bounds"):
        _simulator(viscosity=-1.0)


def test_simulator_stability_check_names_the_viscosity():
    with pytest.raises(ValueError, match="mostly the viscosity"):
        _simulator(viscosity=1.0)


@pytest.mark.parametrize("viscosity", [None, 0.005])
def test_open_loop_rollout_is_fused_only_without_a_viscosity(viscosity, monkeypatch):
    """The fused open-loop op takes no viscosity: with one, the Simulator steps one by one (same result)."""
    import torchmpm.simulator.simulator as simulator_module
    from torchmpm.controllers import ActuationTable
    from torchmpm.simulator import open_loop

    fused = []
    real = open_loop.fused_rollout
    monkeypatch.setattr(simulator_module, "fused_rollout", lambda *a, **k: fused.append(real(*a, **k)) or fused[-1])
    sim = _simulator(**({} if viscosity is None else {"viscosity": viscosity}))
    init = 0.5 * torch.randn(4, sim.n_actuators, generator=torch.Generator().manual_seed(2), dtype=f64)
    ctrl = ActuationTable(4, sim.n_actuators, init=init, dtype=f64)
    with torch.no_grad():
        final = sim.rollout(sim.initial_state(1), 4, ctrl).state
    assert sum(f is not None for f in fused) == (1 if viscosity is None else 0)
    s = tuple(sim.initial_state(1))[:4]
    kw = dict(sim.step_kwargs(), **sim.scene_kwargs(), **sim.viscosity_kwargs())
    with torch.no_grad():
        for t in range(4):
            S = sim.actuation_stress(ctrl(t, torch.zeros(1, 0, dtype=f64)))
            s = torchmpm.mpm_step(*s, **kw, actuation=S)
    assert all(torch.equal(a, b) for a, b in zip(final.fields()[:4], s))
    if viscosity is not None:  # asked directly, the fused rollout refuses
        prepared = torchmpm.step.prepare_step(*s, **kw)
        with pytest.raises(ValueError, match="takes no viscosity"):
            open_loop.fused_rollout(prepared, sim.initial_state(1), lambda: None, sim.act_channel, sim.act_basis,
                                    1.0)


def _benchmark_module(name):
    spec = importlib.util.spec_from_file_location(name, os.path.join(HERE, "..", "benchmarks", f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _shear_wave_module():
    return _benchmark_module("shear_wave")


def test_standing_shear_wave_decays_as_the_closed_form():
    """R = 64: damped over undamped amplitude at the first two peaks within 3% of exp(-eta k^2 t / (2 rho))."""
    r = _shear_wave_module().shear_wave(64)
    assert len(r["peaks"]) == 2
    for t, ratio, closed in r["peaks"]:
        assert 0.015 < t < 0.045
        assert ratio < 0.99  # it is damped at all
        assert abs(ratio / closed - 1) < 0.03, (t, ratio, closed)


def test_dropped_block_rebounds_less_and_rings_out_within_0_2_s_at_eta_0_15():
    """benchmarks/drop_rebound.py: the rebound falls with eta; the ringing in the flight after the bounce is
    below 5% of its first-cycle value 0.2 s after the impact at eta = 0.15, not at 0.1 nor undamped."""
    mod = _benchmark_module("drop_rebound")
    etas = (0.0, 0.1, 0.15)
    runs = [mod.drop(eta, 4000) for eta in etas]
    rebounds = [mod.rebound(com) for _, com, _ in runs]
    assert rebounds[0] > rebounds[1] > rebounds[2] > 0.05, rebounds
    rings = [mod.ringing(*run) for run in runs]
    assert all(r.in_flight for r in rings), rings  # the 0.2 s lie in the flight: free ringing
    assert rings[0].ratio > 0.5 and not rings[0].damped, rings[0].ratio
    assert not rings[1].damped, rings[1].ratio
    assert rings[2].damped and rings[2].ratio <= mod.LEVEL, rings[2].ratio


def test_viscosity_stops_the_creep_of_a_ringing_block_on_a_slope_that_holds():
    """benchmarks/incline_creep.py at c = 0.3, tan(theta) / c = 0.9 (about 30 s of CPU): undamped, the ringing ratchets
    the block down at more than 1e-3 per second over 0.2-1.2 s; at eta = 0.15 it creeps at most 1e-3."""
    mod = _benchmark_module("incline_creep")
    theta, dt = math.atan(0.9 * 0.3), 5e-5
    assert mod.stability_number(dt, 0.15) < 1.0
    creep = {eta: mod.measure(*mod.run(theta, 0.3, eta, dt, mod.T_SETTLE + mod.T_CREEP), dt)["creep"]
             for eta in (0.0, 0.15)}
    assert creep[0.0] > mod.TARGET, creep
    assert abs(creep[0.15]) <= mod.TARGET, creep
