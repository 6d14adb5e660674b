"""Runs the CUDA backend's pipeline and kernels on the CPU (std::thread emulation,
see emu.h) and compares them with the CPU backend. No GPU needed.

    python .ci/cuda_emu/check_emu.py          # after building torchmpm (CPU)
    python .ci/cuda_emu/check_emu.py --quick
    python .ci/cuda_emu/check_emu.py --asan   # out-of-bounds accesses (AddressSanitizer)

What it covers: the binning (counting sort, tiles, occupied-tile list), the
shared-memory P2G and its halo flush, G2P and the backward from the halos, the
out-of-grid error and its message, the skip-check NaN path, N = 0, batches,
every material (and a mixed scene with a material per particle, the plastic
parameters and snow's Jp, alone and against colliders), the Kelvin-Voigt viscosity and its gradient, dim 2 and 3,
float32 and float64, needs_grad subsets, every
collider shape and their gradients (owned-node tile sums, the tile-order reduce), the colliders'
impulses (free bodies) and their cotangent, multi-field contact (two and three fields, sticky and
finite pair coefficients, with and without the gap criterion, with colliders and impulses, the
gradient of the pair coefficients). What it
cannot cover: warp intrinsics (the emulation takes the plain-atomic branch),
launch configuration limits, real GPU memory, performance.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import torch
from torch.utils.cpp_extension import load

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT / "tests"))

import torchmpm  # noqa: E402
from torchmpm.materials import MATERIAL_IDS, MATERIALS  # noqa: E402


def build(asan: bool = False):
    t = time.time()
    build_dir = HERE / "build" / "asan" if asan else HERE / "build"
    build_dir.mkdir(parents=True, exist_ok=True)
    san = ["-fsanitize=address", "-fno-omit-frame-pointer", "-g"] if asan else []
    load(name="torchmpm_emu_asan" if asan else "torchmpm_emu", sources=[str(HERE / "emu_ops.cpp")],
         extra_include_paths=[str(ROOT / "csrc" / "include"), str(ROOT / "csrc")],
         extra_cflags=["-O1" if asan else "-O2", "-std=c++20", "-DTORCHMPM_CUDA_EMULATION", "-include",
                       str(HERE / "emu.h"), "-pthread", "-Wall", "-Wno-unused-variable", "-Wno-unknown-pragmas"]
         + san, extra_ldflags=["-pthread"] + san, build_directory=str(build_dir), is_python_module=False,
         verbose=False)
    print(f"built torchmpm_emu{' (ASan)' if asan else ''} in {time.time() - t:.0f} s")


def inputs(dim, B, N, dtype, *, lo=0.3, hi=0.7, act=True, seed=0, deform=0.1, material="neo_hookean",
           viscous=False):
    """Op inputs; plastic parameters [B, N, 5], Jp and (material "mixed") material_id when the model reads them;
    with viscous, a viscosity [B, N] (some particles at 0)."""
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.rand(*s, generator=g, dtype=torch.float64)  # noqa: E731
    n = lambda *s: torch.randn(*s, generator=g, dtype=torch.float64)  # noqa: E731
    eye = torch.eye(dim, dtype=torch.float64)
    d = dict(x=lo + (hi - lo) * r(B, N, dim), v=n(B, N, dim), C=0.5 * n(B, N, dim, dim),
             F=eye + deform * n(B, N, dim, dim), mass=0.5 + r(B, N), volume=0.5 + r(B, N),
             mu=1.0 + 10 * r(B, N), lam=1.0 + 10 * r(B, N), actuation=n(B, N, dim, dim) if act else None,
             plastic=None, Jp=None)
    if material in ("snow", "sand", "von_mises", "mixed"):
        lo_hi = torch.tensor([[0.3, 25.0, 0.02, 0.005, 5.0], [1.0, 40.0, 0.03, 0.01, 10.0]], dtype=torch.float64)
        d["plastic"] = lo_hi[0] + (lo_hi[1] - lo_hi[0]) * r(B, N, 5)
    if material in ("snow", "mixed"):
        d["Jp"] = 0.95 + 0.1 * r(B, N)
    out = {k: None if t is None else t.to(dtype).contiguous() for k, t in d.items()}
    out["material_id"] = None
    if material == "mixed":
        out["material_id"] = torch.randint(0, len(MATERIALS), (B, N), generator=g, dtype=torch.int32)
    out["viscosity"] = None
    if viscous:
        eta = 0.05 * r(B, N)
        eta[:, ::5] = 0.0
        out["viscosity"] = eta.to(dtype).contiguous()
    return out


def cfg(dim, *, grid=12, dt=1e-3, bound=2, friction=0.0, material="neo_hookean"):
    res = [grid] * dim if isinstance(grid, int) else list(grid)
    return dict(dx=1.0 / res[0], dt=dt, grid_res=res, gravity=[0.0, -9.8, 0.0][:dim], bound=bound,
                friction=friction, material=-1 if material == "mixed" else MATERIAL_IDS[material])


STATE = ("x", "v", "C", "F")
PARAMS = ("mass", "volume", "mu", "lam", "actuation")
MATERIAL_INPUTS = ("material_id", "plastic", "Jp")
NEEDS = 13  # x, v, C, F, mass, volume, mu, lam, actuation, collider_params, plastic, Jp, viscosity


def fwd(ns, s, c):
    """(x, v, C, F, Jp, F_trial, impulse)."""
    return ns.mpm_step_forward(*(s[k] for k in STATE + PARAMS), c["dx"], c["dt"], c["grid_res"], c["gravity"],
                               c["bound"], c["friction"], c["material"], c.get("collider_params"),
                               c.get("collider_data"), *(s.get(k) for k in MATERIAL_INPUTS), s.get("viscosity"))


def bwd(ns, cot, s, c, needs):
    """cot: cotangents of (x, v, C, F) and optionally of Jp; F_trial comes from ns's own forward.
    needs: 9 flags (x .. actuation), 10 with collider_params, or more up to all 13."""
    needs = list(needs) + [False] * (NEEDS - len(needs))
    F_trial = fwd(ns, s, c)[5]
    grad_Jp = cot[4] if len(cot) > 4 else None
    return ns.mpm_step_backward(*cot[:4], *(s[k] for k in STATE + PARAMS), c["dx"], c["dt"], c["grid_res"],
                                c["gravity"], c["bound"], c["friction"], c["material"], c.get("collider_params"),
                                c.get("collider_data"), *(s.get(k) for k in MATERIAL_INPUTS),
                                F_trial if F_trial.numel() else None, grad_Jp, needs, s.get("viscosity"))


def rel(a, b):
    if a.numel() == 0 and b.numel() == 0:
        return 0.0
    scale = b.abs().max().clamp_min(1e-300)
    return float((a - b).abs().max() / scale)


failures = []


def EMU():
    """The emulated ops (whichever build is loaded)."""
    return torch.ops.torchmpm_emu


def expect(ok, what):
    if not ok:
        failures.append(what)
        print("FAIL", what)


def compare(tag, got, want, tol, floor=0.0):
    """Max abs difference relative to max |want| (at least `floor`), per output."""
    for name, a, b in zip(("x", "v", "C", "F", "mass", "volume", "mu", "lam", "S", "colliders", "plastic", "Jp",
                           "viscosity"), got, want):
        if a.shape != b.shape:
            expect(False, f"{tag} {name}: shape {tuple(a.shape)} vs {tuple(b.shape)}")
            continue
        if a.numel() and not torch.isfinite(a).all():
            expect(False, f"{tag} {name}: non-finite values")
            continue
        e = rel(a, b) if floor == 0.0 or a.numel() == 0 else \
            float((a - b).abs().max()) / max(float(b.abs().max()), floor)
        expect(e <= tol, f"{tag} {name}: rel err {e:.2e} > {tol:.0e}")


def compare_steps(tag, s, c, steps, tol):
    """``steps`` forward steps of the emulated and the CPU op from the state ``s``, compared after each."""
    emu, cpu = EMU(), torch.ops.torchmpm
    se, sc = dict(s), dict(s)
    for k in range(steps):
        oe, oc = fwd(emu, se, c), fwd(cpu, sc, c)
        compare(f"{tag} forward step {k}", oe[:4], oc[:4], tol)
        for name, a, b in zip(("Jp", "F_trial"), oe[4:], oc[4:]):
            expect(a.shape == b.shape and rel(a, b) <= tol, f"{tag} forward step {k} {name}")
        se.update(zip(STATE, oe))
        sc.update(zip(STATE, oc))
        if s.get("Jp") is not None:
            se["Jp"], sc["Jp"] = oe[4], oc[4]


def check_step(dim, material, dtype, *, act, B=2, N=200, grid=12, friction=0.0, seed=0, lo=0.2, hi=0.8,
               steps=1, needs=None, bound=2, viscous=False):
    emu, cpu = EMU(), torch.ops.torchmpm
    s = inputs(dim, B, N, dtype, act=act, seed=seed, lo=lo, hi=hi, material=material, viscous=viscous)
    c = cfg(dim, grid=grid, material=material, friction=friction, bound=bound)
    tol = 1e-11 if dtype == torch.float64 else 2e-4
    tag = (f"dim={dim} {material} {str(dtype)[6:]} act={act} B={B} N={N} grid={grid} friction={friction}"
           + (" viscous" if viscous else ""))
    compare_steps(tag, s, c, steps, tol)
    g = torch.Generator().manual_seed(seed + 1)
    cot = [torch.randn(s[k].shape, generator=g, dtype=torch.float64).to(dtype) for k in STATE + ("Jp",)
           if s[k] is not None]
    needs = needs or [True] * 8 + [act, False, s["plastic"] is not None, s["Jp"] is not None, viscous]
    ge, gc = bwd(emu, cot, s, c, needs), bwd(cpu, cot, s, c, needs)
    if viscous and len(needs) > 12 and needs[12]:
        expect(float(gc[12].abs().max()) > 0, f"{tag}: no viscosity gradient")
    compare(f"{tag} backward needs={''.join('1' if n else '0' for n in needs)}", ge, gc, tol * 10)


def check_errors():
    emu, cpu = EMU(), torch.ops.torchmpm
    for dim in (2, 3):
        s = inputs(dim, 3, 50, torch.float64, act=False)
        s["x"][1, 7, 0] = 0.02    # base -1 on a grid of 12: out
        s["x"][2, 3, dim - 1] = 0.97  # base + 2 > R - 1
        s["x"][2, 9, 0] = float("nan")
        c = cfg(dim)
        msgs = []
        for ns in (emu, cpu):
            try:
                fwd(ns, s, c)
                msgs.append(None)
            except ValueError as e:
                msgs.append(str(e).split("\n")[0])
        expect(msgs[0] is not None and msgs[0] == msgs[1], f"out-of-grid dim={dim}: {msgs[0]!r} vs {msgs[1]!r}")
        expect(msgs[0] is not None and "stencil outside the grid" in msgs[0] and "particle 7 of batch 1" in msgs[0]
               and msgs[0].startswith("3 particle(s)"), f"out-of-grid message dim={dim}: {msgs[0]!r}")
        cot = [torch.ones_like(s[k]) for k in STATE]
        try:
            bwd(emu, cot, s, c, [True] * 8 + [False])
            expect(False, "backward did not raise out of grid")
        except ValueError as e:
            expect("stencil outside the grid" in str(e), f"backward out-of-grid message: {e}")
        # Skip-check mode: no error, NaN for the bad particles, the rest finite.
        os.environ["TORCHMPM_CUDA_SKIP_GRID_CHECK"] = "1"
        try:
            out = fwd(emu, s, c)
            grads = bwd(emu, cot, s, c, [True] * 8 + [False])
        finally:
            del os.environ["TORCHMPM_CUDA_SKIP_GRID_CHECK"]
        bad = torch.zeros(3, 50, dtype=torch.bool)
        bad[1, 7] = bad[2, 3] = bad[2, 9] = True
        for t in list(out[:4]) + list(grads[:8]):
            flat = t.reshape(3, 50, -1)
            expect(bool(torch.isnan(flat[bad]).all()), "skip-check: bad particles not NaN")
            expect(bool(torch.isfinite(flat[~bad]).all()), "skip-check: good particles not finite")


def check_edge_cases():
    emu, cpu = EMU(), torch.ops.torchmpm
    for dim in (2, 3):
        s = inputs(dim, 2, 0, torch.float64, act=True)
        c = cfg(dim)
        out = fwd(emu, s, c)
        expect(all(t.shape == s[k].shape for t, k in zip(out, STATE)), "N=0 forward shapes")
        cot = [torch.zeros_like(s[k]) for k in STATE]
        g = bwd(emu, cot, s, c, [True] * 9)
        expect(len(g) == NEEDS and g[0].shape == s["x"].shape, "N=0 backward shapes")
        # Non-cubic grid; everything in one tile; particles in the last tiles.
        for grid, lo, hi in (((10, 17, 13)[:dim], 0.25, 0.5), (12, 0.45, 0.5), (9, 0.62, 0.72)):
            s = inputs(dim, 1, 60, torch.float64, act=False, lo=lo, hi=hi)
            c = cfg(dim, grid=grid)
            compare(f"grid={grid} lo={lo} forward", fwd(emu, s, c)[:4], fwd(cpu, s, c)[:4], 1e-11)
    # Bitwise deterministic: across runs, and whatever the number of tile blocks
    # (the skip-check path strides blocks over the tiles; catches races too).
    for dim, material in ((2, "fixed_corotated"), (3, "fixed_corotated"), (3, "mixed")):
        s = inputs(dim, 2, 400, torch.float64, act=True, seed=5, material=material)
        c = cfg(dim, material=material)
        cot = [torch.randn_like(s[k]) for k in STATE + ("Jp",) if s[k] is not None]
        all_needs = [True] * 9 + [False, s["plastic"] is not None, s["Jp"] is not None]
        runs = []
        for blocks in (None, "1", "2", "7"):
            if blocks is not None:
                os.environ["TORCHMPM_CUDA_SKIP_GRID_CHECK"] = "1"
                os.environ["TORCHMPM_EMU_TILE_BLOCKS"] = blocks
            try:
                runs.append(list(fwd(emu, s, c)) + list(bwd(emu, cot, s, c, all_needs)))
            finally:
                os.environ.pop("TORCHMPM_CUDA_SKIP_GRID_CHECK", None)
                os.environ.pop("TORCHMPM_EMU_TILE_BLOCKS", None)
        runs.append(list(fwd(emu, s, c)) + list(bwd(emu, cot, s, c, all_needs)))
        for r in runs[1:]:
            expect(all(torch.equal(a, b) for a, b in zip(runs[0], r)),
                   f"dim={dim} {material}: not bitwise deterministic")


def collider_scene(dim, dtype, B, batched, *, seed, material="neo_hookean"):
    """``(inputs, colliders, cfg)``: 200 particles and every collider shape of the dimension at once
    (nodes inside several of them chain the projections), moving, with each friction kind; with
    ``batched``, every other shape's pose batched."""
    from collider_cases import SHAPES, dims_of, make, pose  # tests/collider_cases.py
    from torchmpm.colliders import pack_colliders

    s = inputs(dim, B, 200, dtype, act=True, lo=0.3, hi=0.6, seed=seed, material=material)
    frictions = (0.0, 0.5, float("inf"))
    cs = []
    for i, shape in enumerate(sh for sh in SHAPES if dim in dims_of(sh)):
        p = {k: v.to(dtype) for k, v in pose(dim, True, batch=B if batched and i % 2 == 0 else 0).items()}
        p["position"] = p["position"] + 0.01 * i
        cs.append(make(shape, dim, frictions[i % 3], p))
    cp, cd = pack_colliders(cs, s["x"])
    return s, cs, dict(cfg(dim, grid=12, friction=0.3, material=material), collider_params=cp.detach(),
                       collider_data=cd)


