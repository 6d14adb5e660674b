"""Multi-field contact (docs/physics.md, "Multi-field contact") in the reference step, and its
physics in the kernels too (``step``: the reference or :func:`torchmpm.mpm_step`).

Checked here: one field is the single-field step bitwise; input validation; momentum is
conserved to rounding in a collision without gravity or walls; sticky bodies that collide
separate again; float64 gradcheck through three steps of sliding contact with respect to the
particle velocities and the pair friction coefficient; and the physics: an elastic block on an
elastic slab under tilted gravity slides with ``g (sin - c cos)`` within 2% and holds when
``tan < c``, and a block dropped onto the slab comes to rest within half a cell of touching
(one field: about a cell). The kernels against the reference, number by number:
tests/test_multi_field_kernels.py.
"""
import math

import pytest
import torch

import torchmpm
from torchmpm import reference

f64 = torch.float64


def _reference_step(*args, **kwargs):
    """The reference step on one thread: its many small tensor operations run several times faster so
    on the 2-core test machines than split over threads."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return reference.mpm_step(*args, **kwargs)
    finally:
        torch.set_num_threads(threads)


#: The steps the physics checks run on: the reference, and the kernels where they are built.
STEPS = [pytest.param(_reference_step, id="reference"),
         pytest.param(torchmpm.mpm_step, id="kernels",
                      marks=pytest.mark.skipif(not torchmpm.available(), reason="needs the compiled extension"))]


def lattice(lo, hi, h):
    """Points at the centres of a lattice of spacing ``h`` filling the box [lo, hi]."""
    axes = [torch.arange(a + h / 2, b - 1e-12, h, dtype=f64) for a, b in zip(lo, hi)]
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(lo))


def bodies(boxes, h, E, nu=0.3, velocities=None):
    """Particles of unit density filling each box (2 per cell per axis when ``h = dx / 2``), one field per box."""
    pts = [lattice(lo, hi, h) for lo, hi in boxes]
    x = torch.cat(pts).unsqueeze(0)
    N = x.shape[1]
    field = torch.cat([torch.full((len(p),), k, dtype=torch.long) for k, p in enumerate(pts)])
    v = torch.zeros_like(x)
    if velocities is not None:
        v[0] = torch.tensor(velocities, dtype=f64)[field]
    eye = torch.eye(2, dtype=f64)
    state = (x, v, torch.zeros(1, N, 2, 2, dtype=f64), eye.expand(1, N, 2, 2).clone())
    mu, lam = E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))
    params = dict(mass=torch.full((N,), h * h, dtype=f64), volume=torch.full((N,), h * h, dtype=f64), mu=mu, lam=lam)
    return state, params, field


def nearest_gap(x, field, h):
    """Distance between the nearest particles of fields 0 and 1, less one particle spacing ``h``."""
    return (torch.cdist(x[field == 0], x[field == 1]).min() - h).item()


def test_one_field_is_the_single_field_step_bitwise():
    g = torch.Generator().manual_seed(1)
    B, N = 2, 40
    x = 0.3 + 0.4 * torch.rand(B, N, 2, generator=g, dtype=f64)
    v = torch.randn(B, N, 2, generator=g, dtype=f64)
    C = 0.5 * torch.randn(B, N, 2, 2, generator=g, dtype=f64)
    F = torch.eye(2, dtype=f64) + 0.1 * torch.randn(B, N, 2, 2, generator=g, dtype=f64)
    kw = dict(mass=0.5 + torch.rand(N, generator=g, dtype=f64), volume=1.0, mu=3.0, lam=4.0, dx=1 / 16, dt=1e-3,
              grid_res=16, gravity=(0.0, -9.8), bound=3, friction=0.4)
    a = reference.mpm_step(x, v, C, F, **kw)
    b = reference.mpm_step(x, v, C, F, **kw, field=torch.zeros(N, dtype=torch.long), field_friction=0.7)
    assert all(torch.equal(p, q) for p, q in zip(a, b))


@pytest.mark.parametrize("kwargs, match", [
    (dict(field=torch.zeros(5)), "integer tensor"),
    (dict(field=torch.zeros(4, dtype=torch.long)), r"field must have shape \[5\] or \[1, 5\]"),
    (dict(field=-torch.ones(5, dtype=torch.long)), "indices >= 0"),
    (dict(field=torch.ones(5, dtype=torch.long), field_friction=torch.zeros(1, 1, dtype=f64)), "must be < 1"),
    (dict(field=torch.ones(5, dtype=torch.long), field_friction=-1.0), ">= 0"),
    (dict(field=torch.ones(5, dtype=torch.long), field_friction=torch.tensor([[0, 1], [2, 0]], dtype=f64)),
     "symmetric"),
    (dict(field=torch.ones(5, dtype=torch.long), field_friction=torch.zeros(3, dtype=f64)), r"\[K, K\]"),
    (dict(field_friction=0.3), "need field"),
    (dict(field=torch.ones(5, dtype=torch.long), field_contact_distance=-1.0), "field_contact_distance"),
])
def test_bad_field_arguments_are_refused_naming_them(kwargs, match):
    x = 0.5 + 0.01 * torch.arange(10, dtype=f64).view(1, 5, 2)
    state = (x, torch.zeros_like(x), torch.zeros(1, 5, 2, 2, dtype=f64), torch.eye(2, dtype=f64).expand(1, 5, 2, 2))
    with pytest.raises((ValueError, TypeError), match=match):
        reference.mpm_step(*state, mass=1.0, volume=1.0, mu=1.0, lam=1.0, dx=1 / 16, dt=1e-3, grid_res=16,
                           gravity=(0.0, 0.0), **kwargs)


def _collision(step, c, steps):
    dx, h = 1 / 32, 1 / 64
    state, params, field = bodies([((0.2, 0.4), (0.4, 0.6)), ((0.45, 0.4), (0.65, 0.6))], h, E=100.0,
                                  velocities=[[1.0, 0.2], [-1.0, -0.2]])
    kw = dict(dx=dx, dt=1e-3, grid_res=32, gravity=(0.0, 0.0), bound=3, field=field, field_friction=c)
    out = [state]
    for _ in range(steps):
        state = step(*state, **params, **kw)
        out.append(state)
    return out, params, field, h


@pytest.mark.parametrize("step", STEPS)
def test_momentum_is_conserved_in_a_collision(step):
    out, params, field, _ = _collision(step, 0.5, 60)
    m = params["mass"].view(1, -1, 1)
    p0 = (m * out[0][1]).sum(1)
    for st in out[1:]:
        assert torch.allclose((m * st[1]).sum(1), p0, rtol=0, atol=1e-15)
    # the fields did exchange momentum: the left body bounced back
    assert (m[:, field == 0] * out[-1][1][:, field == 0]).sum(1)[0, 0] < 0


@pytest.mark.parametrize("step", STEPS)
def test_sticky_bodies_that_collide_separate_again(step):
    out, params, field, h = _collision(step, float("inf"), 120)
    gaps = [nearest_gap(st[0][0], field, h) for st in out]
    contact = min(range(len(gaps)), key=gaps.__getitem__)
    assert gaps[contact] < 0.25 / 32  # they met
    vx = [st[1][0, field == k, 0].mean().item() for st in (out[-1],) for k in (0, 1)]
    assert vx[0] < -0.1 and vx[1] > 0.1  # and rebounded, moving apart
    assert gaps[-1] > gaps[contact] + 1 / 32 and gaps[-1] > gaps[-10]  # the gap grows after separation


def test_gradcheck_through_three_steps_of_sliding_contact():
    dx, h = 1 / 16, 1 / 32
    state, params, field = bodies([((0.3, 0.3), (0.6, 0.4)), ((0.35, 0.4), (0.55, 0.5))], h, E=20.0,
                                  velocities=[[0.0, 0.0], [1.0, -0.5]])
    x, v, C, F = state
    kw = dict(dx=dx, dt=2e-3, grid_res=16, gravity=(0.0, -9.8), bound=3, field=field)

    def f(v, c):
        st = (x, v, C, F)
        for _ in range(3):
            st = reference.mpm_step(*st, **params, **kw, field_friction=c)
        return st[0], st[1]

    v = v.clone().requires_grad_(True)
    c = torch.tensor(0.4, dtype=f64, requires_grad=True)
    _, gc = torch.autograd.grad(f(v, c)[1][0, field == 1].sum(), (v, c))
    assert abs(gc.item()) > 1e-3  # the friction acts: its gradient is not zero
    assert torch.autograd.gradcheck(f, (v, c), eps=1e-6, atol=1e-6, rtol=1e-5)


def _incline(step, theta_deg, c, steps, every=20):
    """An elastic block (0.2 x 0.08) resting on an elastic slab clamped to the floor, gravity tilted by theta."""
    dx, h = 1 / 64, 1 / 128
    state, params, field = bodies([((0.1, 0.016), (0.9, 0.15)), ((0.3, 0.15), (0.5, 0.23))], h, E=1e4)
    th = math.radians(theta_deg)
    kw = dict(dx=dx, dt=1e-4, grid_res=64, bound=3, friction=float("inf"), viscosity=0.05,
              gravity=(9.8 * math.sin(th), -9.8 * math.cos(th)), field=field, field_friction=c)
    t, vx = [], []
    for n in range(steps):
        state = step(*state, **params, **kw)
        if (n + 1) % every == 0:
            t.append((n + 1) * kw["dt"])
            vx.append(state[1][0, field == 1, 0].mean().item())
    return torch.tensor(t, dtype=f64), torch.tensor(vx, dtype=f64)


def _slope(t, y):
    tm, ym = t.mean(), y.mean()
    return (((t - tm) * (y - ym)).sum() / ((t - tm) ** 2).sum()).item()


@pytest.mark.parametrize("step", STEPS)
def test_block_slides_down_the_slab_with_the_coulomb_law(step):
    theta, c = 30.0, 0.3
    t, vx = _incline(step, theta, c, 1000)
    law = 9.8 * (math.sin(math.radians(theta)) - c * math.cos(math.radians(theta)))
    a = _slope(t[t >= 0.05], vx[t >= 0.05])
    assert abs(a / law - 1) < 0.02, (a, law)


@pytest.mark.parametrize("step", STEPS)
def test_block_holds_on_the_slab_when_tan_is_below_c(step):
    t, vx = _incline(step, 15.0, 0.5, 500)
    # frictionless it would be moving at g sin(15) t = 1.27 m/s by now
    assert vx[t >= 0.02].abs().max() < 0.01, vx


@pytest.mark.parametrize("step", STEPS)
def test_dropped_block_rests_within_half_a_cell_of_touching(step):
    dx, h = 1 / 64, 1 / 128
    boxes = [((0.1, 0.016), (0.9, 0.15)), ((0.3, 0.15 + dx), (0.5, 0.23 + dx))]  # a cell of air between them
    state, params, field = bodies(boxes, h, E=1e4)
    kw = dict(dx=dx, dt=1e-4, grid_res=64, bound=3, friction=float("inf"), viscosity=0.1, gravity=(0.0, -9.8))
    one = state
    for _ in range(300):
        one = step(*one, **params, **kw)
    gap_one = nearest_gap(one[0][0], field, h) / dx
    gaps = []
    for n in range(1000):
        state = step(*state, **params, **kw, field=field, field_friction=0.3)
        if n >= 500 and n % 20 == 0:
            gaps.append(nearest_gap(state[0][0], field, h) / dx)
    mean_gap = sum(gaps) / len(gaps)
    assert gap_one > 0.9  # one field: the bodies stop where their stencils first meet, about a cell apart
    assert -0.1 < mean_gap <= 0.5, gaps  # multi-field: in contact, within half a cell of touching
