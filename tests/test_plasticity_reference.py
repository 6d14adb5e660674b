"""The reference return maps and stresses of docs/physics.md against hand-computed values.

Each return map is evaluated on both sides of its yield condition; rotated
inputs check that the map acts on singular values only (Z(Q1 F Q2^T) = Q1 Z(F) Q2^T).
"""
import math

import pytest
import torch

import torchmpm
from torchmpm.reference.hencky import hencky_pk1
from torchmpm.reference.materials import fixed_corotated_pk1, fluid_pk1
from torchmpm.reference.particle_material import snow_pk1
from torchmpm.reference.plasticity import return_map, sand_alpha
from torchmpm.reference.svd import svd_rotations

f64 = torch.float64


def _t(*v):
    return torch.tensor(v, dtype=f64)


def _diag(*s):
    return torch.diag(_t(*s))[None]


def _rotation(dim: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    Q, _ = torch.linalg.qr(torch.randn(dim, dim, generator=g, dtype=f64))
    Q[:, 0] *= torch.linalg.det(Q).sign()
    return Q


def _map(material, F, **kw):
    n = F.shape[0]
    one = lambda v: torch.full((n,), float(v), dtype=f64)  # noqa: E731
    kw = {k: one(v) for k, v in kw.items()}
    kw.setdefault("mu", one(1.0))
    kw.setdefault("lam", one(1.0))
    return return_map(material, F, **kw)


@pytest.mark.parametrize("dim", [2, 3])
def test_svd_rotations_convention(dim):
    g = torch.Generator().manual_seed(dim)
    F = torch.randn(40, dim, dim, generator=g, dtype=f64)
    U, s, V = svd_rotations(F)
    assert torch.allclose(torch.linalg.det(U), torch.ones(40, dtype=f64))
    assert torch.allclose(torch.linalg.det(V), torch.ones(40, dtype=f64))
    assert torch.allclose(U @ torch.diag_embed(s) @ V.mT, F, atol=1e-13)
    assert torch.equal(s[:, -1] < 0, torch.linalg.det(F) < 0)
    assert (s[:, :-1] > 0).all() and (s[:, :-1] >= s[:, -1:].abs()).all()


def test_fluid_keeps_volume_forgets_shear():
    F = torch.tensor([[[1.0, 0.3], [0.0, 1.2]]], dtype=f64)  # J = 1.2
    Fn, _ = _map("fluid", F)
    assert torch.allclose(Fn, math.sqrt(1.2) * torch.eye(2, dtype=f64)[None], rtol=0, atol=1e-15)
    F3 = torch.tensor([[[2.0, 0.1, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 1.5]]], dtype=f64)  # J = 1.5
    Fn3, _ = _map("fluid", F3)
    assert torch.allclose(Fn3, 1.5 ** (1 / 3) * torch.eye(3, dtype=f64)[None], rtol=0, atol=1e-15)
    inverted, _ = _map("fluid", _diag(1.0, -1.0))
    assert torch.isnan(inverted).all()


@pytest.mark.parametrize("dim", [2, 3])
def test_snow_clamps_singular_values_and_updates_Jp(dim):
    # theta_c = 0.025, theta_s = 0.0075: z = clamp(s, 0.975, 1.0075).
    s_in = (1.1, 0.9, 1.0)[:dim]
    z = (1.0075, 0.975, 1.0)[:dim]
    Q1, Q2 = _rotation(dim, 1), _rotation(dim, 2)
    F = (Q1 @ torch.diag(_t(*s_in)) @ Q2.T)[None]
    Fn, Jp = _map("snow", F, theta_c=0.025, theta_s=0.0075, Jp=0.8)
    assert torch.allclose(Fn, (Q1 @ torch.diag(_t(*z)) @ Q2.T)[None], rtol=0, atol=1e-14)
    assert Jp.item() == pytest.approx(0.8 * (1.1 * 0.9) / (1.0075 * 0.975), rel=1e-14)
    # inside the clamp: nothing changes, exactly
    F_in = (Q1 @ torch.diag(_t(*(1.005, 0.98, 1.0)[:dim])) @ Q2.T)[None]
    Fn, Jp = _map("snow", F_in, theta_c=0.025, theta_s=0.0075, Jp=0.8)
    assert torch.equal(Fn, F_in) and Jp.item() == 0.8


def test_von_mises_2d_hand_values():
    # e = ln s = (0.1, -0.1), mu = 1: |dev e| = 0.1 sqrt(2). tau_Y = 0.1: dg =
    # 0.1414 - 0.05 > 0, e' = (tau_Y / 2 mu) dev e / |dev e| = +-0.05 / sqrt(2).
    Q1, Q2 = _rotation(2, 3), _rotation(2, 4)
    F = (Q1 @ torch.diag(_t(math.exp(0.1), math.exp(-0.1))) @ Q2.T)[None]
    Fn, _ = _map("von_mises", F, yield_stress=0.1)
    want = Q1 @ torch.diag(_t(1.0359877703222138, 0.965262359891545)) @ Q2.T
    assert torch.allclose(Fn[0], want, rtol=0, atol=1e-14)
    # the deviatoric Kirchhoff stress 2 mu |dev e'| lands on tau_Y
    e = torch.log(torch.linalg.svdvals(Fn[0]))
    assert (2 * (e - e.mean()).norm()).item() == pytest.approx(0.1, rel=1e-12)
    # below yield (tau_Y = 0.5 > 2 mu |dev e| = 0.283): unchanged
    Fn, _ = _map("von_mises", F, yield_stress=0.5)
    assert torch.equal(Fn, F)


def test_von_mises_3d_keeps_volume():
    # e = (0.2, 0, -0.05): the map moves e along its deviator only, so det F is kept.
    s = torch.exp(_t(0.2, 0.0, -0.05))
    F = torch.diag(s)[None]
    Fn, _ = _map("von_mises", F, mu=2.0, yield_stress=0.2)
    e = torch.log(torch.diagonal(Fn[0]))
    mean = 0.15 / 3
    dev = _t(0.2, 0.0, -0.05) - mean
    assert torch.allclose(e, mean + (0.2 / 4.0) * dev / dev.norm(), rtol=0, atol=1e-15)
    assert torch.linalg.det(Fn[0]).item() == pytest.approx(math.exp(0.15), rel=1e-14)


def test_sand_alpha():
    # phi = 30 degrees: sin = 1/2; 3D alpha = sqrt(2/3) * 1 / 2.5, 2D alpha = 1 / (2 sqrt(2))
    assert sand_alpha(_t(30.0), 3).item() == pytest.approx(math.sqrt(2 / 3) / 2.5, rel=1e-15)
    assert sand_alpha(_t(30.0), 2).item() == pytest.approx(0.5 / math.sqrt(2), rel=1e-15)
    with pytest.raises(ValueError, match="dim"):
        sand_alpha(_t(30.0), 4)


@pytest.mark.parametrize("phi", [15.0, 30.0, 42.0])
def test_sand_2d_yields_on_the_mohr_coulomb_line_of_the_requested_angle(phi):
    # A compressed, sheared 2D state beyond the cone is returned onto it; its principal
    # Kirchhoff stresses tau_i = 2 mu e_i + lam tr e then satisfy plane-strain
    # Mohr-Coulomb with the requested angle: (tau_1 - tau_2) / 2 = -sin(phi) (tau_1 + tau_2) / 2.
    mu, lam = 1.0, 1.5
    Q = _rotation(2, 3)
    F = (Q @ torch.diag(_t(1.08, 0.85)) @ _rotation(2, 4).T)[None]
    Fn, _ = _map("sand", F, mu=mu, lam=lam, friction_angle=phi)
    s = torch.linalg.svdvals(Fn[0])
    e = torch.log(s)
    tau = 2 * mu * e + lam * e.sum()
    assert e.sum().item() < 0 and not torch.allclose(Fn, F)  # the compression branch, yielded
    ratio = ((tau[0] - tau[1]).abs() / -(tau[0] + tau[1])).item()
    assert ratio == pytest.approx(math.sin(math.radians(phi)), rel=1e-12)


def test_sand_tension_maps_to_the_rotation():
    # tr ln s = ln(1.1 * 0.95) > 0: the grains separate, F' = U V^T.
    Q1, Q2 = _rotation(2, 5), _rotation(2, 6)
    F = (Q1 @ torch.diag(_t(1.1, 0.95)) @ Q2.T)[None]
    Fn, _ = _map("sand", F, friction_angle=30.0)
    assert torch.allclose(Fn[0], Q1 @ Q2.T, rtol=0, atol=1e-14)
    # at F = I (tr = 0, the boundary of the tension branch) F' = U V^T = I
    eye = torch.eye(3, dtype=f64)[None]
    assert torch.allclose(_map("sand", eye, friction_angle=30.0)[0], eye, rtol=0, atol=1e-15)


def test_sand_compression_both_sides_of_the_cone():
    # e = (ln 1.05, ln 0.85), tr = -0.113729, |dev e| = 0.149418; mu = lam = 1,
    # d = 2: (d lam + 2 mu) / (2 mu) = 2. phi = 30: alpha = sin(phi) / sqrt(2) = 0.353553,
    # dg = 0.149418 - 2 * 0.113729 * 0.353553 = 0.069000 > 0: yields onto the cone,
    # z = exp(e - dg dev e / |dev e|) = (1.0, 0.8925).
    Q1, Q2 = _rotation(2, 7), _rotation(2, 8)
    F = (Q1 @ torch.diag(_t(1.05, 0.85)) @ Q2.T)[None]
    Fn, _ = _map("sand", F, friction_angle=30.0)
    want = Q1 @ torch.diag(_t(1.0, 0.8925)) @ Q2.T
    assert torch.allclose(Fn[0], want, rtol=0, atol=1e-14)
    # phi = 70: alpha = 0.664463, dg = -0.00172 <= 0: inside the cone, unchanged
    Fn, _ = _map("sand", F, friction_angle=70.0)
    assert torch.equal(Fn, F)
    # pure compression (dev e = 0) never yields
    F = _diag(0.9, 0.9, 0.9)
    assert torch.equal(_map("sand", F, friction_angle=30.0)[0], F)


@pytest.mark.parametrize("dim", [2, 3])
def test_hencky_stress_hand_values(dim):
    # P = U diag((2 mu e_i + lam sum e) / s_i) V^T, e = ln s
    s = (1.2, 0.9, 1.05)[:dim]
    e = [math.log(v) for v in s]
    mu, lam = 2.0, 3.0
    p = [(2 * mu * ei + lam * sum(e)) / si for ei, si in zip(e, s)]
    Q1, Q2 = _rotation(dim, 9), _rotation(dim, 10)
    F = (Q1 @ torch.diag(_t(*s)) @ Q2.T)[None]
    P = hencky_pk1(F, _t(mu), _t(lam))
    assert torch.allclose(P[0], Q1 @ torch.diag(_t(*p)) @ Q2.T, rtol=0, atol=1e-13)
    # stress free at any rotation
    assert torch.allclose(hencky_pk1((Q1 @ Q2.T)[None], _t(mu), _t(lam)), torch.zeros(1, dim, dim, dtype=f64),
                          atol=1e-13)
    assert torch.isnan(hencky_pk1(_diag(*((1.0,) * (dim - 1) + (-1.0,))), _t(mu), _t(lam))).all()


def test_fluid_and_snow_stress_hand_values():
    # fluid at F = 1.1 I (2D): J = 1.21, P = lam (J - 1) J F^{-T} = lam 0.21 * 1.1 I
    P = fluid_pk1(1.1 * torch.eye(2, dtype=f64)[None], _t(5.0))
    assert torch.allclose(P[0], 5.0 * 0.21 * 1.1 * torch.eye(2, dtype=f64), rtol=1e-14, atol=0)
    # snow: fixed corotated with mu h, lam h, h = exp(xi (1 - Jp)) = exp(10 * 0.1) = e
    F = torch.tensor([[[1.1, 0.2], [-0.1, 0.9]]], dtype=f64)
    P = snow_pk1(F, _t(2.0), _t(3.0), _t(0.9), _t(10.0))
    assert torch.allclose(P, fixed_corotated_pk1(F, _t(2.0 * math.e), _t(3.0 * math.e)), rtol=1e-14, atol=0)


# ---- the reference step with materials per particle -----------------------------------------------------------

def _scene(dim, N=24, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(1, N, dim, generator=g, dtype=f64)
    x[:, : N // 2] = 0.25 + 0.12 * x[:, : N // 2]  # two groups that share no grid node
    x[:, N // 2:] = 0.62 + 0.12 * x[:, N // 2:]
    eye = torch.eye(dim, dtype=f64)
    return dict(x=x, v=0.3 * torch.randn(1, N, dim, generator=g, dtype=f64),
                C=0.3 * torch.randn(1, N, dim, dim, generator=g, dtype=f64),
                F=eye + 0.08 * torch.randn(1, N, dim, dim, generator=g, dtype=f64),
                mass=torch.full((N,), 1e-3, dtype=f64), volume=torch.full((N,), 1e-3, dtype=f64),
                mu=torch.full((N,), 20.0, dtype=f64), lam=torch.full((N,), 30.0, dtype=f64))


def _kw(dim):
    return dict(dx=1 / 16, dt=1e-2, grid_res=16, gravity=(0.0, -9.8, 0.0)[:dim], bound=2)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("other", ["fluid", "snow", "sand", "von_mises"])
def test_mixed_scene_equals_each_model_alone(dim, other):
    """Two groups with disjoint stencils: the mixed step gives each group what its own model gives."""
    sc = _scene(dim)
    N = sc["x"].shape[1]
    ids = torch.tensor([0] * (N // 2) + [torchmpm.materials.MATERIALS.index(other)] * (N // 2))
    plastic = dict(yield_stress=0.5, friction_angle=30.0, Jp=torch.full((N,), 0.97, dtype=f64))
    ref = torchmpm.reference.mpm_step
    args = [sc[k] for k in "xvCF"]
    p = {k: sc[k] for k in ("mass", "volume", "mu", "lam")}
    mixed = ref(*args, **p, **_kw(dim), material=ids, **plastic)
    alone_nh = ref(*args, **p, **_kw(dim), material="neo_hookean", **plastic)
    alone_other = ref(*args, **p, **_kw(dim), material=other, **plastic)
    half = N // 2
    for a, b, c in zip(mixed, alone_nh, alone_other):
        assert torch.equal(a[:, :half], b[:, :half])
        assert torch.equal(a[:, half:], c[:, half:])
    # Jp changes only for snow particles
    assert torch.equal(mixed[4][:, :half], plastic["Jp"][:half].expand(1, -1))
    if other != "snow":
        assert torch.equal(mixed[4], plastic["Jp"].expand(1, -1))


def test_outputs_carry_Jp_only_when_given():
    sc = _scene(2)
    args = [sc[k] for k in "xvCF"]
    p = {k: sc[k] for k in ("mass", "volume", "mu", "lam")}
    assert len(torchmpm.reference.mpm_step(*args, **p, **_kw(2), material="sand", friction_angle=35.0)) == 4
    out = torchmpm.reference.mpm_step(*args, **p, **_kw(2), material="snow", Jp=torch.ones(24, dtype=f64))
    assert len(out) == 5 and out[4].shape == (1, 24)
    # the state changed: some particles clamp
    assert not torch.equal(out[4], torch.ones(1, 24, dtype=f64))
