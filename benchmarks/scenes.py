"""The falling-cube scenes of docs/benchmarks.md (scenes), built as step inputs."""
from __future__ import annotations

from dataclasses import dataclass

import torch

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
    state: tuple   # (x, v, C, F): [1, N, dim], [1, N, dim], [1, N, dim, dim] x2
    kwargs: dict   # the remaining mpm_step arguments

    @property
    def n_particles(self) -> int:
        return self.state[0].shape[1]


def falling_cube(name: str, dtype: torch.dtype = torch.float32, device: str = "cpu") -> Scene:
    """Build scene `name` of docs/benchmarks.md (scenes): a Neo-Hookean cube falling in a closed box."""
    dim, n, res, dx, dt = SCENES[name]
    E, nu, rho = 1000.0, 0.3, 1.0
    h = dx / 2
    corner = torch.full((dim,), 0.3, dtype=torch.float64)
    corner[1] = 0.4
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
                  gravity=gravity, bound=3, friction=0.0, material="neo_hookean")
    return Scene(name, (x, v, C, F), kwargs)
