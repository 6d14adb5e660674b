"""float64 gradcheck of torchmpm.mpm_step with colliders: every shape, 2D and 3D, moving and
static, frictionless, frictional and sticky, with gradients to the state, the material inputs
and the collider's pose (t, Q) and velocity (u, w)."""
import pytest
import torch

import torchmpm
from collider_cases import SHAPES, dims_of, make, pose
from helpers import devices, random_inputs, step_kwargs

STATE = ("x", "v", "C", "F", "mass", "mu")
POSE = ("position", "rotation", "velocity", "angular_velocity")
CASES = [(s, d) for s in SHAPES for d in dims_of(s)]


def _gradcheck(inp, kw, shape, dim, friction, p, wrt_state=STATE):
    pose_keys = [k for k in POSE if not (shape == "half_space" and k == "rotation")]
    leaves = [inp[k].detach().clone().requires_grad_() for k in wrt_state]
    leaves += [p[k].detach().clone().requires_grad_() for k in pose_keys]
    n_state = len(wrt_state)
    base = make(shape, dim, friction, p)  # built once (a mesh's distance field takes a while); posed per call

    def f(*ts):
        d = dict(inp)
        d.update(zip(wrt_state, ts[:n_state]))
        c = base.with_pose(**dict(zip(pose_keys, ts[n_state:])))
        return torchmpm.mpm_step(d["x"], d["v"], d["C"], d["F"], mass=d["mass"], volume=d["volume"], mu=d["mu"],
                                 lam=d["lam"], actuation=d["actuation"], colliders=[c], **kw)

    return torch.autograd.gradcheck(f, leaves, eps=1e-6, atol=1e-6, rtol=1e-5)


def _touches(inp, kw, collider) -> bool:
    """Whether the collider changes the step (so the gradcheck exercises it)."""
    args = (inp["x"], inp["v"], inp["C"], inp["F"])
    params = dict(mass=inp["mass"], volume=inp["volume"], mu=inp["mu"], lam=inp["lam"], actuation=inp["actuation"])
    a = torchmpm.mpm_step(*args, **params, **kw)[1]
    b = torchmpm.mpm_step(*args, **params, colliders=[collider], **kw)[1]
    return not torch.equal(a, b)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("shape,dim", CASES)
@pytest.mark.parametrize("friction", [0.0, 0.5, float("inf")])
@pytest.mark.parametrize("moving", [False, True])
def test_gradcheck_collider(device, shape, dim, friction, moving):
    inp = random_inputs(dim, B=1, N=8 if dim == 3 else 14, device=device, lo=0.3, hi=0.6, speed=2.0,
                        seed=20 + dim)
    kw = step_kwargs(dim, grid=12, bound=2)
    p = {k: v.to(device) for k, v in pose(dim, moving).items()}
    assert _touches(inp, kw, make(shape, dim, friction, p))
    assert _gradcheck(inp, kw, shape, dim, friction, p)


@pytest.mark.parametrize("shape,dim", [("box", 2), ("sphere", 3), ("height_field", 3)])
def test_gradcheck_batched_pose(shape, dim):
    # One pose per batch element ([B, ...] tensors): each gets its own gradient.
    inp = random_inputs(dim, B=2, N=6 if dim == 3 else 10, lo=0.3, hi=0.6, speed=2.0, seed=31)
    kw = step_kwargs(dim, grid=12, bound=2)
    assert _gradcheck(inp, kw, shape, dim, 0.5, pose(dim, True, batch=2), wrt_state=("v", "F"))


def test_gradcheck_two_colliders_with_walls():
    # Two colliders overlapping at some nodes, then the walls: the chain of projections.
    dim = 2
    inp = random_inputs(dim, B=1, N=16, lo=0.13, hi=0.55, speed=2.0, seed=5)
    kw = step_kwargs(dim, grid=10, bound=2, friction=0.3)
    p = pose(dim, True)
    leaves = [p[k].detach().clone().requires_grad_() for k in POSE]
    v = inp["v"].detach().clone().requires_grad_()

    def f(v, t, Q, u, w):
        a = make("sphere", dim, 0.4, dict(position=t, rotation=Q, velocity=u, angular_velocity=w))
        b = make("half_space", dim, float("inf"), dict(position=t - 0.05, velocity=-u, angular_velocity=w))
        return torchmpm.mpm_step(inp["x"], v, inp["C"], inp["F"], mass=inp["mass"], volume=inp["volume"],
                                 mu=inp["mu"], lam=inp["lam"], colliders=[a, b], **kw)

    assert torch.autograd.gradcheck(f, [v] + leaves, eps=1e-6, atol=1e-6, rtol=1e-5)
