"""The rollout's fast paths give bitwise what the general paths give (torch.equal), values and gradients.

Each fast path skips per-step host work and must not change a bit:

- ``torchmpm.ops.step_op.step_forward`` (a plain ``autograd.Function``) against the
  registered op ``torch.ops.torchmpm.mpm_step_forward`` (torch.library's autograd);
- ``torchmpm.step.prepare_step`` (arguments checked once per rollout) against
  :func:`torchmpm.mpm_step` (checked every step);
- an open-loop controller's ``activation_table`` (one call per rollout) against
  its ``forward`` called at every step;
- ``Simulator.rollout`` (all of the above) against its general path: a
  ``step_fn`` other than ``mpm_step`` and the controller called per step.
"""
import pytest
import torch

import torchmpm
from torchmpm.ops import step_op
from torchmpm.ops.actuation_op import actuation_stress
from torchmpm.actuation import pad_channels
from torchmpm.controllers import ActuationTable, ClosedLoopController, SinusoidController
from torchmpm.controllers import _phase_rows, _TanhLinearOverSteps
from torchmpm.materials import MATERIAL_IDS
from torchmpm.simulator import Simulator, State
from torchmpm.simulator.rollout import open_loop_rows, rollout
from torchmpm.step import prepare_step
from torchmpm.simulator import Grid
from helpers import random_inputs, step_kwargs

PARAMS = ("mass", "volume", "mu", "lam")


def _loss(out):
    return sum((o * torch.linspace(-1, 1, o.numel(), dtype=o.dtype).view(o.shape)).sum() for o in out)


def _assert_equal(got, want, what):
    for i, (g, w) in enumerate(zip(got, want)):
        assert (g is None) == (w is None), f"{what} {i}: one gradient is None"
        if g is not None:
            assert torch.equal(g, w), f"{what} {i} differs: max |diff| {float((g - w).abs().max()):.3g}"


@pytest.mark.parametrize("dim", [2, 3])
def test_step_forward_equals_registered_op(dim):
    inp = random_inputs(dim, N=12, lo=0.35, hi=0.6)
    kw = step_kwargs(dim, friction=0.5)
    B, N, _ = inp["x"].shape
    scalars = [kw["dx"], kw["dt"], [kw["grid_res"]] * dim, list(kw["gravity"]), kw["bound"], kw["friction"],
               MATERIAL_IDS[kw["material"]]]
    results = []
    for call in (torch.ops.torchmpm.mpm_step_forward, step_op.step_forward):
        leaves = {k: t.clone().requires_grad_() for k, t in inp.items()}
        per = [leaves[k].expand(B, N).contiguous() for k in PARAMS]
        out = call(leaves["x"], leaves["v"], leaves["C"], leaves["F"], *per, leaves["actuation"], *scalars)
        grads = torch.autograd.grad(_loss(out), list(leaves.values()))
        results.append((out, grads))
    _assert_equal(results[1][0], results[0][0], "output")
    _assert_equal(results[1][1], results[0][1], "gradient")
    # Without grad the fast path gives the same values and no graph.
    with torch.no_grad():
        out = step_op.step_forward(inp["x"], inp["v"], inp["C"], inp["F"],
                                   *[inp[k].expand(B, N).contiguous() for k in PARAMS], inp["actuation"], *scalars)
    _assert_equal(out, results[0][0], "no-grad output")
    assert all(o.grad_fn is None for o in out)


def test_step_forward_double_backward_raises():
    inp = random_inputs(2, N=8, lo=0.35, hi=0.6)
    x = inp["x"].clone().requires_grad_()
    out = torchmpm.mpm_step(x, inp["v"], inp["C"], inp["F"], mass=inp["mass"], volume=inp["volume"], mu=inp["mu"],
                            lam=inp["lam"], actuation=inp["actuation"], **step_kwargs(2))
    (g,) = torch.autograd.grad(_loss(out), x, create_graph=True)
    with pytest.raises(RuntimeError, match="no second derivative"):
        g.sum().backward()