def check_colliders(dim, dtype, *, steps, batched=False, material="neo_hookean"):
    """Every collider shape of the dimension at once (nodes inside several of them chain the
    projections), moving, with each friction kind; forward over steps and the backward with the
    collider gradients (and, material "mixed", the material gradients)."""
    emu, cpu = EMU(), torch.ops.torchmpm
    B = 2
    s, _, c = collider_scene(dim, dtype, B, batched, seed=dim, material=material)
    tol = 1e-11 if dtype == torch.float64 else 2e-4
    tag = f"colliders dim={dim} {str(dtype)[6:]} batched={batched} {material}"
    compare_steps(tag, s, c, steps, tol)
    g = torch.Generator().manual_seed(7)
    cot = [torch.randn(s[k].shape, generator=g, dtype=torch.float64).to(dtype) for k in STATE + ("Jp",)
           if s[k] is not None]
    needs = [True] * 10 + [s["plastic"] is not None, s["Jp"] is not None]
    ge, gc = bwd(emu, cot, s, c, needs), bwd(cpu, cot, s, c, needs)
    expect(float(gc[9].abs().max()) > 0, f"{tag}: no collider gradient")
    compare(f"{tag} backward", ge, gc, tol * 10)
    runs = [bwd(emu, cot, s, c, needs)[9] for _ in range(2)]
    os.environ["TORCHMPM_CUDA_SKIP_GRID_CHECK"] = "1"
    os.environ["TORCHMPM_EMU_TILE_BLOCKS"] = "2"
    try:
        runs.append(bwd(emu, cot, s, c, needs)[9])
    finally:
        os.environ.pop("TORCHMPM_CUDA_SKIP_GRID_CHECK", None)
        os.environ.pop("TORCHMPM_EMU_TILE_BLOCKS", None)
    expect(all(torch.equal(runs[0], r) for r in runs), f"{tag}: collider gradient not bitwise deterministic")


