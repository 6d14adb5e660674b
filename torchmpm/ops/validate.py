"""Argument checking shared by the kernel wrapper and the reference.

One place decides what a valid step call is, so both backends refuse the same
inputs with the same messages.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence, Union

import torch

from ..materials.step_args import MaterialArgs, normalize_materials
from ..materials import material_id


@dataclass(frozen=True)
class StepConfig:
    """The non-tensor parameters of one step, normalised."""

    dim: int
    batch: int
    n_particles: int
    dx: float
    dt: float
    grid_res: tuple
    gravity: tuple
    bound: int
    friction: float
    material: Optional[str]  # None: a material per particle (MaterialArgs.ids)

    @property
    def material_id(self) -> int:
        """The op's ``material``: the model's id, or -1 for a material per particle."""
        return -1 if self.material is None else material_id(self.material)


def _shape(t: torch.Tensor) -> str:
    return "[" + ", ".join(str(s) for s in t.shape) + "]"


def check_state(x: torch.Tensor, v: torch.Tensor, C: torch.Tensor, F: torch.Tensor) -> tuple:
    """Check particle state shapes; returns ``(B, N, dim)``."""
    for name, t in (("x", x), ("v", v), ("C", C), ("F", F)):
        if not isinstance(t, torch.Tensor):
            raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if x.dim() != 3 or x.shape[-1] not in (2, 3):
        raise ValueError(f"x must have shape [B, N, dim] with dim 2 or 3, got {_shape(x)}")
    B, N, dim = x.shape
    if B < 1:
        raise ValueError(f"x must have batch size B >= 1, got {_shape(x)}")
    if tuple(v.shape) != (B, N, dim):
        raise ValueError(f"v must have shape [{B}, {N}, {dim}] like x, got {_shape(v)}")
    for name, t in (("C", C), ("F", F)):
        if tuple(t.shape) != (B, N, dim, dim):
            raise ValueError(f"{name} must have shape [{B}, {N}, {dim}, {dim}], got {_shape(t)}")
    if x.dtype not in (torch.float32, torch.float64):
        raise TypeError(f"x must be float32 or float64, got {x.dtype}")
    for name, t in (("v", v), ("C", C), ("F", F)):
        if t.dtype != x.dtype:
            raise TypeError(f"{name} has dtype {t.dtype} but x has {x.dtype}; all tensors must share one dtype")
        if t.device != x.device:
            raise ValueError(f"{name} is on {t.device} but x is on {x.device}; all tensors must share one device")
    return B, N, dim


def per_particle(name: str, t: Union[torch.Tensor, float], x: torch.Tensor) -> torch.Tensor:
    """Broadcast a per-particle parameter (``[N]``, ``[B, N]`` or a number) to ``[B, N]`` (a view where it can)."""
    B, N, _ = x.shape
    if not isinstance(t, torch.Tensor):
        if isinstance(t, (int, float)):
            return torch.full((1, N), float(t), dtype=x.dtype, device=x.device).expand(B, N)
        raise TypeError(f"{name} must be a tensor of shape [N] or [B, N] or a number, got {type(t).__name__}")
    if t.dtype != x.dtype:
        raise TypeError(f"{name} has dtype {t.dtype} but x has {x.dtype}; all tensors must share one dtype")
    if t.device != x.device:
        raise ValueError(f"{name} is on {t.device} but x is on {x.device}; all tensors must share one device")
    if t.dim() == 1 and t.shape[0] == N:
        return t.unsqueeze(0).expand(B, N)
    if t.dim() == 2 and tuple(t.shape) == (B, N):
        return t
    if t.dim() == 2 and tuple(t.shape) == (1, N):
        return t.expand(B, N)
    raise ValueError(f"{name} must have shape [{N}] or [{B}, {N}] (N particles, B batch), got {_shape(t)}")


def check_actuation(actuation, x: torch.Tensor):
    if actuation is None:
        return None
    B, N, dim = x.shape
    if not isinstance(actuation, torch.Tensor):
        raise TypeError(f"actuation must be a tensor of shape [B, N, dim, dim] or None, got {type(actuation).__name__}")
    if actuation.dtype != x.dtype:
        raise TypeError(f"actuation has dtype {actuation.dtype} but x has {x.dtype}; all tensors must share one dtype")
    if actuation.device != x.device:
        raise ValueError(f"actuation is on {actuation.device} but x is on {x.device}")
    if tuple(actuation.shape) == (N, dim, dim):
        return actuation.unsqueeze(0).expand(B, N, dim, dim)
    if tuple(actuation.shape) != (B, N, dim, dim):
        raise ValueError(f"actuation must have shape [{B}, {N}, {dim}, {dim}], got {_shape(actuation)}")
    return actuation


def check_config(dim: int, B: int, N: int, *, dx, dt, grid_res, gravity, bound, friction, material) -> StepConfig:
    """Validate the scalar step parameters; returns a :class:`StepConfig`."""
    if not (isinstance(dx, (int, float)) and math.isfinite(dx) and dx > 0):
        raise ValueError(f"dx must be a finite number > 0, got {dx!r}")
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
    if isinstance(grid_res, int):
        res = (grid_res,) * dim
    else:
        res = tuple(int(r) for r in grid_res)
        if len(res) != dim:
            raise ValueError(f"grid_res must be an int or {dim} ints (nodes per axis), got {grid_res!r}")
    if any(r < 3 for r in res):
        raise ValueError(f"grid_res must be >= 3 nodes on every axis, got {res}")
    if not isinstance(bound, int) or bound < 0:
        raise ValueError(f"bound must be an int >= 0 (wall thickness in cells), got {bound!r}")
    grav = tuple(float(g) for g in gravity) if not isinstance(gravity, (int, float)) else None
    if grav is None or len(grav) != dim or not all(math.isfinite(g) for g in grav):
        raise ValueError(f"gravity must be {dim} finite floats, got {gravity!r}")
    if not isinstance(friction, (int, float)) or math.isnan(friction) or friction < 0:
        raise ValueError(f"friction must be >= 0 (float('inf') for sticky walls), got {friction!r}")
    if material is not None:
        material_id(material)  # raises for an unknown name
    return StepConfig(dim, B, N, float(dx), float(dt), res, grav, int(bound), float(friction), material)


def normalize_step(x, v, C, F, mass, volume, mu, lam, actuation, *, dx, dt, grid_res, gravity, bound, friction,
                   material, **plastic) -> tuple:
    """Validates a step call; returns ``(cfg, mass, volume, mu, lam, actuation, materials)``.

    Per-particle parameters come back ``[B, N]`` (possibly expanded views),
    actuation ``[B, N, dim, dim]`` or None, ``materials`` a
    :class:`~torchmpm.materials.step_args.MaterialArgs` (``plastic``: its keyword
    arguments yield_stress, friction_angle, theta_c, theta_s, xi, Jp).
    """
    B, N, dim = check_state(x, v, C, F)
    mats: MaterialArgs = normalize_materials(material, x, per_particle, **plastic)
    cfg = check_config(dim, B, N, dx=dx, dt=dt, grid_res=grid_res, gravity=gravity, bound=bound,
                       friction=friction, material=mats.name)
    return (cfg, per_particle("mass", mass, x), per_particle("volume", volume, x), per_particle("mu", mu, x),
            per_particle("lam", lam, x), check_actuation(actuation, x), mats)


def out_of_grid_message(count: int, first: int, first_batch: int, grid_res: Sequence[int]) -> str:
    return (
        f"{count} particle(s) have a stencil outside the grid of {tuple(grid_res)} nodes "
        f"(first: particle {first} of batch {first_batch}); every particle needs "
        f"0 <= floor(x/dx - 0.5) and floor(x/dx - 0.5) + 2 <= R - 1 on each axis, and a finite position"
    )