@pytest.mark.parametrize("B", [1, 3])
def test_prepared_step_equals_mpm_step(B):
    """Five steps; per-particle parameters [N] and [B, N] that need gradients, and plain numbers."""
    dim = 2
    inp = random_inputs(dim, B=B, N=16, lo=0.4, hi=0.6, speed=0.3)
    kw = step_kwargs(dim, grid=16, dt=2e-3, friction=0.3)
    results = []
    for prepared in (False, True):
        x0 = inp["x"].clone().requires_grad_()
        mu = inp["mu"].clone().requires_grad_()                          # [N], needs a gradient
        lam = inp["lam"].expand(B, -1).clone().requires_grad_()          # [B, N], needs a gradient
        act = inp["actuation"].clone().requires_grad_()
        params = dict(mass=inp["mass"], volume=0.02, mu=mu, lam=lam)
        state = (x0, inp["v"], inp["C"], inp["F"])
        step = prepare_step(*state, **params, **kw) if prepared else None
        for t in range(5):
            S = act * (1 + t)
            state = step(*state, S) if prepared else torchmpm.mpm_step(*state, **params, actuation=S, **kw)
        results.append((state, torch.autograd.grad(_loss(state), [x0, mu, lam, act])))
    _assert_equal(results[1][0], results[0][0], "state")
    _assert_equal(results[1][1], results[0][1], "gradient")


@pytest.mark.parametrize("B", [1, 2])
def test_prepared_step_with_materials_equals_mpm_step(B):
    """Four steps of a scene with every model (ids per particle), a friction angle that needs a
    gradient, a fixed yield stress and snow's Jp carried from step to step."""
    dim = 2
    inp = random_inputs(dim, B=B, N=21, lo=0.4, hi=0.6, speed=0.3)
    kw = step_kwargs(dim, grid=16, dt=2e-3, friction=0.3)
    ids = torch.arange(21) % len(MATERIAL_IDS)
    kw["material"] = ids
    results = []
    for prepared in (False, True):
        x0 = inp["x"].clone().requires_grad_()
        phi = torch.full((21,), 30.0, dtype=torch.float64, requires_grad=True)
        Jp0 = torch.full((B, 21), 0.98, dtype=torch.float64, requires_grad=True)
        params = dict(mass=inp["mass"], volume=0.02, mu=inp["mu"], lam=inp["lam"], friction_angle=phi,
                      yield_stress=0.5)
        state, Jp = (x0, inp["v"], inp["C"], inp["F"]), Jp0
        step = prepare_step(*state, **params, Jp=Jp0, **kw) if prepared else None
        for _ in range(4):
            out = step(*state, Jp=Jp) if prepared else torchmpm.mpm_step(*state, **params, Jp=Jp, **kw)
            state, Jp = out[:4], out[4]
        results.append((state + (Jp,), torch.autograd.grad(_loss(state + (Jp,)), [x0, phi, Jp0])))
    _assert_equal(results[1][0], results[0][0], "state")
    _assert_equal(results[1][1], results[0][1], "gradient")
    with pytest.raises(ValueError, match="Jp is required"):
        step(*state)


def test_prepare_step_checks_arguments_as_mpm_step():
    inp = random_inputs(2, N=8)
    kw = step_kwargs(2)
    state = (inp["x"], inp["v"], inp["C"], inp["F"])
    with pytest.raises(ValueError, match=r"mu must have shape \[8\] or \[2, 8\]"):
        prepare_step(*state, mass=inp["mass"], volume=inp["volume"], mu=inp["mu"][:5], lam=inp["lam"], **kw)
    with pytest.raises(ValueError, match=r"C must have shape \[2, 8, 2, 2\]"):
        prepare_step(inp["x"], inp["v"], inp["C"][:, :4], inp["F"], mass=inp["mass"], volume=inp["volume"],
                     mu=inp["mu"], lam=inp["lam"], **kw)
    with pytest.raises(ValueError, match="dt must be a finite number > 0"):
        prepare_step(*state, mass=inp["mass"], volume=inp["volume"], mu=inp["mu"], lam=inp["lam"],
                     **dict(kw, dt=-1.0))
    step = prepare_step(*state, mass=inp["mass"], volume=inp["volume"], mu=inp["mu"], lam=inp["lam"], **kw)
    with pytest.raises(RuntimeError, match="actuation must have shape"):  # the kernels' own check
        step(*state, inp["actuation"][:, :3])