def check_impulses(dim, dtype, *, batched=False):
    """The impulse each collider receives from the grid (the forward's seventh output, free bodies) and
    the backward with its cotangent (grad_impulse): every collider shape at once, each friction kind."""
    emu, cpu = EMU(), torch.ops.torchmpm
    B = 2
    s, cs, c = collider_scene(dim, dtype, B, batched, seed=dim + 3)
    tol = 1e-11 if dtype == torch.float64 else 2e-4
    tag = f"impulses dim={dim} {str(dtype)[6:]} batched={batched}"

    def forward(ns):
        return ns.mpm_step_forward(*(s[k] for k in STATE + PARAMS), c["dx"], c["dt"], c["grid_res"], c["gravity"],
                                   c["bound"], c["friction"], c["material"], c["collider_params"],
                                   c["collider_data"], None, None, None, None, collider_impulse=True)

    ie, ic = forward(emu)[6], forward(cpu)[6]
    expect(tuple(ie.shape) == (B, len(cs), 8), f"{tag}: impulse shape {tuple(ie.shape)}")
    expect(float(ic[..., 6].min()) > 0, f"{tag}: a collider touches no node")
    expect(rel(ie, ic) <= tol, f"{tag} forward: rel err {rel(ie, ic):.2e}")
    g = torch.Generator().manual_seed(11)
    cot = [torch.randn(s[k].shape, generator=g, dtype=torch.float64).to(dtype) for k in STATE]
    g_imp = torch.randn(B, len(cs), 8, generator=g, dtype=torch.float64).to(dtype)
    needs = [True] * 10 + [False] * 3

    def backward(ns):
        return ns.mpm_step_backward(*cot, *(s[k] for k in STATE + PARAMS), c["dx"], c["dt"], c["grid_res"],
                                    c["gravity"], c["bound"], c["friction"], c["material"], c["collider_params"],
                                    c["collider_data"], None, None, None, None, None, needs, None, g_imp)

    ge, gc = backward(emu), backward(cpu)
    plain = cpu.mpm_step_backward(*cot, *(s[k] for k in STATE + PARAMS), c["dx"], c["dt"], c["grid_res"],
                                  c["gravity"], c["bound"], c["friction"], c["material"], c["collider_params"],
                                  c["collider_data"], None, None, None, None, None, needs, None, None)
    expect(rel(gc[9], plain[9]) > 1e-6, f"{tag}: grad_impulse changes no collider gradient")
    compare(f"{tag} backward", ge, gc, tol * 10)
    os.environ["TORCHMPM_CUDA_SKIP_GRID_CHECK"] = "1"
    os.environ["TORCHMPM_EMU_TILE_BLOCKS"] = "2"
    try:
        again = forward(emu)[6]
    finally:
        os.environ.pop("TORCHMPM_CUDA_SKIP_GRID_CHECK", None)
        os.environ.pop("TORCHMPM_EMU_TILE_BLOCKS", None)
    expect(torch.equal(again, ie), f"{tag}: impulses not bitwise deterministic")


