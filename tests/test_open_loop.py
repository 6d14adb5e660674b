"""The fused open-loop rollout (torchmpm/simulator/open_loop.py) against the step-by-step loop.

Same kernels on the same inputs, so the final state and every gradient must be
bitwise equal; a float64 gradcheck proves its backward; the fused path must
be taken where it applies and left where it does not.
"""
import pytest
import torch

import torchmpm.simulator.open_loop as open_loop
from torchmpm.ops import open_loop_op
import torchmpm.simulator.simulator as simulator_module
from torchmpm.ops import extension
from torchmpm.controllers import ActuationTable, SinusoidController
from torchmpm.simulator import Simulator, State
from torchmpm.simulator import Grid

pytestmark = pytest.mark.skipif(not extension.available(), reason="needs the compiled CPU ops")

DX = 1.0 / 16


def block(dim: int, dtype: torch.dtype, n: int = 6) -> Simulator:
    """A block of n^dim particles (spacing dx/2) whose bottom layers are two actuator groups."""
    axes = [torch.arange(n)] * dim
    g = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim)
    pos = 0.3 + (g.double() + 0.5) * DX / 2
    group = torch.where(g[:, 1] < 2, (g[:, 0] >= n // 2).long(), torch.full_like(g[:, 0], -1))
    fibers = torch.zeros(dim, dtype=torch.float64)
    fibers[1] = 1.0
    return Simulator(pos, grid=Grid(DX, 16), dt=1e-3, E=200.0, nu=0.3, density=1.0, group=group, fibers=fibers,
                     strength=20.0, dtype=dtype, velocity=[0.2] + [-0.5] * (dim - 1))


def sine(sim: Simulator, dtype: torch.dtype, seed: int = 0) -> SinusoidController:
    return SinusoidController(sim.n_actuators, dt=sim.dt, init_scale=1.0, generator=torch.Generator().manual_seed(seed),
                              dtype=dtype)


class Counted:
    """Counts the fused rollouts actually run (fused_rollout returning a state)."""

    def __init__(self, monkeypatch, disable: bool = False) -> None:
        self.calls = 0
        real = open_loop.fused_rollout

        def wrapped(*args, **kwargs):
            if disable:
                return None
            out = real(*args, **kwargs)
            self.calls += out is not None
            return out

        monkeypatch.setattr(simulator_module, "fused_rollout", wrapped)


def rollout_and_grads(sim, ctrl, state, steps, monkeypatch, fused: bool):
    with monkeypatch.context() as m:
        count = Counted(m, disable=not fused)
        res = sim.rollout(state, steps, ctrl)
        x, v, C, F = res.state.fields()[:4]
        loss = (x[..., 0] ** 2).sum() + (v ** 2).mean() + C.sum() * 1e-3 + (F ** 2).sum() * 1e-3
        leaves = [p for p in list(ctrl.parameters()) + list(sim.parameters()) if p.requires_grad]
        leaves += [t for t in state.fields()[:4] if t.requires_grad]
        grads = torch.autograd.grad(loss, leaves)
    assert count.calls == (1 if fused else 0)
    return res.state, grads


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("batch", [1, 3])
def test_fused_equals_step_by_step_bitwise(dim, dtype, batch, monkeypatch):
    sim = block(dim, dtype)
    if batch == 1:  # with B > 1 a learnable [N] parameter is broadcast anew each step (general loop)
        sim.make_parameter("E")
        sim.make_parameter("density")
    ctrl = sine(sim, dtype)
    base = sim.initial_state(batch)
    state = State(base.x.clone().requires_grad_(), base.v.clone().requires_grad_(), base.C, base.F)
    fused_state, fused_grads = rollout_and_grads(sim, ctrl, state, 12, monkeypatch, fused=True)
    loop_state, loop_grads = rollout_and_grads(sim, ctrl, state, 12, monkeypatch, fused=False)
    for a, b in zip(fused_state.fields()[:4], loop_state.fields()[:4]):
        assert torch.equal(a, b)
    assert len(fused_grads) == (6 if batch == 1 else 4)  # controller weight and bias, (E, density,) x0, v0
    for a, b in zip(fused_grads, loop_grads):
        assert torch.equal(a, b)


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_fused_batch_on_torch_threads_equals_step_by_step_bitwise(threads, monkeypatch):
    # B >= threads: each element's whole rollout on one thread of torch's team (3 threads:
    # more than this machine's cores), or all on the calling thread with one.
    sim = block(2, torch.float32)
    ctrl = sine(sim, torch.float32)
    base = sim.initial_state(4, velocity=torch.tensor([[0.1, 0.0]]) * torch.arange(4.0).view(4, 1, 1))
    state = State(base.x.clone().requires_grad_(), base.v, base.C, base.F)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(threads)
        fused_state, fused_grads = rollout_and_grads(sim, ctrl, state, 10, monkeypatch, fused=True)
    finally:
        torch.set_num_threads(before)
    loop_state, loop_grads = rollout_and_grads(sim, ctrl, state, 10, monkeypatch, fused=False)
    for a, b in zip(list(fused_state.fields()[:4]) + list(fused_grads), list(loop_state.fields()[:4]) + list(loop_grads)):
        assert torch.equal(a, b)


def test_fused_table_controller_and_no_grad(monkeypatch):
    sim = block(2, torch.float64)
    init = torch.randn(20, sim.n_actuators, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    table = ActuationTable(20, sim.n_actuators, init=init, dtype=torch.float64)
    a, ga = rollout_and_grads(sim, table, sim.initial_state(2), 20, monkeypatch, fused=True)
    b, gb = rollout_and_grads(sim, table, sim.initial_state(2), 20, monkeypatch, fused=False)
    assert all(torch.equal(p, q) for p, q in zip(ga, gb))
    with torch.no_grad(), monkeypatch.context() as m:
        count = Counted(m)
        c = sim.rollout(None, 20, table).state
    assert count.calls == 1 and not c.x.requires_grad
    assert torch.equal(c.x[0], a.x[0])


def test_fused_gradcheck_float64():
    sim = block(2, torch.float64, n=4)
    base = sim.initial_state(1)
    table0 = torch.randn(5, 1, sim.n_actuators, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    channel, basis = sim.act_channel, sim.act_basis
    step = sim._step_function(base, sim.step_kwargs())
    params, scalars = step.open_loop_args()

    def run(table, x, v, mass, mu):
        plan = (channel, basis, float(sim.strength), tuple(scalars), True, 0)
        out = open_loop_op.OpenLoopRollout.apply(plan, table, x, v, base.C, base.F, mass, params[1], mu, params[3])
        return tuple(o.sum(-1) if o.dim() == 3 else o.flatten(-2).sum(-1) for o in out)

    inputs = (table0.requires_grad_(), base.x.clone().requires_grad_(), base.v.clone().requires_grad_(),
              params[0].clone().requires_grad_(), params[2].clone().requires_grad_())
    # eps well below the mass (about 4e-3 here) keeps the finite differences accurate.
    assert torch.autograd.gradcheck(run, inputs, eps=1e-7, atol=1e-6, rtol=1e-5)


def test_fused_double_backward_raises():
    sim = block(2, torch.float64, n=4)
    ctrl = sine(sim, torch.float64)
    x = sim.rollout(None, 4, ctrl).state.x
    (g,) = torch.autograd.grad(x.sum(), [ctrl.weight], create_graph=True)
    with pytest.raises(RuntimeError, match="fused open-loop rollout .* has no second derivative"):
        g.sum().backward()


@pytest.mark.parametrize("case", ["record", "callback", "checkpoint", "closed_loop", "pinned", "hook",
                                  "shared_parameter_batch", "basis_grad"])
def test_general_loop_where_the_fused_path_does_not_apply(case, monkeypatch):
    kw = {}
    sim = block(2, torch.float64, n=4)
    ctrl = sine(sim, torch.float64)
    if case == "record":
        kw["record"] = ("x",)
    elif case == "callback":
        kw["callback"] = lambda t, s: None
    elif case == "checkpoint":
        kw["checkpoint_every"] = 2
    elif case == "closed_loop":
        ctrl = lambda t, obs: torch.zeros(1, sim.n_actuators, dtype=torch.float64)  # noqa: E731
    elif case == "pinned":
        pos = sim.positions
        sim = Simulator(pos, grid=Grid(DX, 16), dt=1e-3, E=200.0, nu=0.3, density=1.0, group=sim.group,
                        fibers=torch.tensor([0.0, 1.0], dtype=torch.float64),
                        fixed=pos[:, 1] < pos[:, 1].min() + 1e-9, dtype=torch.float64)
        ctrl = sine(sim, torch.float64)
    elif case == "hook":
        ctrl.register_forward_hook(lambda *a: None)
    if case == "basis_grad":  # a learnable actuation basis: the fused node would drop its gradient
        sim.act_basis.requires_grad_()
    batch = 1
    if case == "shared_parameter_batch":  # one learnable [N] modulus over a batch of 2
        sim.make_parameter("E")
        batch = 2
    with monkeypatch.context() as m:
        count = Counted(m)
        sim.rollout(sim.initial_state(batch), 4, ctrl, **kw)
    assert count.calls == 0


def test_fused_rollout_checks_the_table(monkeypatch):
    sim = block(2, torch.float64, n=4)

    class Wrong(torch.nn.Module):  # an open-loop controller whose table has one channel too many
        uses_observation = False

        def forward(self, t, obs):
            return self.activation_table(t, 1, obs.shape[0])[0]

        def activation_table(self, t0, steps, batch_size):
            return torch.zeros(steps, batch_size, sim.n_actuators + 1, dtype=torch.float64)

    with pytest.raises(ValueError, match=r"output has shape \[1, 3\], expected \[1, 2\]"):
        sim.rollout(None, 3, Wrong())
    with pytest.raises(ValueError, match="steps must be an int >= 1"):
        sim.rollout(None, 0, sine(sim, torch.float64))


def _op_args(sim: Simulator, steps: int = 3):
    """The open_loop_rollout op's arguments for the block's rollout of ``steps`` steps."""
    base = sim.initial_state(1)
    step = sim._step_function(base, sim.step_kwargs())
    params, scalars = step.open_loop_args()
    table = torch.randn(steps, 1, sim.n_actuators, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    head = (table, sim.act_channel, sim.act_basis, float(sim.strength))
    return head, (base.x, base.v, base.C, base.F), tuple(params), tuple(scalars)


def test_rollout_op_equals_the_ops_it_loops_over():
    """The C++ loop against the same ops called step by step from Python: bitwise."""
    sim = block(2, torch.float64, n=4)
    (table, channel, basis, strength), state, params, scalars = _op_args(sim)
    ops = torch.ops.torchmpm
    out = ops.open_loop_rollout(table, channel, basis, strength, *state, *params, *scalars, True)
    assert len(out) == 4 + 4 * (table.shape[0] - 1)
    s = state
    for t in range(table.shape[0]):
        if t > 0:
            for kept, mine in zip(out[4 * t:4 * t + 4], s):
                assert torch.equal(kept, mine)
        S = ops.actuation_stress(table[t], channel, basis, strength)
        s = ops.mpm_step_forward(*s, *params, S, *scalars)[:4]
    for a, b in zip(out[:4], s):
        assert torch.equal(a, b)
    assert len(ops.open_loop_rollout(table, channel, basis, strength, *state, *params, *scalars, False)) == 4


def test_rollout_ops_reject_bad_arguments():
    sim = block(2, torch.float64, n=4)
    (table, channel, basis, strength), state, params, scalars = _op_args(sim)
    ops = torch.ops.torchmpm
    fwd = lambda tab: ops.open_loop_rollout(tab, channel, basis, strength, *state, *params, *scalars, True)  # noqa: E731
    with pytest.raises(ValueError, match=r"table must have shape \[T, B, n_actuators\] with T >= 1 and B = 1"):
        fwd(table[:, :, None])
    with pytest.raises(ValueError, match="table must have shape"):
        fwd(table[:0])
    with pytest.raises(TypeError, match="table has dtype Float but x has Double"):
        fwd(table.float())
    with pytest.raises(ValueError, match="table must be contiguous"):
        fwd(torch.randn(3, 1, 2 * sim.n_actuators, dtype=torch.float64)[:, :, ::2])
    states = list(ops.open_loop_rollout(table, channel, basis, strength, *state, *params, *scalars, True)[4:])
    states = list(state) + states
    grads = [torch.ones_like(s) for s in state]
    bwd = lambda st, needs: ops.open_loop_rollout_backward(  # noqa: E731
        *grads, table, channel, basis, strength, st, *params, *scalars, needs)
    assert len(bwd(states, [True] * 9)) == 9
    with pytest.raises(ValueError, match=r"states must hold 4 tensors \(x, v, C, F\) for each of the table's 3 steps, got 11"):
        bwd(states[:-1], [True] * 9)
    with pytest.raises(ValueError, match="needs_grad must have 9 entries"):
        bwd(states, [True] * 8)
    with pytest.raises(ValueError, match="states must hold 4 tensors per step, got none"):
        bwd([], [True] * 9)


def test_fused_batch_leaving_the_grid_raises_as_the_loop(monkeypatch):
    """A batch run element by element reports a particle outside the grid as the batch's steps do."""
    sim = block(2, torch.float64, n=4)
    ctrl = sine(sim, torch.float64)
    state = sim.initial_state(3)
    x = state.x.clone()
    x[1, 5] = torch.tensor([1.5, 0.5], dtype=torch.float64)  # element 1's sixth particle
    x[2, 7] = torch.tensor([0.5, -0.2], dtype=torch.float64)
    state = State(x, state.v, state.C, state.F)
    for t0 in (0, 5):
        messages = []
        for fused in (True, False):
            with monkeypatch.context() as m:
                Counted(m, disable=not fused)
                with pytest.raises(ValueError) as err:
                    sim.rollout(state, 4, ctrl, t0=t0)
                messages.append(str(err.value))
        assert messages[0].startswith(f"step {t0}: 2 particle(s) have a stencil outside the grid"), messages[0]
        assert "first: particle 5 of batch 1" in messages[0], messages[0]
        assert messages[0] == messages[1]
