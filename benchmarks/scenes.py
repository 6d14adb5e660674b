"""The benchmark scenes of docs/benchmarks.md (scenes), built as step inputs, and a rollout of them."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Optional

import numpy as np
import torch

import torchmpm
from torchmpm.colliders import HalfSpace
from torchmpm.materials import MATERIALS
from torchmpm.physics import lame_parameters

# name: (dim, lattice points per axis, grid nodes per axis, dx, dt)
SCENES = {
    "cube2d-6k": (2, 80, 128, 1 / 128, 1e-4),
    "cube3d-8k": (3, 20, 64, 1 / 64, 1e-4),
    "cube3d-64k": (3, 40, 64, 1 / 64, 1e-4),
    "cube3d-512k": (3, 80, 128, 1 / 128, 5e-5),
}


@dataclass
class Scene:
    name: str
    state: tuple   # (x, v, C, F): [1, N, dim], [1, N, dim], [1, N, dim, dim] x2; snow adds Jp [1, N]
    kwargs: dict   # the remaining mpm_step arguments
    groups: Dict[str, slice] = field(default_factory=dict)  # named particle ranges (mpm128: its three materials)

    @property
    def n_particles(self) -> int:
        return self.state[0].shape[1]


def rollout(scene: Scene, state: tuple, steps: int) -> tuple:
    """``steps`` calls of ``torchmpm.mpm_step`` from ``state`` (a 5th entry is snow's Jp, carried along)."""
    for _ in range(steps):
        jp = {"Jp": state[4]} if len(state) == 5 else {}
        state = torchmpm.mpm_step(*state[:4], **scene.kwargs, **jp)
    return state


def _cube(name: str, dim: int, n: int, res: int, dx: float, dt: float, corner_y: float, E: float, nu: float,
          material: str, dtype: torch.dtype, device: str, **params) -> Scene:
    """A cube of n^dim particles on a lattice of spacing dx/2, lowest corner (0.3, corner_y[, 0.3]), falling at 1."""
    rho = 1.0
    h = dx / 2
    corner = torch.full((dim,), 0.3, dtype=torch.float64)
    corner[1] = corner_y
    axes = [torch.arange(n, dtype=torch.float64)] * dim
    k = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim)
    x = (corner + (k + 0.5) * h).to(dtype).unsqueeze(0).to(device)
    N = x.shape[1]
    v = torch.zeros_like(x)
    v[..., 1] = -1.0
    C = torch.zeros(1, N, dim, dim, dtype=dtype, device=device)
    F = torch.eye(dim, dtype=dtype, device=device).expand(1, N, dim, dim).contiguous()
    vol = h ** dim
    full = lambda val: torch.full((N,), val, dtype=dtype, device=device)  # noqa: E731
    mu, lam = lame_parameters(E, nu)
    gravity = [0.0] * dim
    gravity[1] = -9.8
    kwargs = dict(mass=full(rho * vol), volume=full(vol), mu=full(mu), lam=full(lam), dx=dx, dt=dt, grid_res=res,
                  gravity=gravity, bound=3, friction=0.0, material=material, **params)
    return Scene(name, (x, v, C, F), kwargs)


def falling_cube(name: str, dtype: torch.dtype = torch.float32, device: str = "cpu") -> Scene:
    """Build scene `name` of docs/benchmarks.md (scenes): a Neo-Hookean cube falling in a closed box."""
    dim, n, res, dx, dt = SCENES[name]
    return _cube(name, dim, n, res, dx, dt, 0.4, 1000.0, 0.3, "neo_hookean", dtype, device)


def sand_block(friction_angle: float = 30.0, dtype: torch.dtype = torch.float32, device: str = "cpu") -> Scene:
    """sand3d-32k of docs/benchmarks.md (scenes): the falling cube's lattice, 32^3 = 32,768 particles of
    Drucker-Prager sand on a 64^3 grid, its lowest particles half a cell above the floor's wall nodes, landing at 1."""
    dx = 1 / 64
    return _cube("sand3d-32k", 3, 32, 64, dx, 1e-4, 3.5 * dx, 1000.0, 0.3, "sand", dtype, device,
                 friction_angle=friction_angle)


