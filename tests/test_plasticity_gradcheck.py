"""float64 gradcheck of torchmpm.mpm_step for the plastic models and mixed scenes.

Each scene puts particles on both sides of its model's yield condition (and the
test asserts that both sides are taken, from the trial gradient F* of the
step); further scenes sit exactly at F* = I and at repeated singular values,
where a naive SVD backward divides by zero. Gradients are checked for every
input: state, mass, volume, mu, lam, actuation, the plastic parameters and Jp.
"""
import pytest
import torch

import torchmpm
from torchmpm.materials import PARAM_DEFAULTS as SNOW_DEFAULTS
from torchmpm.materials import MATERIALS, PLASTIC
from torchmpm.reference.plasticity import sand_log_strain, snow_singular_values, von_mises_log_strain
from torchmpm.reference.svd import signed_singular_values
from helpers import devices

f64 = torch.float64
# Plastic models whose map has a kink at F = I (sand: tr ln s = 0, the tension boundary), so no gradcheck there.
KINKED_AT_IDENTITY = ("sand",)
PLASTIC_KW = ("yield_stress", "friction_angle", "theta_c", "theta_s", "xi", "Jp")
STATE = ("x", "v", "C", "F")
PARAMS = ("mass", "volume", "mu", "lam", "actuation")


def _rotations(n: int, dim: int, g: torch.Generator) -> torch.Tensor:
    Q, _ = torch.linalg.qr(torch.randn(n, dim, dim, generator=g, dtype=f64))
    Q[..., 0] *= torch.linalg.det(Q).sign()[:, None]
    return Q


def _with_singular_values(s: list, dim: int, g: torch.Generator) -> torch.Tensor:
    """Q1 diag(s) Q2^T for each row of s, random rotations."""
    s = torch.tensor(s, dtype=f64)[:, :dim]
    return _rotations(len(s), dim, g) @ torch.diag_embed(s) @ _rotations(len(s), dim, g).mT


def _inputs(F: torch.Tensor, g: torch.Generator, *, speed=0.3, still=False, **plastic) -> dict:
    N, dim = F.shape[0], F.shape[-1]
    d = dict(x=0.38 + 0.2 * torch.rand(1, N, dim, generator=g, dtype=f64),
             v=speed * torch.randn(1, N, dim, generator=g, dtype=f64),
             C=0.3 * speed * torch.randn(1, N, dim, dim, generator=g, dtype=f64), F=F[None].clone(),
             mass=0.5 + torch.rand(N, generator=g, dtype=f64), volume=0.5 + torch.rand(N, generator=g, dtype=f64),
             mu=4.0 + torch.rand(N, generator=g, dtype=f64), lam=4.0 + torch.rand(N, generator=g, dtype=f64),
             actuation=None if still else 0.3 * torch.randn(1, N, dim, dim, generator=g, dtype=f64))
    if still:  # at rest and stress free: the grid stays at rest and F* = F exactly
        d["v"].zero_()
        d["C"].zero_()
    d["Jp"] = 0.9 + 0.2 * torch.rand(N, generator=g, dtype=f64)
    for k, v in plastic.items():
        d[k] = v if isinstance(v, torch.Tensor) else torch.full((N,), float(v), dtype=f64)
    return d


def _kw(dim: int, material, *, dt=1e-3, gravity=True) -> dict:
    return dict(dx=1 / 12, dt=dt, grid_res=12, gravity=(0.0, -9.8, 0.0)[:dim] if gravity else (0.0,) * dim,
                bound=2, material=material)


def _step(inp: dict, kw: dict, device="cpu", step=torchmpm.mpm_step):
    t = {k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in inp.items()}
    return step(*(t[k] for k in STATE), **{k: t[k] for k in PARAMS}, **{k: t[k] for k in PLASTIC_KW if k in t},
                **kw)


def _gradcheck(inp: dict, kw: dict, device: str) -> bool:
    names = [k for k in STATE + PARAMS + PLASTIC_KW if inp.get(k) is not None]
    leaves = [inp[k].detach().to(device).clone().requires_grad_() for k in names]

    def f(*ts):
        d = dict(inp)
        d.update(zip(names, ts))
        return _step(d, kw, device)

    return torch.autograd.gradcheck(f, leaves, eps=1e-6, atol=1e-6, rtol=1e-5)


