"""torchmpm against an independent transcription of docs/physics.md (tests/independent_step.py).

Randomised float64 scenes with mixed material ids, particles on both sides of every
yield condition, random per-particle plastic parameters and snow Jp, rotated, moving
and rotating colliders of every shape with friction 0 / c / sticky, B = 2 with
per-batch poses. Forward outputs of the kernels and of the reference must match the
transcription to ~1e-10; the kernels' hand-derived backward must match autograd
through it.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchmpm
from torchmpm import colliders as TC
from torchmpm import reference

from independent_step import Collider, independent_step

D64 = torch.float64
B = 2
SCENE = dict(dt=2e-3, bound=3, friction=0.4)
PLASTIC = ("yield_stress", "friction_angle", "theta_c", "theta_s", "xi", "Jp")


def _rot(dim: int, g: torch.Generator, scale: float = math.pi) -> torch.Tensor:
    if dim == 2:
        return TC.rotation_2d(scale * (2 * torch.rand((), generator=g, dtype=D64) - 1))
    return TC.axis_angle_to_matrix(scale * (2 * torch.rand(3, generator=g, dtype=D64) - 1))


def _random_F(N: int, dim: int, g: torch.Generator, strain: float = 0.25) -> torch.Tensor:
    """Non-inverted F: half near identity (snow's clamp band), half away from it (by up to `strain`)."""
    Fs = []
    for p in range(N):
        spread = 0.03 if p % 2 == 0 else strain
        s = 1 + spread * (2 * torch.rand(dim, generator=g, dtype=D64) - 1)
        Fs.append(_rot(dim, g) @ torch.diag(s) @ _rot(dim, g).T)
    return torch.stack(Fs)


def make_scene(dim: int, materials, seed: int, R: int = 12, N: int = 24, dx: float = 1.0 / 12,
               strain: float = 0.25) -> dict:
    """Random particle state and per-particle parameters; `materials` is a list of ids to draw from."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = 2.0 * dx, (R - 3.0) * dx  # stencils reach the wall layers
    x = lo + (hi - lo) * torch.rand(B, N, dim, generator=g, dtype=D64)
    v = torch.randn(B, N, dim, generator=g, dtype=D64)
    C = 3 * torch.randn(B, N, dim, dim, generator=g, dtype=D64)
    F = torch.stack([_random_F(N, dim, g, strain) for _ in range(B)])
    V = torch.full((N,), (dx / 2) ** dim, dtype=D64) * (0.5 + torch.rand(N, generator=g, dtype=D64))
    m = 1000 * V * (0.5 + torch.rand(N, generator=g, dtype=D64))
    E = 200 * (0.5 + torch.rand(B, N, generator=g, dtype=D64))
    nu = 0.1 + 0.3 * torch.rand(B, N, generator=g, dtype=D64)
    mu = E / (2 * (1 + nu))
    lam = E * nu / ((1 + nu) * (1 - 2 * nu))
    S = 20 * torch.randn(B, N, dim, dim, generator=g, dtype=D64)
    S = 0.5 * (S + S.transpose(-1, -2))
    ids = torch.tensor(materials)[torch.randint(len(materials), (B, N), generator=g)]
    # von Mises: tau_Y around the particle's own 2 mu |e'| (of F; F* is close), so both branches occur
    s = torch.linalg.svdvals(F)
    e = torch.log(s)
    ed = e - e.mean(-1, keepdim=True)
    tau = 2 * mu * ed.norm(dim=-1) * (0.4 + 1.2 * torch.rand(B, N, generator=g, dtype=D64))
    return dict(
        x=x, v=v, C=C, F=F, mass=m, volume=V, mu=mu, lam=lam, actuation=S, material=ids, dx=dx, R=R,
        gravity=[0.3, -9.8, 0.5][:dim],
        yield_stress=tau + 1e-3,
        friction_angle=20 + 25 * torch.rand(B, N, generator=g, dtype=D64),
        theta_c=0.015 + 0.02 * torch.rand(B, N, generator=g, dtype=D64),
        theta_s=0.005 + 0.01 * torch.rand(B, N, generator=g, dtype=D64),
        xi=5 + 10 * torch.rand(B, N, generator=g, dtype=D64),
        Jp=0.8 + 0.4 * torch.rand(B, N, generator=g, dtype=D64),
    )


def make_collider(shape: str, dim: int, friction: float, seed: int, grad: bool, batched: bool = True) -> tuple:
    """(torchmpm collider, leaves dict, shape parameters) with a random (batched) pose and velocity."""
    g = torch.Generator().manual_seed(100 + seed)
    t = 0.5 + 0.08 * torch.randn(B, dim, generator=g, dtype=D64)
    Q = torch.stack([_rot(dim, g) for _ in range(B)])
    u = torch.randn(B, dim, generator=g, dtype=D64)
    w = 2 * torch.randn((B,) if dim == 2 else (B, 3), generator=g, dtype=D64)
    leaves = dict(t=t, Q=Q, u=u, w=w)
    if not batched:
        leaves = {k: v[0].clone() for k, v in leaves.items()}
        t, Q, u, w = leaves["t"], leaves["Q"], leaves["u"], leaves["w"]
    for leaf in leaves.values():
        leaf.requires_grad_(grad)
    pose = dict(position=t, rotation=Q, velocity=u, angular_velocity=w, friction=friction)
    rnd = lambda *s: torch.rand(*s, generator=g, dtype=D64)  # noqa: E731
    if shape == "half_space":
        n0 = torch.randn(dim, generator=g, dtype=D64)
        pose.pop("rotation")
        col = TC.HalfSpace(n0.tolist(), **pose)
        return col, leaves, dict(n0=torch.tensor(col.normal, dtype=D64))
    if shape == "sphere":
        r = 0.15 + 0.1 * float(rnd(()))
        return TC.Sphere(r, **pose), leaves, dict(r=r)
    if shape == "box":
        h = 0.08 + 0.12 * rnd(dim)
        return TC.Box(h.tolist(), **pose), leaves, dict(h=h)
    if shape == "capsule":
        a = 0.15 * torch.randn(dim, generator=g, dtype=D64)
        r = 0.08 + 0.05 * float(rnd(()))
        return TC.Capsule(a.tolist(), r, **pose), leaves, dict(a=a, r=r)
    if shape == "height_field":
        if dim == 2:
            H = 0.1 * torch.randn(7, generator=g, dtype=D64)
            sp, org = torch.tensor([0.06], dtype=D64), torch.tensor([-0.15], dtype=D64)
        else:
            H = 0.1 * torch.randn(5, 6, generator=g, dtype=D64)
            sp, org = torch.tensor([0.07, 0.05], dtype=D64), torch.tensor([-0.12, -0.16], dtype=D64)
        col = TC.HeightField(H, sp.tolist() if dim == 3 else float(sp), origin=org.tolist() if dim == 3 else
                             float(org), **pose)
        return col, leaves, dict(H=H, origin=org, spacing=sp)
    if shape == "sdf_grid":
        n = [9, 8, 7][:dim]
        sp = torch.tensor([0.06, 0.07, 0.065][:dim], dtype=D64)
        org = -0.5 * sp * (torch.tensor(n, dtype=D64) - 1)
        axes = torch.meshgrid(*[org[d] + sp[d] * torch.arange(n[d], dtype=D64) for d in range(dim)], indexing="ij")
        Gv = torch.sqrt(sum(a**2 for a in axes)) - 0.15 + 0.03 * torch.randn(*n, generator=g, dtype=D64)
        return (TC.SDFGrid(Gv, sp.tolist(), origin=org.tolist(), **pose), leaves,
                dict(G=Gv, origin=org, spacing=sp))
    if shape == "mesh":
        import trimesh

        box = trimesh.creation.box(extents=[0.3, 0.2, 0.25])
        col = TC.MeshSDF(box, resolution=10, **pose)
        return col, leaves, dict(G=col.values, origin=torch.tensor(col.origin, dtype=D64),
                                 spacing=torch.tensor(col.spacing, dtype=D64))
    return _edge_collider(shape, dim, pose, leaves)


# Exact special cases: the pose puts the collider's centre on grid node EDGE_NODE with a
# rotation of entries 0 / +-1, so frame coordinates of nodes are exact.
EDGE_NODE = 6
EDGE_SHAPES = ("sphere_centre", "capsule_axis", "box_ties", "sdf_all_inside", "sphere_surface", "plane_on_nodes")


def _edge_rotation(dim: int) -> torch.Tensor:
    Q = torch.eye(dim, dtype=D64)
    Q[0, 0], Q[0, 1], Q[1, 0], Q[1, 1] = 0.0, -1.0, 1.0, 0.0
    return Q


def _edge_collider(shape: str, dim: int, pose: dict, leaves: dict) -> tuple:
    t, Q = pose["position"], pose["rotation"]
    with torch.no_grad():
        t.copy_(torch.full((B, dim), EDGE_NODE * (1.0 / 12)))
        Q.copy_(_edge_rotation(dim).expand(B, dim, dim))
    if shape == "sphere_centre":  # grad phi = 0 at the centre node: normal = frame axis 1
        return TC.Sphere(0.2, **pose), leaves, dict(r=0.2)
    if shape == "capsule_axis":  # nodes on the axis (frame axis 0): grad phi = 0
        a = torch.tensor([0.25, 0.0, 0.0][:dim], dtype=D64)
        return TC.Capsule(a.tolist(), 0.1, **pose), leaves, dict(a=a, r=0.1)
    if shape == "box_ties":  # cube: nodes on the diagonal tie on several axes (none at the centre)
        with torch.no_grad():
            t.add_(0.3 / 12)
        h = torch.full((dim,), 0.25, dtype=D64)
        return TC.Box(h.tolist(), **pose), leaves, dict(h=h)
    if shape == "sphere_surface":  # radius = a node's exact distance: phi = 0 there counts as contact
        r = float((EDGE_NODE + 2) * (1.0 / 12) - EDGE_NODE * (1.0 / 12))
        return TC.Sphere(r, **pose), leaves, dict(r=r)
    if shape == "plane_on_nodes":  # a layer of nodes on the plane (phi = 0): in contact
        pose.pop("rotation")
        n0 = torch.tensor([0.0, 1.0, 0.0][:dim], dtype=D64)
        return TC.HalfSpace(n0.tolist(), **pose), leaves, dict(n0=n0)
    if shape == "sdf_all_inside":  # negative everywhere sampled: no contact outside the box
        n = [4, 5, 4][:dim]
        sp = torch.tensor([0.05, 0.04, 0.06][:dim], dtype=D64)
        Gv = -0.05 - 0.02 * torch.rand(*n, dtype=D64, generator=torch.Generator().manual_seed(1))
        org = torch.tensor([-0.07, -0.09, -0.1][:dim], dtype=D64)
        return TC.SDFGrid(Gv, sp.tolist(), origin=org.tolist(), **pose), leaves, dict(G=Gv, origin=org, spacing=sp)
    raise ValueError(shape)


_SHAPE_NAME = {"height_field": "height", "sdf_grid": "sdf", "mesh": "sdf", "sphere_centre": "sphere",
               "capsule_axis": "capsule", "box_ties": "box", "sdf_all_inside": "sdf", "sphere_surface": "sphere",
               "plane_on_nodes": "half_space"}


def _independent_collider(shape, leaves, params, friction, b, dim) -> Collider:
    unbatched_dims = {"t": 1, "Q": 2, "u": 1, "w": 0 if dim == 2 else 1}
    pose = {k: (t[b] if t.dim() > unbatched_dims[k] else t) for k, t in leaves.items()}
    Q = pose["Q"] if shape != "half_space" else torch.eye(dim, dtype=D64)
    return Collider(_SHAPE_NAME.get(shape, shape), pose["t"], Q, pose["u"], pose["w"], friction, params)


def run_independent(sc: dict, cols: list) -> tuple:
    """The transcription, batch element by batch element; outputs [B, ...] like torchmpm's."""
    outs = []
    for b in range(B):
        N = sc["x"].shape[1]

        def pick(k):  # a [B, N], [N] or scalar parameter as the [N] of batch element b
            t = torch.as_tensor(sc[k], dtype=D64)
            return t[b] if t.dim() == 2 else t.expand(N)
        record = [_independent_collider(shape, leaves, params, fr, b, sc["x"].shape[-1])
                  for shape, leaves, params, fr, _ in cols]
        outs.append(independent_step(
            sc["x"][b], sc["v"][b], sc["C"][b], sc["F"][b], sc["mass"], sc["volume"], pick("mu"), pick("lam"),
            sc["actuation"][b], sc["material"][b] if sc["material"].dim() == 2 else sc["material"], pick("Jp"),
            pick("theta_c"), pick("theta_s"), pick("xi"),
            pick("yield_stress"), pick("friction_angle") * (math.pi / 180), dx=sc["dx"], R=sc["R"],
            dt=SCENE["dt"], g=sc["gravity"], b=SCENE["bound"], c_wall=sc.get("wall_friction", SCENE["friction"]),
            colliders=record))
    return tuple(torch.stack(o) for o in zip(*outs))


def run_torchmpm(step, sc: dict, cols: list) -> tuple:
    kw = {k: sc[k] for k in ("mass", "volume", "mu", "lam", "actuation", "material", "gravity") + PLASTIC}
    kw["material"] = sc.get("material_arg", sc["material"])
    return step(sc["x"], sc["v"], sc["C"], sc["F"], dx=sc["dx"], grid_res=sc["R"], dt=SCENE["dt"],
                bound=SCENE["bound"], friction=sc.get("wall_friction", SCENE["friction"]),
                colliders=[c[4] for c in cols] or None, **kw)


def build(dim, materials, shapes, frictions, seed, grad: bool = False, variant: str = "", **scene):
    sc = make_scene(dim, materials, seed, **scene)
    if variant == "name" and len(materials) == 1:  # one name for all particles
        sc["material_arg"] = torchmpm.materials.MATERIALS[materials[0]]
        sc["material"] = torch.full_like(sc["material"], materials[0])
    elif variant == "ids_per_particle":  # [N] ids and parameters shared by the batch
        for k in ("material", "mu", "lam") + PLASTIC:
            sc[k] = sc[k][0].clone()
    elif variant == "scalar_params":
        for k in ("yield_stress", "friction_angle", "theta_c", "theta_s", "xi"):
            sc[k] = float(sc[k].median())
    elif variant in ("sticky_walls", "frictionless_walls"):
        sc["wall_friction"] = math.inf if variant == "sticky_walls" else 0.0
    if any(s in EDGE_SHAPES for s in shapes):  # mass around the edge node and its diagonal
        g = torch.Generator().manual_seed(seed)
        n = sc["x"].shape[1] // 2
        sc["x"][:, :n] = EDGE_NODE * sc["dx"] + sc["dx"] * (4 * torch.rand(B, n, dim, generator=g, dtype=D64) - 2)
    if grad:
        for k in ("x", "v", "C", "F", "mass", "volume", "mu", "lam", "actuation") + PLASTIC:
            if isinstance(sc[k], torch.Tensor):
                sc[k].requires_grad_(True)
    cols = []
    for i, (shape, fr) in enumerate(zip(shapes, frictions)):
        col, leaves, params = make_collider(shape, dim, fr, seed * 10 + i, grad, batched=variant != "one_pose")
        cols.append((shape, leaves, params, fr, col))
    return sc, cols


def _assert_close(got, want, what):
    names = ("x", "v", "C", "F", "Jp")
    for n, a, b in zip(names, got, want):
        a, b = a.detach(), b.detach()
        err = float((a - b).abs().max())
        scale = float(b.abs().max()) + 1.0
        assert err <= 1e-10 * scale, f"{what}: {n} differs by {err:.3g} (scale {scale:.3g})"


MATERIAL_SETS = {"all": [0, 1, 2, 3, 4, 5, 6], "fluid": [3], "snow": [4], "sand": [5], "von_mises": [6],
                 "elastic": [0, 1, 2]}
SHAPES = ("half_space", "sphere", "box", "capsule", "height_field", "sdf_grid", "mesh")
FRICTIONS = (0.0, 0.7, math.inf)


def _dims(shape):
    return (3,) if shape == "mesh" else (2, 3)


FORWARD_CASES = ([(d, m, (), 0) for d in (2, 3) for m in MATERIAL_SETS]
                 + [(d, "all", (s,), i) for s in SHAPES for d in _dims(s) for i in range(3)]
                 + [(d, "all", (s,), i) for s in EDGE_SHAPES for d in (2, 3) for i in range(3)]
                 + [(d, "all", ("sphere", "box", "height_field"), 3) for d in (2, 3)])


def _case_id(case) -> str:
    parts = [f"{case[0]}d", case[1], "+".join(case[2]) or "no_collider"]
    return "-".join(parts + [str(c).replace(" ", "") for c in case[3:] if c not in ("", ())])


BACKENDS = {"kernels": torchmpm.mpm_step, "reference": reference.mpm_step}


@pytest.mark.parametrize("dim,mats,shapes,k", FORWARD_CASES, ids=[_case_id(c) for c in FORWARD_CASES])
def test_forward_matches_independent(dim, mats, shapes, k, backends=tuple(BACKENDS)):
    """The kernels' and the reference's outputs equal the transcription's (friction by k: 0, 0.7, sticky)."""
    frictions = [FRICTIONS[(k + j) % 3] for j in range(len(shapes))]
    sc, cols = build(dim, MATERIAL_SETS[mats], shapes, frictions, seed=7 * dim + k + 31 * len(mats))
    want = run_independent(sc, cols)
    for backend in backends:
        got = run_torchmpm(BACKENDS[backend], sc, cols)
        _assert_close(got, want, f"{backend} dim={dim} mats={mats} shapes={shapes} friction={frictions}")


def _leaves(sc, cols):
    out = {k: sc[k] for k in ("x", "v", "C", "F", "mass", "volume", "mu", "lam", "actuation") + PLASTIC
           if isinstance(sc[k], torch.Tensor)}
    for j, c in enumerate(cols):
        for k, t in c[1].items():
            if k == "Q" and c[0] == "half_space":
                continue
            out[f"col{j}.{k}"] = t
    return out


VARIANTS = ("name", "ids_per_particle", "scalar_params", "sticky_walls", "frictionless_walls", "one_pose")
VARIANT_CASES = ([(d, m, (), v) for d in (2, 3) for m in ("fluid", "snow", "sand", "von_mises") for v in ("name",)]
                 + [(d, "all", ("sphere", "height_field"), v) for d in (2, 3) for v in VARIANTS[1:]])


@pytest.mark.parametrize("dim,mats,shapes,variant", VARIANT_CASES, ids=[_case_id(c) for c in VARIANT_CASES])
def test_api_variants_match_independent(dim, mats, shapes, variant):
    """One material name, [N] ids and parameters, scalar plastic parameters, sticky / frictionless walls,
    one collider pose for the whole batch."""
    sc, cols = build(dim, MATERIAL_SETS[mats], shapes, [0.7, math.inf][:len(shapes)], seed=11 * dim,
                     variant=variant)
    want = run_independent(sc, cols)
    for backend, step in BACKENDS.items():
        _assert_close(run_torchmpm(step, sc, cols), want, f"{backend} dim={dim} {mats} {shapes} {variant}")


GRAD_CASES = ([(d, m, (), (), "") for d in (2, 3) for m in ("all", "fluid", "snow", "sand", "von_mises")]
              + [(d, "all", (s,), (fr,), "") for s in SHAPES + EDGE_SHAPES for d in _dims(s) for fr in (0.0, 0.7)]
              + [(d, "all", (s,), (math.inf,), "") for s in ("sphere", "box", "height_field") for d in (2, 3)]
              + [(d, "all", ("capsule", "sdf_grid", "half_space"), (0.7, 0.0, 0.3), v) for d in (2, 3)
                 for v in ("", "sticky_walls", "one_pose", "ids_per_particle")])


@pytest.mark.parametrize("dim,mats,shapes,frictions,variant", GRAD_CASES, ids=[_case_id(c) for c in GRAD_CASES])
def test_gradients_match_independent(dim, mats, shapes, frictions, variant):
    """The kernels' hand-derived backward equals autograd through the transcription (every input)."""
    sc, cols = build(dim, MATERIAL_SETS[mats], shapes, frictions, seed=3 * dim + len(mats), grad=True,
                     variant=variant)
    fallback_normal = any(s in ("sphere_centre", "capsule_axis", "sphere_surface") for s in shapes)
    _assert_gradients_close(sc, cols, run_independent(sc, cols), seed=5, rotations_only=fallback_normal)


def _assert_gradients_close(sc, cols, want_out, seed: int, rotations_only: bool = False) -> None:
    """Gradients of a random linear loss of the outputs, kernels' backward vs autograd through `want_out`.

    rotations_only: compare collider rotations' gradients along rotations only (the skew part of
    Q^T dL/dQ): where the normal falls back to the frame's axis Q e_1, which is unit only on
    rotations, the off-rotation components are not specified.
    """
    leaves = _leaves(sc, cols)
    got_out = run_torchmpm(torchmpm.mpm_step, sc, cols)
    g = torch.Generator().manual_seed(seed)
    weights = [torch.randn(o.shape, generator=g, dtype=D64) for o in want_out]
    names = list(leaves)
    gw = torch.autograd.grad(sum((w * o).sum() for w, o in zip(weights, want_out)), [leaves[n] for n in names],
                             allow_unused=True)
    gg = torch.autograd.grad(sum((w * o).sum() for w, o in zip(weights, got_out)), [leaves[n] for n in names],
                             allow_unused=True)
    for n, a, b in zip(names, gg, gw):
        a = torch.zeros_like(leaves[n]) if a is None else a
        b = torch.zeros_like(leaves[n]) if b is None else b
        if n.endswith(".Q") and rotations_only:
            Q = leaves[n].detach()
            a, b = (Q.transpose(-1, -2) @ t - t.transpose(-1, -2) @ Q for t in (a, b))
        err = float((a - b).abs().max())
        scale = float(b.abs().max()) + 1e-3
        assert err <= 1e-8 * scale, f"grad {n}: differs by {err:.3g} (scale {scale:.3g})"


# Repeated singular values (F = diag(a, a, b), F = I), where autograd through an SVD divides
# by s_i^2 - s_j^2: a single particle at rest without gravity keeps F* coaxial with F (its
# C' is G / m), so F* has the repeated values too. torchmpm's gradient there must match the
# limit, estimated by autograd through the transcription at values split by SPLIT and 2 SPLIT,
# extrapolated linearly (Richardson: error O(SPLIT^2) plus rounding O(eps / SPLIT)).
SPLIT = 1e-5
REPEATED_CASES = [  # (material id, singular values, yield stress scale, friction angle)
    (1, (1.0, 1.0, 1.0), 1.0, 30.0), (1, (0.97, 0.97, 1.06), 1.0, 30.0),
    (3, (0.97, 0.97, 1.06), 1.0, 30.0),
    (4, (1.0, 1.0, 1.0), 1.0, 30.0), (4, (0.97, 0.97, 1.005), 1.0, 30.0), (4, (1.001, 1.001, 0.99), 1.0, 30.0),
    (5, (0.97, 0.97, 1.06), 1.0, 30.0), (5, (0.95, 0.95, 0.97), 1.0, 30.0), (5, (1.02, 1.02, 1.03), 1.0, 30.0),
    (6, (1.0, 1.0, 1.0), 1.0, 30.0), (6, (0.97, 0.97, 1.06), 0.3, 30.0), (6, (0.97, 0.97, 1.06), 3.0, 30.0),
]


def _single_particle(dim, mat, svals, tau_scale, phi_deg, split, rotated):
    R = 12
    dx = 1.0 / R
    s = torch.tensor(svals[:dim] if dim == 3 else (svals[0], svals[0]), dtype=D64)
    s = s * torch.tensor([1.0, 1.0 + split, 1.0 - split][:dim], dtype=D64)
    Qr = _rot(dim, torch.Generator().manual_seed(2), 1.0) if rotated else torch.eye(dim, dtype=D64)
    F = (Qr @ torch.diag(s) @ Qr.T).expand(B, 1, dim, dim).clone()
    mu = torch.tensor([50.0], dtype=D64)
    e = torch.log(s)
    tau = float(2 * mu * (e - e.mean()).norm()) * tau_scale + 1e-3
    one = lambda val: torch.tensor([val], dtype=D64)  # noqa: E731
    sc = dict(x=torch.full((B, 1, dim), 0.51, dtype=D64), v=torch.zeros(B, 1, dim, dtype=D64),
              C=torch.zeros(B, 1, dim, dim, dtype=D64), F=F, mass=one(1e-3), volume=one(1e-3), mu=mu,
              lam=one(80.0), actuation=torch.zeros(B, 1, dim, dim, dtype=D64),
              material=torch.full((B, 1), mat), dx=dx, R=R, gravity=[0.0] * dim, yield_stress=one(tau),
              friction_angle=one(phi_deg), theta_c=one(0.025), theta_s=one(0.0075), xi=one(10.0), Jp=one(1.1))
    for k in ("F", "mu", "lam") + PLASTIC:
        sc[k].requires_grad_(True)
    return sc


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("case", REPEATED_CASES,
                         ids=[f"id{m}-s{'_'.join(map(str, s))}-tau{t}" for m, s, t, _ in REPEATED_CASES])
@pytest.mark.parametrize("rotated", [False, True])
def test_gradients_at_repeated_singular_values(dim, case, rotated):
    """Finite gradients at repeated singular values, equal to the limit from split values."""
    mat, svals, tau_scale, phi_deg = case
    names = ("F", "mu", "lam") + PLASTIC
    g = torch.Generator().manual_seed(9)
    weights = [torch.randn(shape, generator=g, dtype=D64)
               for shape in ((B, 1, dim), (B, 1, dim), (B, 1, dim, dim), (B, 1, dim, dim), (B, 1))]

    def grads(split, step):
        sc = _single_particle(dim, mat, svals, tau_scale, phi_deg, split, rotated)
        out = step(sc)
        gr = torch.autograd.grad(sum((w * o).sum() for w, o in zip(weights, out)), [sc[n] for n in names],
                                 allow_unused=True)
        return [torch.zeros_like(sc[n]) if t is None else t for n, t in zip(names, gr)]

    got = grads(0.0, lambda sc: run_torchmpm(torchmpm.mpm_step, sc, []))
    near = grads(SPLIT, lambda sc: run_independent(sc, []))
    far = grads(2 * SPLIT, lambda sc: run_independent(sc, []))
    for n, a, g1, g2 in zip(names, got, near, far):
        assert bool(torch.isfinite(a).all()), f"grad {n} not finite at repeated singular values"
        limit = 2 * g1 - g2
        err, scale = float((a - limit).abs().max()), float(limit.abs().max()) + 1e-3
        assert err <= 1e-5 * scale, f"grad {n}: differs by {err:.3g} from the limit (scale {scale:.3g})"


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", [0, 1])
def test_spacing_and_large_strain_match_independent(dim, seed):
    """dx other than 1 / R, 60 particles, strains up to 50%, every shape at once, sticky walls."""
    shapes = [s for s in SHAPES if dim in _dims(s)]
    frictions = [FRICTIONS[(seed + j) % 3] for j in range(len(shapes))]
    sc, cols = build(dim, MATERIAL_SETS["all"], shapes, frictions, seed=500 + seed, grad=True, R=14, N=60,
                     dx=0.07, strain=0.5)
    sc["wall_friction"] = math.inf
    want = run_independent(sc, cols)
    for backend, step in BACKENDS.items():
        got = run_torchmpm(step, sc, cols)
        _assert_close(got, want, f"{backend} dim={dim} seed={seed}")
    _assert_gradients_close(sc, cols, want, seed=seed)