def field_scene(dim, dtype, *, K, B=2, N=240, seed=0, c=0.4, material="neo_hookean"):
    """``(inputs, field [B, N] int32, friction [K, K])``: particles in a small cloud, each of a random
    field, so that many nodes are shared by two or three fields; the pair (0, 1) sticky when c is inf."""
    s = inputs(dim, B, N, dtype, act=True, seed=seed, lo=0.35, hi=0.6, material=material)
    g = torch.Generator().manual_seed(seed + 100)
    field = torch.randint(0, K, (B, N), generator=g, dtype=torch.int32)
    fr = torch.full((K, K), 0.3, dtype=torch.float64)
    fr[0, 1] = fr[1, 0] = c
    fr += 0.1 * torch.arange(K * K, dtype=torch.float64).reshape(K, K).triu(2)
    fr = (fr.triu(1) + fr.triu(1).T).to(dtype).contiguous()
    return s, field, fr


def check_fields(dim, dtype, *, K=2, c=0.4, h=None, steps=1, with_colliders=False, impulses=False,
                 material="neo_hookean"):
    """The step with multi-field contact: forward over steps and the backward (every gradient and the
    pair coefficients'), against the CPU backend; bitwise the same for any number of tile blocks."""
    emu, cpu = EMU(), torch.ops.torchmpm
    s, field, fr = field_scene(dim, dtype, K=K, seed=dim + K, c=c, material=material)
    c_ = cfg(dim, grid=12, friction=0.3, material=material)
    if with_colliders:
        _, _, cc = collider_scene(dim, dtype, 2, False, seed=dim + 7, material=material)
        c_ = dict(c_, collider_params=cc["collider_params"], collider_data=cc["collider_data"])
    tol = 1e-11 if dtype == torch.float64 else 2e-4
    tag = (f"fields dim={dim} K={K} {str(dtype)[6:]} c={c} h={h} colliders={with_colliders} impulses={impulses} "
           f"{material}")
    extra = dict(field=field, field_friction=fr, field_contact_distance=h)

    def forward(ns, st):
        return ns.mpm_step_forward(*(st[k] for k in STATE + PARAMS), c_["dx"], c_["dt"], c_["grid_res"],
                                   c_["gravity"], c_["bound"], c_["friction"], c_["material"],
                                   c_.get("collider_params"), c_.get("collider_data"),
                                   *(st.get(k) for k in MATERIAL_INPUTS), None, collider_impulse=impulses, **extra)

    se, sc = dict(s), dict(s)
    for k in range(steps):
        oe, oc = forward(emu, se), forward(cpu, sc)
        compare(f"{tag} forward step {k}", oe[:4], oc[:4], tol)
        expect(rel(oe[6], oc[6]) <= tol, f"{tag} forward step {k} impulses")
        se.update(zip(STATE, oe))
        sc.update(zip(STATE, oc))
        if s.get("Jp") is not None:
            se["Jp"], sc["Jp"] = oe[4], oc[4]
    g = torch.Generator().manual_seed(5)
    cot = [torch.randn(s[k].shape, generator=g, dtype=torch.float64).to(dtype) for k in STATE]
    g_imp = None
    if impulses:
        g_imp = torch.randn(2, c_["collider_params"].shape[1], 8, generator=g, dtype=torch.float64).to(dtype)
    needs = [True] * 9 + [with_colliders, s["plastic"] is not None, s["Jp"] is not None, False, True]

    def backward(ns):
        F_trial = forward(ns, s)[5]
        return ns.mpm_step_backward(*cot, *(s[k] for k in STATE + PARAMS), c_["dx"], c_["dt"], c_["grid_res"],
                                    c_["gravity"], c_["bound"], c_["friction"], c_["material"],
                                    c_.get("collider_params"), c_.get("collider_data"),
                                    *(s.get(k) for k in MATERIAL_INPUTS), F_trial if F_trial.numel() else None, None,
                                    needs, None, g_imp, **extra)

    ge, gc = backward(emu), backward(cpu)
    expect(len(gc) == 14 and float(gc[13].abs().max()) > 0, f"{tag}: no pair coefficient gradient")
    compare(f"{tag} backward", ge, gc, tol * 10)
    expect(rel(ge[13], gc[13]) <= tol * 10, f"{tag} backward field_friction: rel err {rel(ge[13], gc[13]):.2e}")
    runs = [list(forward(emu, s)) + list(backward(emu))]
    os.environ["TORCHMPM_CUDA_SKIP_GRID_CHECK"] = "1"
    for blocks in ("1", "2", "7"):
        os.environ["TORCHMPM_EMU_TILE_BLOCKS"] = blocks
        try:
            runs.append(list(forward(emu, s)) + list(backward(emu)))
        finally:
            os.environ.pop("TORCHMPM_EMU_TILE_BLOCKS", None)
    os.environ.pop("TORCHMPM_CUDA_SKIP_GRID_CHECK", None)
    for r in runs[1:]:
        expect(all(torch.equal(a, b) for a, b in zip(runs[0], r)), f"{tag}: not bitwise deterministic")


