"""A bitwise fingerprint of the library's numbers, for refactors that must change none.

Rolls out a few steps of every material model (and a mix of all of them) with
every collider shape, in 2D and 3D, float32 and float64, through
:func:`torchmpm.mpm_step` and through a :class:`torchmpm.Simulator` built from a
robot on a sand bed, and records the final state and the gradients of a scalar
loss with respect to every input. ``--save FILE`` writes them; ``--compare FILE``
reports every array that differs in any bit, with its largest difference relative to
the array's largest entry (exit 1 if one does).

    python benchmarks/fingerprint.py --save /tmp/before.npz
    ... refactor ...
    python benchmarks/fingerprint.py --compare /tmp/before.npz
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Dict

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import torchmpm  # noqa: E402
from torchmpm.materials import MATERIALS  # noqa: E402

import collider_cases  # noqa: E402  (tests/collider_cases.py: every shape, posed in the cloud)
import helpers  # noqa: E402

PLASTIC_KW = dict(yield_stress=0.4, friction_angle=30.0, theta_c=2.5e-2, theta_s=7.5e-3, xi=10.0)


def _record(out: Dict[str, np.ndarray], tag: str, state: tuple, loss: torch.Tensor,
            wrt: Dict[str, torch.Tensor]) -> None:
    """The final ``(x, v, C, F)`` and the gradient of ``loss`` with respect to each of ``wrt`` under ``tag``."""
    grads = torch.autograd.grad(loss, list(wrt.values()), allow_unused=True)
    for i, k in enumerate("xvCF"):
        out[f"{tag}/{k}"] = state[i].detach().numpy()
    for k, g in zip(wrt, grads):
        if g is not None:
            out[f"{tag}/grad_{k}"] = g.numpy()


def _material_case(name: str, dim: int, dtype: torch.dtype, out: Dict[str, np.ndarray], steps: int = 3) -> None:
    inp = helpers.random_inputs(dim, B=2, N=24, dtype=dtype, seed=dim, lo=0.3, hi=0.6, deform=0.05, speed=0.3)
    kw = helpers.step_kwargs(dim, grid=12, dt=2e-3)
    N = inp["x"].shape[1]
    material = torch.arange(N) % len(MATERIALS) if name == "mixed" else name
    kw["material"] = material
    leaves = {k: inp[k].clone().requires_grad_(True) for k in ("x", "v", "C", "F", "mass", "mu", "lam", "actuation")}
    extra = {}
    if name in ("mixed", "snow", "sand", "von_mises"):
        extra = {k: torch.full((N,), v, dtype=dtype, requires_grad=True) for k, v in PLASTIC_KW.items()}
    Jp = torch.ones(2, N, dtype=dtype, requires_grad=True) if name in ("mixed", "snow") else None
    state = (leaves["x"], leaves["v"], leaves["C"], leaves["F"])
    jp = Jp
    for _ in range(steps):
        res = torchmpm.mpm_step(*state, mass=leaves["mass"], volume=inp["volume"], mu=leaves["mu"],
                                lam=leaves["lam"], actuation=leaves["actuation"], Jp=jp, **extra, **kw)
        state = res[:4]
        jp = res[4] if Jp is not None else None
    loss = sum((t.double() * (1 + torch.arange(t.numel(), dtype=torch.float64).reshape(t.shape) % 7)).sum()
               for t in state + ((jp,) if jp is not None else ()))
    wrt = {**leaves, **extra, **({"Jp": Jp} if Jp is not None else {})}
    _record(out, f"step/{name}/{dim}d/{str(dtype)[6:]}", state, loss, wrt)


def _collider_case(shape: str, dim: int, out: Dict[str, np.ndarray]) -> None:
    dtype = torch.float64
    inp = helpers.random_inputs(dim, B=2, N=24, dtype=dtype, seed=10 + dim, lo=0.3, hi=0.6, deform=0.05)
    kw = helpers.step_kwargs(dim, grid=12, dt=2e-3)
    p = {k: v.clone().requires_grad_(True) for k, v in collider_cases.pose(dim, moving=True).items()}
    col = collider_cases.make(shape, dim, 0.4, p)
    x = inp["x"].clone().requires_grad_(True)
    state = (x, inp["v"], inp["C"], inp["F"])
    for _ in range(2):
        state = torchmpm.mpm_step(*state, mass=inp["mass"], volume=inp["volume"], mu=inp["mu"], lam=inp["lam"],
                                  colliders=[col], **kw)[:4]
    loss = sum((t * (1 + torch.arange(t.numel(), dtype=dtype).reshape(t.shape) % 5)).sum() for t in state)
    wrt = {"x": x, **p}
    _record(out, f"collider/{shape}/{dim}d", state, loss, wrt)


def _simulator_case(out: Dict[str, np.ndarray]) -> None:
    from torchmpm.robot import beds, shapes

    dx = 1 / 32
    robot = shapes.box([0.3, 0.2], [0.15, 0.1], dx=dx, actuator="body") + beds.sand_bed([0.1, 0.1], [0.9, 0.18], dx=dx)
    sim = torchmpm.Simulator.from_robot(robot, grid=torchmpm.Grid(dx, 32), dt=5e-4, dtype=torch.float64)
    sim.make_parameter("E")
    res = sim.rollout(None, 20, lambda t, obs: torch.full((1, sim.n_actuators), 0.5, dtype=torch.float64))
    loss = res.state.x[..., 0].mean()
    loss.backward()
    out["simulator/x"] = res.state.x.detach().numpy()
    for name, prm in sim.named_parameters():
        out[f"simulator/grad_{name}"] = prm.grad.numpy()


def fingerprint() -> Dict[str, np.ndarray]:
    torch.manual_seed(0)
    out: Dict[str, np.ndarray] = {}
    for dim in (2, 3):
        for dtype in (torch.float64, torch.float32):
            for name in MATERIALS + ("mixed",):
                _material_case(name, dim, dtype, out)
        for shape in collider_cases.SHAPES:
            if dim in collider_cases.dims_of(shape):
                _collider_case(shape, dim, out)
    _simulator_case(out)
    return out


def _relative_difference(a, b) -> str:
    """max |a - b| / max |a| of two recorded arrays, as text (what a rounding change moved)."""
    if a is None or b is None or a.shape != b.shape:
        return "(missing or reshaped)"
    a64, b64 = a.astype(np.float64), b.astype(np.float64)
    scale = np.abs(a64).max() if a64.size else 0.0
    return f"(max relative {np.abs(a64 - b64).max() / scale if scale > 0 else float(np.abs(b64).max()):.1e})"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--save", type=Path)
    g.add_argument("--compare", type=Path)
    args = ap.parse_args()
    fp = fingerprint()
    if args.save:
        np.savez(args.save, **fp)
        print(f"{len(fp)} arrays written to {args.save}")
        return 0
    ref = dict(np.load(args.compare))
    bad = sorted(set(ref) ^ set(fp))
    bad += [k for k in sorted(set(ref) & set(fp))
            if ref[k].dtype != fp[k].dtype or ref[k].shape != fp[k].shape or ref[k].tobytes() != fp[k].tobytes()]
    for k in bad:
        print("differs:", k, _relative_difference(ref.get(k), fp.get(k)))
    print(f"{len(fp)} arrays, {len(bad)} differ from {args.compare}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