# ---------------------------------------------------------------- open-loop tables

def _controllers(dtype, B):
    gen = torch.Generator().manual_seed(3)
    return {
        "sinusoid": SinusoidController(3, dt=1e-3, n_sin=4, init_scale=0.7, generator=gen, dtype=dtype),
        "table": ActuationTable(40, 3, init=torch.randn(40, 3, generator=gen, dtype=dtype), dtype=dtype),
        "table_squash_per_batch": ActuationTable(40, 3, batch_size=B, init=torch.randn(40, B, 3, generator=gen,
                                                                                     dtype=dtype),
                                                 squash=True, dtype=dtype),
    }


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("B", [1, 2])
def test_activation_table_rows_equal_forward(dtype, B):
    obs = torch.zeros(B, 0, dtype=dtype)
    for name, ctrl in _controllers(dtype, B).items():
        table = ctrl.activation_table(5, 30, B)
        assert table.shape == (30, B, 3)
        for t in range(5, 35):
            assert torch.equal(table[t - 5], ctrl(t, obs)), f"{name}: row {t}"


def _block(dtype):
    """A small 2D block whose bottom rows are three actuator groups, and a fixed particle."""
    g = torch.stack(torch.meshgrid(torch.arange(9), torch.arange(5), indexing="ij"), -1).reshape(-1, 2)
    pos = (torch.tensor([0.35, 0.25], dtype=torch.float64) + (g.double() + 0.5) / 32).to(dtype)
    group = torch.where(g[:, 1] < 2, g[:, 0] // 3, torch.full_like(g[:, 0], -1))
    fibers = torch.tensor([[0.0, 1.0], [0.6, 0.8], [1.0, 0.0]])
    fixed = torch.zeros(pos.shape[0], dtype=torch.bool)
    fixed[-1] = True
    return Simulator(pos, grid=Grid(1 / 16, 16), dt=2e-3, E=80.0, nu=0.3, density=1.0, velocity=[0.2, -0.5],
                     group=group, fibers=fibers, strength=30.0, fixed=fixed, parameters=("E", "velocity"),
                     dtype=dtype)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("checkpoint_every", [None, 4])
def test_rollout_with_a_table_equals_per_step_calls(dtype, checkpoint_every):
    """The generic rollout loop: the controller's table against the same controller called at every step."""
    sim = _block(dtype)
    B, steps = 2, 11
    for name, ctrl in _controllers(dtype, B).items():
        results = []
        for per_step in (True, False):
            driver = (lambda t, obs: ctrl(t, obs)) if per_step else ctrl
            assert (open_loop_rows(driver, 0, steps, B) is None) == per_step
            state = sim.initial_state(B)
            res = sim.rollout(state, steps, driver, record=("activation",), checkpoint_every=checkpoint_every)
            loss = _loss(res.state) + res.activations.square().sum()
            leaves = [sim.raw_E, sim.raw_velocity, *ctrl.parameters()]
            results.append((tuple(res.state) + (res.activations,), torch.autograd.grad(loss, leaves)))
        _assert_equal(results[1][0], results[0][0], f"{name}: state/activations")
        _assert_equal(results[1][1], results[0][1], f"{name}: gradient")


@pytest.mark.parametrize("B", [1, 2])
def test_simulator_rollout_equals_its_general_path(B):
    """Simulator.rollout (prepared step, table) against the general path: mpm_step and forward every step."""
    sim = _block(torch.float32)
    ctrl = SinusoidController(sim.n_actuators, dt=sim.dt, init_scale=0.8, generator=torch.Generator().manual_seed(5))
    leaves = [sim.raw_E, sim.raw_velocity, ctrl.weight, ctrl.bias]
    steps = 12
    res = sim.rollout(sim.initial_state(B), steps, ctrl)
    g_fast = torch.autograd.grad(_loss(res.state), leaves)
    sim.step_fn = lambda *args, **kwargs: torchmpm.mpm_step(*args, **kwargs)  # not mpm_step itself: not prepared
    general = sim.rollout(sim.initial_state(B), steps, lambda t, obs: ctrl(t, obs))
    g_general = torch.autograd.grad(_loss(general.state), leaves)
    _assert_equal(tuple(res.state), tuple(general.state), "state")
    _assert_equal(g_fast, g_general, "gradient")
    # A hand loop of Simulator.step: the same states and controller gradients (E's differ in the last
    # bits: each step call rebuilds the Lame parameters from E, where a rollout builds them once).
    s = sim.initial_state(B)
    for t in range(steps):
        s = sim.step(s, ctrl(t, s.x.new_zeros(B, 0)))
    g_hand = torch.autograd.grad(_loss(s), leaves[2:])
    _assert_equal(tuple(s), tuple(res.state), "hand-loop state")
    _assert_equal(g_hand, g_fast[2:], "hand-loop controller gradient")


def test_open_loop_rows_only_for_tables_that_match_forward():
    sine = SinusoidController(2, dt=1e-3)
    assert len(open_loop_rows(sine, 3, 7, 2)) == 7
    assert open_loop_rows(None, 0, 7, 2) is None
    assert open_loop_rows(ClosedLoopController(4, 2), 0, 7, 2) is None  # closed loop: per step

    class Doubled(SinusoidController):  # overrides forward only: its table would be wrong
        def forward(self, t, obs):
            return 2 * super().forward(t, obs)

    assert open_loop_rows(Doubled(2, dt=1e-3), 0, 7, 2) is None
    hooked = SinusoidController(2, dt=1e-3)
    hooked.register_forward_hook(lambda module, args, out: None)
    assert open_loop_rows(hooked, 0, 7, 2) is None

    class Broken(ActuationTable):
        def activation_table(self, t0, steps, batch_size):
            return super().activation_table(t0, steps, batch_size)[:-1]

        def forward(self, t, obs):
            return super().forward(t, obs)

    with pytest.raises(ValueError, match=r"must return a tensor of shape \[7, 2, n_actuators\], got \[6, 2, 2\]"):
        rollout(lambda t, s, a: s, State(torch.zeros(2, 3, 2), torch.zeros(2, 3, 2), torch.zeros(2, 3, 2, 2),
                                         torch.zeros(2, 3, 2, 2)), 7, controller=Broken(10, 2))


def test_sinusoid_table_gradcheck():
    """The table's hand-written backward (and its own derivative) against finite differences, float64."""
    ctrl = SinusoidController(3, dt=0.05, n_sin=4, dtype=torch.float64)
    z = _phase_rows(ctrl, 2, 6, torch.float64, torch.device("cpu")).unsqueeze(1).expand(6, 2, 4)
    gen = torch.Generator().manual_seed(2)
    w = torch.randn(3, 4, generator=gen, dtype=torch.float64).requires_grad_()
    b = torch.randn(3, generator=gen, dtype=torch.float64).requires_grad_()
    table = lambda w, b: _TanhLinearOverSteps.apply(z, w, b)  # noqa: E731
    assert torch.autograd.gradcheck(table, (w, b))
    assert torch.autograd.gradgradcheck(table, (w, b))


def test_one_slot_actuation_equals_the_general_sum():
    """The one-slot product path against the slot-sum path (a second, unused slot): same values, close gradients."""
    gen = torch.Generator().manual_seed(4)
    N, n_act = 30, 3
    channel = torch.randint(-1, n_act, (N, 1), generator=gen)
    basis = torch.randn(N, 1, 2, 2, generator=gen, dtype=torch.float64)
    two_ch = torch.cat((channel, torch.full((N, 1), -1)), 1)
    two_basis = torch.cat((basis, torch.randn(N, 1, 2, 2, generator=gen, dtype=torch.float64)), 1)
    a1 = torch.randn(2, n_act, generator=gen, dtype=torch.float64, requires_grad=True)
    a2 = a1.detach().clone().requires_grad_()
    one = actuation_stress(a1, pad_channels(channel, n_act), basis, 2.5)
    two = actuation_stress(a2, pad_channels(two_ch, n_act), two_basis, 2.5)
    assert torch.equal(one, two)
    g = torch.randn(one.shape, generator=gen, dtype=torch.float64)
    one.backward(g)
    two.backward(g)
    torch.testing.assert_close(a1.grad, a2.grad, rtol=1e-13, atol=1e-14)