def check_cube(dim, steps):
    """A falling-cube scene (docs/benchmarks.md (scenes), scaled down) over several steps."""
    emu, cpu = EMU(), torch.ops.torchmpm
    R = 32 if dim == 3 else 64
    dx = 1.0 / R
    n_side = 12 if dim == 3 else 24
    corner = torch.tensor([0.3, 0.4, 0.3][:dim], dtype=torch.float64)
    axes = [torch.arange(n_side, dtype=torch.float64)] * dim
    k = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim)
    x = (corner + (k + 0.5) * dx / 2)[None].contiguous()
    N = x.shape[1]
    E, nu = 1000.0, 0.3
    mu, lam = E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))
    Vp = (dx / 2) ** dim
    s = dict(x=x, v=torch.tensor([0.0, -1.0, 0.0][:dim], dtype=torch.float64).expand(1, N, dim).contiguous(),
             C=torch.zeros(1, N, dim, dim, dtype=torch.float64),
             F=torch.eye(dim, dtype=torch.float64).expand(1, N, dim, dim).contiguous(),
             mass=torch.full((1, N), Vp, dtype=torch.float64), volume=torch.full((1, N), Vp, dtype=torch.float64),
             mu=torch.full((1, N), mu, dtype=torch.float64), lam=torch.full((1, N), lam, dtype=torch.float64),
             actuation=None)
    c = dict(dx=dx, dt=1e-4 * 64 / R / 2, grid_res=[R] * dim, gravity=[0.0, -9.8, 0.0][:dim], bound=3,
             friction=0.0, material=0)
    se, sc = dict(s), dict(s)
    for _ in range(steps):
        se.update(zip(STATE, fwd(emu, se, c)))
        sc.update(zip(STATE, fwd(cpu, sc, c)))
    # C stays 0 up to rounding in a uniformly moving cube: compare on the scale of |v| / dx.
    compare(f"cube dim={dim} N={N} {steps} steps", [se[k] for k in STATE], [sc[k] for k in STATE], 1e-11,
            floor=1.0)
    cot = [torch.randn_like(s[k]) for k in STATE]
    compare(f"cube dim={dim} backward", bwd(emu, cot, s, c, [True] * 8 + [False]),
            bwd(cpu, cot, s, c, [True] * 8 + [False]), 1e-10, floor=100.0)  # d/d(mass, mu, lam): 0 + rounding here


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--asan", action="store_true",
                    help="AddressSanitizer build (re-runs itself with libasan preloaded; skips the error checks, "
                         "whose C++ exceptions the preloaded runtime cannot intercept)")
    args = ap.parse_args()
    if args.asan and os.environ.get("TORCHMPM_EMU_ASAN_CHILD") != "1":
        import subprocess  # noqa: PLC0415

        libasan = subprocess.run(["gcc", "-print-file-name=libasan.so"], capture_output=True, text=True,
                                 check=True).stdout.strip()
        env = dict(os.environ, LD_PRELOAD=libasan, ASAN_OPTIONS="detect_leaks=0", TORCHMPM_EMU_ASAN_CHILD="1")
        sys.exit(subprocess.run([sys.executable] + sys.argv, env=env).returncode)
    build(asan=args.asan)
    t = time.time()
    if not args.asan:
        check_errors()
    check_edge_cases()
    dims = (2, 3)
    for dim in dims:
        for material in MATERIALS:
            for act in (False, True):
                check_step(dim, material, torch.float64, act=act, steps=1 if args.quick else 3)
        check_step(dim, "neo_hookean", torch.float32, act=True)
        check_step(dim, "fixed_corotated", torch.float64, act=True, B=3, N=150, friction=0.5, lo=0.06, hi=0.86,
                   bound=3)
        check_step(dim, "linear", torch.float64, act=False, B=1, N=150, friction=float("inf"), lo=0.06, hi=0.86,
                   bound=3)
        check_step(dim, "neo_hookean", torch.float64, act=True, needs=[True, False, False, True, False, True, False,
                                                                       True, True])
        check_step(dim, "neo_hookean", torch.float64, act=True, needs=[False] * 4 + [True] * 5)
        # A material per particle: every model, plastic parameters and Jp, their gradients, subsets of them.
        check_step(dim, "mixed", torch.float64, act=True, steps=1 if args.quick else 3)
        check_step(dim, "mixed", torch.float32, act=False, B=3, N=150, friction=0.5, lo=0.06, hi=0.86, bound=3)
        check_step(dim, "mixed", torch.float64, act=False, needs=[False] * 10 + [True, False])
        check_step(dim, "mixed", torch.float64, act=True, needs=[False, True, False, False, False, False, True, False,
                                                                 False, False, False, True])
        # Kelvin-Voigt viscosity: elastic (SIMD path on the CPU), fluid, a mixed scene; gradient subsets.
        for material in ("neo_hookean", "fluid", "mixed"):
            check_step(dim, material, torch.float64, act=True, steps=1 if args.quick else 3, viscous=True)
        check_step(dim, "fixed_corotated", torch.float32, act=True, viscous=True)
        check_step(dim, "sand", torch.float64, act=False, viscous=True,
                   needs=[False, False, True, False, False, False, False, False, False, False, False, False, True])
        check_colliders(dim, torch.float64, steps=1 if args.quick else 3)
        check_colliders(dim, torch.float64, steps=1, batched=True)
        check_colliders(dim, torch.float32, steps=1)
        check_colliders(dim, torch.float64, steps=1, material="mixed")
        check_impulses(dim, torch.float64)
        check_impulses(dim, torch.float64, batched=True)
        check_impulses(dim, torch.float32)
        # Multi-field contact: two and three fields, sticky and finite, gap criterion on and off.
        check_fields(dim, torch.float64, K=2, c=0.4, steps=1 if args.quick else 3)
        check_fields(dim, torch.float64, K=3, c=float("inf"), h=1.0 / 12)
        check_fields(dim, torch.float64, K=3, c=0.4, h=None, material="mixed")
        check_fields(dim, torch.float32, K=2, c=0.4, h=1.0 / 12)
        check_fields(dim, torch.float64, K=2, c=0.4, with_colliders=True, impulses=True)
        if not args.quick:
            check_cube(dim, steps=5)
    print(f"checks took {time.time() - t:.0f} s; launches: {EMU().n_launches()}")
    if failures:
        print(f"{len(failures)} FAILURE(S)")
        sys.exit(1)
    print("all emulated CUDA checks passed")


if __name__ == "__main__":
    main()