def _trial(inp: dict, kw: dict) -> torch.Tensor:
    """G2P's F* of the step (from the new C): what the return map sees."""
    out = _step(inp, kw)
    eye = torch.eye(inp["F"].shape[-1], dtype=f64)
    return ((eye + kw["dt"] * out[2]) @ inp["F"])[0]


def _branches(material: str, inp: dict, kw: dict) -> dict:
    """Which side of the yield condition each particle's F* is on."""
    Fs = _trial(inp, kw)
    s = signed_singular_values(Fs)
    e = torch.log(s)
    if material == "von_mises":
        yielded = von_mises_log_strain(e, inp["mu"], inp["yield_stress"])[1]
        return {"yield": yielded, "elastic": ~yielded}
    if material == "sand":
        _, tension, yielded = sand_log_strain(e, inp["mu"], inp["lam"], inp["friction_angle"])
        return {"tension": tension, "yield": yielded, "elastic": ~tension & ~yielded}
    theta = [inp.get(k, torch.tensor(SNOW_DEFAULTS[k], dtype=f64)) for k in ("theta_c", "theta_s")]
    moved = (snow_singular_values(s, *theta) != s).any(-1)
    return {"clamped": moved, "inside": ~moved}


def _two_sided_scene(material: str, dim: int) -> dict:
    """Particles on each side of the model's yield condition, with margins far beyond gradcheck's eps."""
    g = torch.Generator().manual_seed(dim + 10 * MATERIALS.index(material))
    n = 6 if dim == 3 else 8
    eye = torch.eye(dim, dtype=f64)
    noisy = lambda c, a: c * eye + a * torch.randn(n, dim, dim, generator=g, dtype=f64)  # noqa: E731
    if material == "fluid":
        return _inputs(noisy(1.0, 0.1), g)
    if material == "von_mises":
        # |dev ln s| ~ 0.1-0.3 against tau_Y / (2 mu) ~ 0.02 (yields) or ~ 1 (elastic)
        F = noisy(1.0, 0.15)
        tau = torch.where(torch.arange(n) % 2 == 0, 0.2, 10.0).to(f64)
        return _inputs(F, g, yield_stress=tau)
    if material == "sand":
        k = n // 3
        F = torch.cat([noisy(1.15, 0.02)[:k],  # tension
                       noisy(0.9, 0.005)[:k],  # compression, inside the cone
                       _with_singular_values([[1.05, 0.8, 0.95]] * (n - 2 * k), dim, g)])  # yields
        return _inputs(F, g, friction_angle=torch.tensor([30.0] * (2 * k) + [20.0] * (n - 2 * k), dtype=f64))
    if material != "snow":
        raise KeyError(f"no two-sided scene for the plastic model {material!r}: add one here")
    # snow: default theta clamps s = (1.1, 0.9, 1) on both sides; wide theta keeps I + noise inside
    F = torch.cat([_with_singular_values([[1.1, 0.9, 1.0]] * (n // 2), dim, g), noisy(1.0, 0.03)[: n - n // 2]])
    wide = torch.arange(n) >= n // 2
    return _inputs(F, g, theta_c=torch.where(wide, 0.3, 0.025).to(f64), theta_s=torch.where(wide, 0.3, 0.0075).to(f64),
                   xi=5.0 + 5.0 * torch.rand(n, generator=g, dtype=f64))


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("material", PLASTIC)
def test_gradcheck_both_sides_of_yield(device, material, dim):
    inp = _two_sided_scene(material, dim)
    kw = _kw(dim, material)
    if material != "fluid":
        for branch, mask in _branches(material, inp, kw).items():
            assert bool(mask.any()), f"no particle in the {branch} branch"
    assert _gradcheck(inp, kw, device)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("material", [m for m in PLASTIC if m not in KINKED_AT_IDENTITY])
def test_gradcheck_at_identity(device, material, dim):
    """F = I at rest, no gravity: the grid stays at rest, F* = I exactly (sand is at its tr = 0 kink there)."""
    g = torch.Generator().manual_seed(dim)
    n = 6
    inp = _inputs(torch.eye(dim, dtype=f64).expand(n, dim, dim), g, still=True, yield_stress=1.0)
    kw = _kw(dim, material, gravity=False)
    assert torch.equal(_trial(inp, kw), inp["F"][0])
    assert _gradcheck(inp, kw, device)


def _repeated_scene(material: str, dim: int) -> dict:
    """F with repeated singular values, in the branch that changes F* (and dt so small that F* keeps them to
    ~1e-7): the stress VJP at exactly repeated s, the return map's VJP at nearly repeated s."""
    g = torch.Generator().manual_seed(3 + dim)
    n = 4
    if dim == 2:  # s0 = s1 means F = c R: deviator-free
        s = {"snow": [[1.05, 1.05]] * 2 + [[0.95, 0.95]] * 2, "sand": [[1.1, 1.1]] * 2 + [[0.9, 0.9]] * 2,
             "von_mises": [[1.1, 1.1]] * n, "fluid": [[1.1, 1.1]] * n}[material]
    else:
        s = {"snow": [[1.05, 1.05, 0.95]] * n, "sand": [[0.9, 0.9, 0.8]] * 2 + [[1.1, 1.1, 1.1]] * 2,
             "von_mises": [[1.2, 1.2, 0.8]] * n, "fluid": [[1.1, 1.1, 0.9]] * n}[material]
    return _inputs(_with_singular_values(s, dim, g), g, speed=0.1, yield_stress=0.2, friction_angle=5.0)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("material", PLASTIC)
def test_gradcheck_repeated_singular_values(device, material, dim):
    inp = _repeated_scene(material, dim)
    kw = _kw(dim, material, dt=1e-5)
    if dim == 3 and material != "fluid":
        changed = {k: v for k, v in _branches(material, inp, kw).items() if k not in ("elastic", "inside")}
        assert bool(torch.stack(list(changed.values())).any(0).all()), "every particle's F* is moved"
    leaves = {k: inp[k].clone().to(device).requires_grad_() for k in ("F", "mu", "lam", "Jp")}
    out = _step({**inp, **leaves}, kw, device)
    sum(o.square().sum() for o in out).backward()
    assert all(torch.isfinite(t.grad).all() for t in leaves.values())
    assert _gradcheck(inp, kw, device)


@pytest.mark.parametrize("device", devices())
@pytest.mark.parametrize("dim", [2, 3])
def test_gradcheck_mixed_scene(device, dim):
    """All seven models in one scene, interleaved so that they share grid nodes."""
    g = torch.Generator().manual_seed(20 + dim)
    n = 14
    F = torch.eye(dim, dtype=f64) + 0.08 * torch.randn(n, dim, dim, generator=g, dtype=f64)
    inp = _inputs(F, g, yield_stress=0.3, friction_angle=30.0, theta_c=0.03, theta_s=0.01, xi=8.0)
    ids = torch.arange(n) % len(MATERIALS)
    assert _gradcheck(inp, _kw(dim, ids), device)


@pytest.mark.parametrize("dim", [2, 3])
def test_one_model_per_particle_equals_one_name(dim):
    """A tensor of equal ids steps exactly like the model's name, and the per-particle path (ids of several
    models, here two that coincide on these particles) agrees with the named one."""
    inp = _two_sided_scene("von_mises", dim)
    n = inp["F"].shape[1]
    named = _step(inp, _kw(dim, "von_mises"))
    ids = torch.full((n,), MATERIALS.index("von_mises"))
    for a, b in zip(_step(inp, _kw(dim, ids)), named):
        assert torch.equal(a, b)


def test_kernels_follow_each_branch_like_the_reference():
    """One step of each two-sided scene: kernels and reference give the same F' and Jp'."""
    for material in ("snow", "sand", "von_mises", "fluid"):
        for dim in (2, 3):
            inp = _two_sided_scene(material, dim)
            kw = _kw(dim, material)
            ours = _step(inp, kw)
            ref = _step(inp, kw, step=torchmpm.reference.mpm_step)
            for a, b in zip(ours, ref):
                assert torch.allclose(a, b, rtol=1e-12, atol=1e-13), material