# Taichi's example `python -m taichi.examples.simulation.mpm128` (taichi/examples/simulation/mpm128.py)
MPM128 = dict(n=9000, res=128, dt=1e-4, E=5e3, nu=0.2, gravity=(0.0, -30.0), jelly_h=0.3,
              theta_c=2.5e-2, theta_s=4.5e-3, xi=10.0)
MPM128_GROUPS = ("water", "jelly", "snow")  # its material ids 0, 1, 2, in this order


def mpm128_positions(seed: int = 0) -> np.ndarray:
    """mpm128's ``reset()``: three 0.2 x 0.2 squares of uniform random particles, float32 ``[N, 2]``.

    Group g (particles g n/3 .. (g + 1) n/3 - 1) fills ``[0.3 + 0.1 g, 0.5 + 0.1 g] x [0.05 + 0.32 g, 0.25 + 0.32 g]``;
    numpy's generator (seeded) replaces ``ti.random()`` so that both sides start from the same positions.
    """
    n = MPM128["n"]
    g = np.arange(n) // (n // 3)
    r = np.random.default_rng(seed).random((n, 2))
    return np.stack([r[:, 0] * 0.2 + 0.3 + 0.10 * g, r[:, 1] * 0.2 + 0.05 + 0.32 * g], 1).astype(np.float32)


def mpm128(dtype: torch.dtype = torch.float32, device: str = "cpu", seed: int = 0) -> Scene:
    """Taichi's mpm128 scene as torchmpm step inputs: water, jelly and snow, 3,000 particles each, grid 128^2.

    mpm128's models map onto torchmpm's: water (mu = 0, F reset to sqrt(J) I) is ``fluid``; jelly (h = 0.3,
    no plasticity, stress 2 mu (F - U V^T) F^T + lambda J (J - 1) I) is ``fixed_corotated`` with mu, lambda times
    0.3; snow (singular values clamped to [1 - 2.5e-2, 1 + 4.5e-3], hardening exp(10 (1 - Jp))) is ``snow`` with
    those theta_c, theta_s, xi. Its walls zero a velocity component into the wall on the nodes ``i < 3`` and
    ``i > 125`` (three nodes at the lower walls, two at the upper ones): torchmpm's frictionless walls with
    ``bound = 2`` and two frictionless half-space colliders on the nodes ``i <= 2`` of the left wall and the
    floor (the same projection, on nodes with mass). Gravity is mpm128's 30 x (0, -1); its mouse attractor
    (zero without a mouse) is not modelled. Not matched: mpm128 clamps the hardening factor to [0.1, 5] and
    takes it from Jp before the step's plasticity (torchmpm: unclamped, from the Jp the previous step left).
    """
    p = MPM128
    n, res = p["n"], p["res"]
    dx = 1.0 / res
    vol = (dx * 0.5) ** 2
    mu0, lam0 = lame_parameters(p["E"], p["nu"])
    group = torch.arange(n) // (n // 3)
    ids = torch.tensor([MATERIALS.index(m) for m in ("fluid", "fixed_corotated", "snow")])[group]
    h = torch.where(group == 1, p["jelly_h"], 1.0).to(torch.float64)
    x = torch.from_numpy(mpm128_positions(seed)).to(dtype=dtype, device=device).unsqueeze(0)
    C = torch.zeros(1, n, 2, 2, dtype=dtype, device=device)
    F = torch.eye(2, dtype=dtype, device=device).expand(1, n, 2, 2).contiguous()
    Jp = torch.ones(1, n, dtype=dtype, device=device)
    full = lambda val: torch.full((n,), val, dtype=dtype, device=device)  # noqa: E731
    kwargs = dict(mass=full(vol), volume=full(vol), mu=(mu0 * h).to(dtype).to(device),
                  lam=(lam0 * h).to(dtype).to(device), dx=dx, dt=p["dt"], grid_res=res, gravity=list(p["gravity"]),
                  bound=2, friction=0.0, material=ids.to(device), theta_c=p["theta_c"], theta_s=p["theta_s"],
                  xi=p["xi"], colliders=[HalfSpace((1.0, 0.0), position=(2 * dx, 0.0)),
                                         HalfSpace((0.0, 1.0), position=(0.0, 2 * dx))])
    groups = {name: slice(g * (n // 3), (g + 1) * (n // 3)) for g, name in enumerate(MPM128_GROUPS)}
    return Scene("mpm128", (x, torch.zeros_like(x), C, F, Jp), kwargs, groups)
