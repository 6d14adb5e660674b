"""``Simulator``: a scene (grid, time step, walls, material) plus a robot's particles, as an ``nn.Module``.

What it adds on top of :func:`torchmpm.mpm_step`:

- per-particle physical quantities held as buffers, any of which (initial
  positions and velocity, Young's modulus ``E``, Poisson's ratio ``nu``,
  density, or directly given Lamé parameters / masses) can be turned into an
  ``nn.Parameter`` for co-design and system identification, with the physics
  bounds enforced by the parametrisation (positive quantities are stored as
  their logarithm, so they stay > 0 whatever an optimiser does; optional
  ``(lo, hi)`` bounds clamp on top);
- the actuation model: activations ``[B, n_actuators]`` from a controller become
  the material-space stress ``strength * sum_k a_k * basis_k`` of each particle;
- pinned particles (``fixed``, e.g. a clamped base): after every step they are
  put back at their rest position with zero velocity, zero affine velocity and
  ``F = I``, and they enter the step much heavier than they are, so the grid
  nodes they touch stay at rest: an immovable anchor the rest of the body is
  attached to;
- rollouts driven by a controller (see :mod:`torchmpm.controllers` for the calling
  convention), recording trajectories/observations/activations on request, with
  gradient checkpointing so memory grows with ``steps / k + k`` instead of ``steps``.

Derived quantities (Lamé parameters, masses) are recomputed from the stored
ones at the start of every rollout, so gradients reach ``E``, ``nu`` and
``density``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Dict, Iterable, NamedTuple, Optional, Sequence, Tuple, Union

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint

from .observations import group_observation, group_weights, observation_dim
from .progress import ProgressBar

__all__ = ["Simulator", "State", "RolloutResult", "StepFn", "Controller", "default_step_fn",
           "uniaxial_actuation"]

StepFn = Callable[..., Tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]]
#: ``controller(t: int, obs: Tensor[B, obs_dim]) -> Tensor[B, n_actuators]``
Controller = Callable[[int, torch.Tensor], torch.Tensor]
TensorLike = Union[torch.Tensor, float, Sequence[float]]

# How each stored quantity is parametrised. "log": the raw tensor is log(value), so the
# value is > 0 by construction; "identity": raw is the value.
_QUANTITIES = {
    "positions": "identity",
    "velocity": "identity",
    "E": "log",
    "nu": "identity",
    "density": "log",
    "mu": "log",
    "lam": "identity",
    "mass": "log",
    "volume": "log",
}
_RECORDABLE = ("x", "v", "C", "F", "observation", "activation")


class State(NamedTuple):
    """Particle state of a batch of scenes.

    Attributes:
        x: ``[B, N, dim]`` positions.
        v: ``[B, N, dim]`` velocities.
        C: ``[B, N, dim, dim]`` APIC affine velocity matrices.
        F: ``[B, N, dim, dim]`` deformation gradients.
    """

    x: torch.Tensor
    v: torch.Tensor
    C: torch.Tensor
    F: torch.Tensor

    @property
    def batch_size(self) -> int:
        return self.x.shape[0]

    @property
    def n_particles(self) -> int:
        return self.x.shape[1]

    @property
    def dim(self) -> int:
        return self.x.shape[2]

    def detach(self) -> "State":
        """The same state cut from the autograd graph (e.g. to continue a rollout in chunks)."""
        return State(*(t.detach() for t in self))


@dataclass
class RolloutResult:
    """What :meth:`Simulator.rollout` returns.

    Attributes:
        state: the final :class:`State`.
        trajectory: recorded state fields, ``name -> [T, B, ...]``; entry ``i`` is the
            value *after* step ``i`` (so ``trajectory["x"][-1]`` is ``state.x``).
        observations: ``[T, B, obs_dim]`` observation fed to the controller at step
            ``i`` (computed from the state *before* step ``i``), if recorded.
        activations: ``[T, B, n_actuators]`` activation applied at step ``i``, if recorded.
        steps: ``T``.
    """

    state: State
    trajectory: Dict[str, torch.Tensor] = field(default_factory=dict)
    observations: Optional[torch.Tensor] = None
    activations: Optional[torch.Tensor] = None
    steps: int = 0

    def __getitem__(self, name: str) -> torch.Tensor:
        """``result["x"]`` is ``result.trajectory["x"]``; also ``"observation"``/``"activation"``."""
        if name == "observation" and self.observations is not None:
            return self.observations
        if name == "activation" and self.activations is not None:
            return self.activations
        if name not in self.trajectory:
            raise KeyError(f"{name!r} was not recorded; pass record=({name!r}, ...) to rollout "
                           f"(recorded: {sorted(self.trajectory)})")
        return self.trajectory[name]


def default_step_fn() -> StepFn:
    """``torchmpm.mpm_step`` (the compiled kernels), or a clear error when it is not available."""
    try:
        import torchmpm
        fn = getattr(torchmpm, "mpm_step", None)
    except ImportError as exc:  # the extension failed to load
        raise RuntimeError(f"torchmpm.mpm_step is not available ({exc}); pass "
                           "step_fn=torchmpm.reference.mpm_step to use the pure-PyTorch reference") from exc
    if fn is None:
        raise RuntimeError("torchmpm.mpm_step (the compiled kernels) is not available in this build; pass "
                           "step_fn=torchmpm.reference.mpm_step to use the pure-PyTorch reference")
    return fn


def uniaxial_actuation(group: torch.Tensor, fibers: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, int]:
    """Actuation basis for uniaxial fibre groups (one activation channel per group).

    Args:
        group: ``[N]`` long, actuator group per particle (``-1`` passive).
        fibers: ``[G, dim]`` fibre direction per group (normalised here), or ``[dim]``
            for one direction shared by all groups.
    Returns:
        ``(channel [N, 1] long, basis [N, 1, dim, dim], n_actuators=G)``: particle ``p``
        gets stress ``strength * a[channel[p, 0]] * d d^T``; passive particles point at
        channel ``-1`` with a zero basis.
    """
    if group.dim() != 1:
        raise ValueError(f"group must have shape [N], got {list(group.shape)}")
    G = int(group.max()) + 1 if group.numel() else 0
    if fibers.dim() == 1:
        fibers = fibers.unsqueeze(0).expand(max(G, 1), -1)
    if fibers.dim() != 2 or fibers.shape[0] < G:
        raise ValueError(f"fibers must have shape [n_groups={G}, dim] or [dim], got {list(fibers.shape)}")
    G = fibers.shape[0]
    norm = fibers.norm(dim=1, keepdim=True)
    if bool((norm <= 0).any()):
        raise ValueError("every fibre direction must be non-zero")
    d = fibers / norm
    dd = d.unsqueeze(2) * d.unsqueeze(1)  # [G, dim, dim]
    active = group >= 0
    idx = group.clamp(min=0)
    basis = torch.where(active[:, None, None], dd[idx], torch.zeros_like(dd[idx])).unsqueeze(1)
    channel = torch.where(active, group, torch.full_like(group, -1)).unsqueeze(1).long()
    return channel, basis, G


def _as_tensor(name: str, value: TensorLike, shape: Tuple[int, ...], dtype: torch.dtype,
               device: Optional[torch.device]) -> torch.Tensor:
    """Broadcast a number / per-scene vector / per-particle tensor to ``shape`` (a copy)."""
    t = torch.as_tensor(value, dtype=dtype, device=device).detach()
    try:
        t = torch.broadcast_to(t, shape)
    except RuntimeError:
        raise ValueError(f"{name} must be a number or broadcastable to {list(shape)}, got shape {list(t.shape)}") from None
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name} must be finite")
    return t.clone()


def _check_bounds(name: str, bounds: Optional[Tuple[Optional[float], Optional[float]]],
                  positive: bool) -> Optional[Tuple[Optional[float], Optional[float]]]:
    if bounds is None:
        return None
    if not (isinstance(bounds, (tuple, list)) and len(bounds) == 2):
        raise ValueError(f"{name}_bounds must be a pair (lo, hi), got {bounds!r}")
    lo, hi = bounds
    for b in (lo, hi):
        if b is not None and not (isinstance(b, (int, float)) and not math.isnan(b)):
            raise ValueError(f"{name}_bounds entries must be numbers or None, got {bounds!r}")
    if positive and lo is not None and lo <= 0:
        raise ValueError(f"{name}_bounds lower bound must be > 0 ({name} is positive), got {bounds!r}")
    if positive and hi is not None and hi <= 0:
        raise ValueError(f"{name}_bounds upper bound must be > 0 ({name} is positive), got {bounds!r}")
    if lo is not None and hi is not None and not lo < hi:
        raise ValueError(f"{name}_bounds must satisfy lo < hi, got {bounds!r}")
    return (None if lo is None else float(lo), None if hi is None else float(hi))


class Simulator(nn.Module):
    """A scene and a robot's particles; rolls out MLS-MPM with a controller.

    Args:
        positions: ``[N, dim]`` initial particle positions.
        dx: grid spacing. dt: time step.
        grid_res: nodes per axis, an int or ``dim`` ints.
        gravity: ``dim`` floats, or one float applied on axis 1 (vertical);
            default ``-9.8`` on axis 1.
        bound: wall thickness in cells. friction: wall friction coefficient
            (``0`` frictionless, ``float('inf')`` sticky).
        material: ``"neo_hookean"``, ``"fixed_corotated"`` or ``"linear"``.
        volume: per-particle initial volume ``[N]`` or a number; default
            ``(dx/2)^dim`` (2^dim particles per cell, as in BENCHMARKS.md).
        E, nu: Young's modulus and Poisson ratio (``[N]`` or numbers); Lamé
            parameters are derived from them. Alternatively give
        mu, lam: Lamé parameters directly (DiffTaichi's ``mu = lam = E``); then
            ``E``/``nu`` must be None.
        density: ``[N]`` or a number, mass = density * volume. Alternatively give
        mass: ``[N]`` or a number directly (then ``density`` must be None).
        velocity: initial velocity ``[N, dim]`` or ``[dim]``; default zero.
        group: ``[N]`` long actuator group per particle (``-1`` passive); default all passive.
        n_groups: number of groups (default ``group.max() + 1``).
        fibers: ``[n_groups, dim]`` (or ``[dim]``) uniaxial fibre direction per group,
            one activation channel per group. Alternatively give the general form
        actuation_basis, actuation_channel, n_actuators: ``basis [N, m, dim, dim]``
            and ``channel [N, m]`` (long, ``-1`` unused): particle ``p``'s actuation
            stress is ``strength * sum_k a[channel[p, k]] * basis[p, k]``.
        strength: actuation strength (>= 0) multiplying every activation.
        fixed: optional ``[N]`` bool, particles pinned in place: after every step their
            ``x`` is reset to their (current) rest position, ``v`` and ``C`` to zero and
            ``F`` to the identity, and the step sees them ``FIXED_MASS_SCALE`` (1e4) times
            heavier, so the grid nodes they share with the free particles stay at rest:
            a clamp, the way a base holds a finger or an arm. Default: none
            (``Simulator.from_robot`` uses ``robot.fixed``).
        parameters: names to make ``nn.Parameter`` right away (see :meth:`make_parameter`).
        E_bounds, nu_bounds, density_bounds: optional ``(lo, hi)`` clamps applied in
            the forward pass (``lo``/``hi`` may be None); E and density are positive
            anyway through their log parametrisation. ``nu_bounds`` defaults to
            ``(-0.999, 0.499)`` so that ``lam`` stays finite.
        cfl_limit: refuse (ValueError) a ``dt`` for which the elastic wave speed
            ``sqrt((lam + 2 mu) / rho)`` or the initial particle speed crosses more than
            this many cells per step; None disables the check.
        step_fn: the step function, ``torchmpm.mpm_step`` by default; tests pass
            ``torchmpm.reference.mpm_step``.
        dtype, device: of the stored tensors (default: torch's default dtype).
    """

    #: Mass multiplier of pinned particles in the step (see ``fixed``).
    FIXED_MASS_SCALE = 1e4

    def __init__(self, positions: torch.Tensor, *, dx: float, dt: float,
                 grid_res: Union[int, Sequence[int]], gravity: Optional[Union[float, Sequence[float]]] = None,
                 bound: int = 3, friction: float = 0.0, material: str = "neo_hookean",
                 volume: Optional[TensorLike] = None,
                 E: Optional[TensorLike] = None, nu: Optional[TensorLike] = None,
                 mu: Optional[TensorLike] = None, lam: Optional[TensorLike] = None,
                 density: Optional[TensorLike] = None, mass: Optional[TensorLike] = None,
                 velocity: Optional[TensorLike] = None,
                 group: Optional[torch.Tensor] = None, n_groups: Optional[int] = None,
                 fibers: Optional[TensorLike] = None,
                 actuation_basis: Optional[torch.Tensor] = None, actuation_channel: Optional[torch.Tensor] = None,
                 n_actuators: Optional[int] = None, strength: float = 1.0,
                 fixed: Optional[TensorLike] = None,
                 parameters: Iterable[str] = (),
                 E_bounds: Optional[Tuple[Optional[float], Optional[float]]] = None,
                 nu_bounds: Optional[Tuple[Optional[float], Optional[float]]] = (-0.999, 0.499),
                 density_bounds: Optional[Tuple[Optional[float], Optional[float]]] = None,
                 cfl_limit: Optional[float] = 1.0, step_fn: Optional[StepFn] = None,
                 dtype: Optional[torch.dtype] = None, device: Optional[Union[str, torch.device]] = None) -> None:
        super().__init__()
        from . import _validate  # the kernel and the reference share these checks

        dtype = dtype or torch.get_default_dtype()
        if not isinstance(positions, torch.Tensor):
            positions = torch.as_tensor(positions)
        if positions.dim() != 2 or positions.shape[1] not in (2, 3):
            raise ValueError(f"positions must have shape [N, dim] with dim 2 or 3, got {list(positions.shape)}")
        N, dim = positions.shape
        if N < 1:
            raise ValueError("the robot has no particles")
        self.dim = dim
        self.n_particles = N
        if isinstance(grid_res, int):
            res = (grid_res,) * dim
        else:
            res = tuple(int(r) for r in grid_res)
            if len(res) != dim:
                raise ValueError(f"the robot is {dim}D but grid_res has {len(res)} axes ({tuple(grid_res)}); "
                                 f"give an int or {dim} ints")
        if gravity is None:
            gravity = -9.8
        if isinstance(gravity, (int, float)):
            grav = [0.0] * dim
            grav[1] = float(gravity)
            gravity = grav
        gravity = [float(g) for g in gravity]
        if len(gravity) != dim:
            raise ValueError(f"the robot is {dim}D but gravity has {len(gravity)} components ({gravity})")
        cfg = _validate.check_config(dim, 1, N, dx=dx, dt=dt, grid_res=res, gravity=gravity, bound=bound,
                                     friction=friction, material=material)
        self.dx, self.dt, self.grid_res, self.gravity = cfg.dx, cfg.dt, cfg.grid_res, cfg.gravity
        self.bound, self.friction, self.material = cfg.bound, cfg.friction, cfg.material
        if not (isinstance(strength, (int, float)) and math.isfinite(strength) and strength >= 0):
            raise ValueError(f"strength must be a finite number >= 0, got {strength!r}")
        self.strength = float(strength)
        if cfl_limit is not None and not (isinstance(cfl_limit, (int, float)) and cfl_limit > 0):
            raise ValueError(f"cfl_limit must be a number > 0 or None, got {cfl_limit!r}")
        self.cfl_limit = cfl_limit
        self.step_fn = step_fn if step_fn is not None else default_step_fn()

        # Material: exactly one of (E, nu) or (mu, lam); mass: density or mass.
        if (mu is None) != (lam is None):
            raise ValueError("give both mu and lam (direct Lame parameters), or neither")
        if mu is not None:
            if E is not None or nu is not None:
                raise ValueError("give either E and nu, or mu and lam, not both")
            self.elastic_mode = "lame"
        else:
            if E is None or nu is None:
                raise ValueError("the material needs E and nu (Young's modulus, Poisson ratio), "
                                 "or mu and lam (Lame parameters)")
            self.elastic_mode = "E_nu"
        if density is not None and mass is not None:
            raise ValueError("give either density or mass, not both")
        if density is None and mass is None:
            raise ValueError("the particles need a density (mass = density * volume) or a mass")
        self.mass_mode = "density" if density is not None else "mass"
        if volume is None:
            volume = (0.5 * cfg.dx) ** dim

        self._bounds: Dict[str, Optional[Tuple[Optional[float], Optional[float]]]] = {
            "E": _check_bounds("E", E_bounds, True),
            "nu": _check_bounds("nu", nu_bounds, False),
            "density": _check_bounds("density", density_bounds, True),
            "lam": (0.0, None),
        }
        self._shared: Dict[str, bool] = {}
        vec, vecd = (N,), (N, dim)
        values = {"positions": (positions, vecd), "velocity": (0.0 if velocity is None else velocity, vecd),
                  "volume": (volume, vec)}
        if self.elastic_mode == "E_nu":
            values.update(E=(E, vec), nu=(nu, vec))
        else:
            values.update(mu=(mu, vec), lam=(lam, vec))
        if self.mass_mode == "density":
            values["density"] = (density, vec)
        else:
            values["mass"] = (mass, vec)
        for name, (value, shape) in values.items():
            t = _as_tensor(name, value, shape, dtype, device)
            self._check_value(name, t)
            self._shared[name] = False
            self.register_buffer("raw_" + name, self._to_raw(name, t))

        # Actuation: per-particle channel/basis so the simulator works without a Robot.
        if group is None:
            group = torch.full((N,), -1, dtype=torch.long)
        group = torch.as_tensor(group, device=device).long()
        if group.shape != (N,):
            raise ValueError(f"group must have shape [{N}] (one entry per particle), got {list(group.shape)}")
        if n_groups is None:
            n_groups = int(group.max()) + 1 if bool((group >= 0).any()) else 0
        if int(group.min()) < -1 or int(group.max()) > n_groups - 1:
            raise ValueError(f"group entries must lie in [-1, n_groups - 1] = [-1, {n_groups - 1}]")
        self.n_groups = int(n_groups)
        self.register_buffer("group", group)
        if fibers is not None and actuation_basis is not None:
            raise ValueError("give either fibers or actuation_basis/actuation_channel, not both")
        if fibers is not None:
            fib = torch.as_tensor(fibers, dtype=dtype, device=device)
            channel, basis, n_act = uniaxial_actuation(group, fib)
            if n_actuators is not None and n_actuators != n_act:
                raise ValueError(f"n_actuators={n_actuators} but fibers define {n_act} uniaxial channels")
        elif actuation_basis is not None:
            if actuation_channel is None or n_actuators is None:
                raise ValueError("actuation_basis needs actuation_channel [N, m] and n_actuators")
            basis = torch.as_tensor(actuation_basis, dtype=dtype, device=device)
            channel = torch.as_tensor(actuation_channel, device=device).long()
            if basis.dim() != 4 or basis.shape[0] != N or basis.shape[2:] != (dim, dim):
                raise ValueError(f"actuation_basis must have shape [{N}, m, {dim}, {dim}], got {list(basis.shape)}")
            if tuple(channel.shape) != tuple(basis.shape[:2]):
                raise ValueError(f"actuation_channel must have shape {list(basis.shape[:2])} like actuation_basis, "
                                 f"got {list(channel.shape)}")
            if channel.numel() and (int(channel.max()) >= n_actuators or int(channel.min()) < -1):
                raise ValueError(f"actuation_channel entries must lie in [-1, {n_actuators - 1}]")
            n_act = int(n_actuators)
        else:
            channel = torch.full((N, 1), -1, dtype=torch.long, device=device)
            basis = torch.zeros(N, 1, dim, dim, dtype=dtype, device=device)
            n_act = int(n_actuators or 0)
        self.n_actuators = n_act
        # Unused slots point at an appended always-zero activation column, so the
        # gather in actuation_stress needs no masking.
        self.register_buffer("act_channel", torch.where(channel < 0, torch.full_like(channel, n_act), channel))
        self.register_buffer("act_basis", basis.clone())

        if fixed is None:
            fixed_mask = torch.zeros(N, dtype=torch.bool, device=device)
        else:
            fixed_mask = torch.as_tensor(fixed, device=device)
            if fixed_mask.dim() == 0:
                fixed_mask = fixed_mask.expand(N)
            if fixed_mask.shape != (N,):
                raise ValueError(f"fixed must be a bool or have shape [{N}] (one entry per particle), "
                                 f"got {list(fixed_mask.shape)}")
            fixed_mask = fixed_mask.bool().clone()
        self.register_buffer("fixed", fixed_mask)
        self.n_fixed = int(fixed_mask.sum())

        for name in parameters:
            self.make_parameter(name)
        self.check_grid(self.positions.detach())
        self.check_stability()

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_robot(cls, robot, *, dx: float, dt: float, grid_res: Union[int, Sequence[int]],
                   gravity: Optional[Union[float, Sequence[float]]] = None, bound: int = 3,
                   friction: float = 0.0, material: Optional[str] = None, strength: float = 1.0,
                   E: Optional[TensorLike] = None, nu: Optional[TensorLike] = None,
                   mu: Optional[TensorLike] = None, lam: Optional[TensorLike] = None,
                   density: Optional[TensorLike] = None, mass: Optional[TensorLike] = None,
                   volume: Optional[TensorLike] = None, velocity: Optional[TensorLike] = None,
                   dtype: Optional[torch.dtype] = None, device: Optional[Union[str, torch.device]] = None,
                   **kwargs) -> "Simulator":
        """Build a simulator from a :class:`torchmpm.robot.Robot`.

        The robot's ``positions``, ``E``, ``nu``, ``density``, ``particle_volume``,
        ``material``, ``group`` and actuation model are used unless overridden:
        pass ``mu``/``lam`` to give Lamé parameters directly (then the robot's E/nu
        are ignored), ``mass`` to give masses directly (then its density is
        ignored), ``volume``, ``material``. Other keyword arguments go to the
        constructor (``parameters``, ``E_bounds``, ``cfl_limit``, ``step_fn``, ...).

        The actuation stress is taken from ``robot.actuation_stress`` by probing it
        with each unit activation, so the simulator reproduces it exactly (it must
        be linear in the activation and in ``strength``, as PHYSICS.md's models are).
        """
        rdim = int(robot.dim)
        positions = torch.as_tensor(robot.positions)
        if positions.shape[-1] != rdim:
            raise ValueError(f"robot.dim is {rdim} but its positions have shape {list(positions.shape)}")
        if mu is None and lam is None:
            E = robot.E if E is None else E
            nu = robot.nu if nu is None else nu
        if mass is None:
            density = robot.density if density is None else density
        volume = robot.particle_volume if volume is None else volume
        material = material or robot.material
        dtype = dtype or torch.get_default_dtype()
        channel, basis, n_act = cls._probe_actuation(robot, torch.float64)
        kwargs.setdefault("fixed", getattr(robot, "fixed", None))
        return cls(positions, dx=dx, dt=dt, grid_res=grid_res, gravity=gravity, bound=bound, friction=friction,
                   material=material, volume=volume, E=E, nu=nu, mu=mu, lam=lam, density=density, mass=mass,
                   velocity=velocity, group=robot.group, n_groups=int(robot.n_groups),
                   actuation_basis=basis, actuation_channel=channel, n_actuators=n_act,
                   strength=strength, dtype=dtype, device=device, **kwargs)

    @staticmethod
    def _probe_actuation(robot, dtype: torch.dtype) -> Tuple[torch.Tensor, torch.Tensor, int]:
        n_act = int(robot.n_actuators)
        N, dim = robot.positions.shape
        if n_act == 0:
            return torch.full((N, 1), -1, dtype=torch.long), torch.zeros(N, 1, dim, dim, dtype=dtype), 0
        # One channel at a time keeps the probe at O(N) memory for robots with many channels.
        stresses, masks = [], []
        for c in range(n_act):
            a = torch.zeros(1, n_act, dtype=dtype)
            a[0, c] = 1.0
            s = torch.as_tensor(robot.actuation_stress(a, 1.0)).to(dtype).detach()
            if tuple(s.shape) != (1, N, dim, dim):
                raise ValueError(f"robot.actuation_stress returned shape {list(s.shape)}, expected [1, {N}, {dim}, {dim}]")
            stresses.append(s[0])
            masks.append(s[0].abs().amax((-1, -2)) > 0)
        mask = torch.stack(masks)  # [n_act, N]
        m = max(int(mask.sum(0).max()), 1)
        slot = torch.cumsum(mask.long(), 0) - 1
        channel = torch.full((N, m), -1, dtype=torch.long)
        basis = torch.zeros(N, m, dim, dim, dtype=dtype)
        for c in range(n_act):
            idx = torch.nonzero(mask[c]).flatten()
            channel[idx, slot[c, idx]] = c
            basis[idx, slot[c, idx]] = stresses[c][idx]
        # The probe is only exact for a linear model; check on a random activation and strength.
        gen = torch.Generator().manual_seed(0)
        a = torch.rand(2, n_act, generator=gen, dtype=dtype) * 2 - 1
        want = torch.as_tensor(robot.actuation_stress(a, 2.5)).to(dtype).detach()
        a_pad = torch.cat((a, torch.zeros(2, 1, dtype=dtype)), 1)
        got = 2.5 * torch.einsum("bnm,nmij->bnij", a_pad[:, torch.where(channel < 0, n_act, channel)], basis)
        if not torch.allclose(got, want, rtol=1e-9, atol=1e-12 * float(want.abs().max()) + 1e-300):
            raise ValueError("robot.actuation_stress is not linear in (activation, strength); "
                             "the simulator cannot represent it with a per-particle basis")
        return channel, basis, n_act

    # ------------------------------------------------------------------ quantities

    def _to_raw(self, name: str, value: torch.Tensor) -> torch.Tensor:
        return torch.log(value) if _QUANTITIES[name] == "log" else value

    def _check_value(self, name: str, t: torch.Tensor) -> None:
        if _QUANTITIES[name] == "log" and bool((t <= 0).any()):
            raise ValueError(f"{name} must be > 0 for every particle, got min {float(t.min()):.6g}")
        b = self._bounds.get(name)
        if b is not None:
            lo, hi = b
            if (lo is not None and bool((t < lo).any())) or (hi is not None and bool((t > hi).any())):
                raise ValueError(f"{name} must lie in the bounds {b}, got range "
                                 f"[{float(t.min()):.6g}, {float(t.max()):.6g}]")

    def quantity(self, name: str) -> torch.Tensor:
        """Current value of a stored quantity, differentiable in its parameter.

        ``name`` is one of ``positions`` ``[N, dim]``, ``velocity`` ``[N, dim]``,
        ``E``, ``nu``, ``density``, ``mu``, ``lam``, ``mass``, ``volume`` (``[N]``) --
        those this simulator stores (E/nu or mu/lam; density or mass).
        """
        raw = self._raw(name)
        value = torch.exp(raw) if _QUANTITIES[name] == "log" else raw
        b = self._bounds.get(name)
        if b is not None and (b[0] is not None or b[1] is not None):
            value = torch.clamp(value, b[0], b[1])
        shape = (self.n_particles, self.dim) if name in ("positions", "velocity") else (self.n_particles,)
        return value.expand(shape) if tuple(value.shape) != shape else value

    def _raw(self, name: str) -> torch.Tensor:
        if name not in _QUANTITIES:
            raise ValueError(f"unknown quantity {name!r}; choose from {sorted(_QUANTITIES)}")
        raw = getattr(self, "raw_" + name, None)
        if raw is None:
            hint = {"E": "mu/lam were given directly", "nu": "mu/lam were given directly",
                    "mu": "E/nu were given", "lam": "E/nu were given",
                    "density": "masses were given directly", "mass": "a density was given"}[name]
            raise ValueError(f"this simulator does not store {name!r} ({hint})")
        return raw

    @property
    def positions(self) -> torch.Tensor:
        """``[N, dim]`` initial positions."""
        return self.quantity("positions")

    @property
    def velocity(self) -> torch.Tensor:
        """``[N, dim]`` initial velocities."""
        return self.quantity("velocity")

    @property
    def volume(self) -> torch.Tensor:
        """``[N]`` initial particle volumes."""
        return self.quantity("volume")

    @property
    def E(self) -> torch.Tensor:
        """``[N]`` Young's modulus (only when built from E/nu)."""
        return self.quantity("E")

    @property
    def nu(self) -> torch.Tensor:
        """``[N]`` Poisson ratio (only when built from E/nu)."""
        return self.quantity("nu")

    @property
    def density(self) -> torch.Tensor:
        """``[N]`` density; ``mass / volume`` when masses were given directly."""
        if self.mass_mode == "density":
            return self.quantity("density")
        return self.quantity("mass") / self.quantity("volume")

    @property
    def mass(self) -> torch.Tensor:
        """``[N]`` particle mass (``density * volume`` unless given directly)."""
        if self.mass_mode == "density":
            return self.quantity("density") * self.quantity("volume")
        return self.quantity("mass")

    def lame(self) -> Tuple[torch.Tensor, torch.Tensor]:
        """``(mu [N], lam [N])``: from E and nu (PHYSICS.md), or as given."""
        if self.elastic_mode == "lame":
            return self.quantity("mu"), self.quantity("lam")
        E, nu = self.quantity("E"), self.quantity("nu")
        return E / (2.0 * (1.0 + nu)), E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))

    def step_kwargs(self) -> Dict[str, torch.Tensor]:
        """The per-particle step arguments ``dict(mass, volume, mu, lam)``, each ``[N]``, differentiable.

        Pinned (``fixed``) particles enter the step with their mass multiplied by
        :attr:`FIXED_MASS_SCALE`, so the grid nodes they touch stay (nearly) at rest.
        """
        mu, lam = self.lame()
        mass = self.mass
        if self.n_fixed:
            mass = torch.where(self.fixed, mass * self.FIXED_MASS_SCALE, mass)
        return {"mass": mass, "volume": self.volume, "mu": mu, "lam": lam}

    def scene_kwargs(self) -> Dict[str, object]:
        """The scalar step arguments ``dict(dx, dt, grid_res, gravity, bound, friction, material)``."""
        return {"dx": self.dx, "dt": self.dt, "grid_res": self.grid_res, "gravity": self.gravity,
                "bound": self.bound, "friction": self.friction, "material": self.material}

    def make_parameter(self, name: str, *, shared: bool = False,
                       bounds: Optional[Tuple[Optional[float], Optional[float]]] = None) -> nn.Parameter:
        """Turn a stored quantity into a trainable ``nn.Parameter`` and return it.

        Args:
            name: ``"positions"``, ``"velocity"``, ``"E"``, ``"nu"``, ``"density"``,
                ``"mu"``, ``"lam"``, ``"mass"`` or ``"volume"``.
            shared: one value for the whole robot (a scalar; a ``[dim]`` vector for
                ``velocity``) initialised to the mean, instead of one per particle --
                what system identification of a homogeneous material wants.
                Positions cannot be shared.
            bounds: optional ``(lo, hi)`` clamp for the value (replaces the
                constructor's ``*_bounds``).
        Returns:
            The parameter, registered as ``raw_<name>``. For ``E``, ``density``,
            ``mu``, ``mass``, ``volume`` it holds the *logarithm* of the value, so the
            value stays positive under any update; the others hold the value.
        """
        raw = self._raw(name)
        if name == "positions" and shared:
            raise ValueError("positions cannot be shared; make them a per-particle parameter")
        if bounds is not None:
            self._bounds[name] = _check_bounds(name, bounds, _QUANTITIES[name] == "log")
            self._check_value(name, self.quantity(name).detach())
        data = raw.detach().clone()
        if shared:
            data = data.mean(0)
        elif self._shared[name]:
            data = self._to_raw(name, self.quantity(name).detach()).clone()
        self._shared[name] = shared
        delattr(self, "raw_" + name)
        param = nn.Parameter(data)
        self.register_parameter("raw_" + name, param)
        return param

    @torch.no_grad()
    def clamp_parameters_(self) -> None:
        """Project parameters into their bounds in place (call after ``optimizer.step()``).

        The forward pass already clamps; projecting keeps a parameter from drifting
        far outside its bounds where the clamp's gradient is zero.
        """
        for name, b in self._bounds.items():
            raw = getattr(self, "raw_" + name, None)
            if not isinstance(raw, nn.Parameter) or b is None:
                continue
            lo, hi = b
            if _QUANTITIES[name] == "log":
                lo = None if lo is None else math.log(lo)
                hi = None if hi is None else math.log(hi)
            raw.clamp_(lo, hi)

    # ------------------------------------------------------------------ checks

    def check_grid(self, x: torch.Tensor) -> None:
        """Raise ValueError if a particle of ``x`` (``[N, dim]`` or ``[B, N, dim]``) has a stencil outside the grid."""
        x = x.detach().reshape(-1, x.shape[-1])
        base = torch.floor(x / self.dx - 0.5)
        res = torch.tensor(self.grid_res, dtype=x.dtype, device=x.device)
        bad = ~torch.isfinite(x).all(-1) | (base < 0).any(-1) | (base + 2 > res - 1).any(-1)
        if bool(bad.any()):
            first = int(torch.nonzero(bad)[0, 0]) % self.n_particles
            extent = [float(r - 1) * self.dx for r in self.grid_res]
            raise ValueError(
                f"{int(bad.sum())} particle(s) (first: particle {first}, at {x[first].tolist()}) lie outside the "
                f"grid: grid_res={self.grid_res} with dx={self.dx} covers [0, {extent}], and each particle needs "
                f"dx/2 <= x < (R - 2.5) dx on every axis; enlarge grid_res, change dx or move the robot")

    def check_stability(self, params: Optional[Dict[str, torch.Tensor]] = None,
                        velocity: Optional[torch.Tensor] = None) -> None:
        """Raise ValueError if ``dt`` violates the CFL condition (see ``cfl_limit``)."""
        if self.cfl_limit is None:
            return
        with torch.no_grad():
            p = params if params is not None else self.step_kwargs()
            mu, lam, rho = p["mu"].detach(), p["lam"].detach(), (p["mass"] / p["volume"]).detach()
            c = float(torch.sqrt(torch.clamp(lam + 2.0 * mu, min=0.0) / rho).max())
            vel = self.velocity if velocity is None else velocity
            speed = float(vel.detach().norm(dim=-1).max()) if vel.numel() else 0.0
        cells = max(c, speed) * self.dt / self.dx
        if cells > self.cfl_limit:
            what = "elastic wave speed sqrt((lam + 2 mu) / rho)" if c >= speed else "initial particle speed"
            raise ValueError(
                f"dt={self.dt} is too large for this material and grid: the {what} = {max(c, speed):.4g} "
                f"crosses {cells:.3g} cells per step (cfl_limit={self.cfl_limit}); use dt <= "
                f"{self.cfl_limit * self.dx / max(c, speed):.3g}, a larger dx, a softer material, or cfl_limit=None")

    # ------------------------------------------------------------------ stepping

    def initial_state(self, batch_size: int = 1, velocity: Optional[torch.Tensor] = None) -> State:
        """The rest state: ``x`` = positions, ``v`` = initial velocity, ``C = 0``, ``F = I``.

        Args:
            batch_size: ``B``.
            velocity: optional override, ``[dim]``, ``[N, dim]`` or ``[B, N, dim]``.
        Returns:
            :class:`State` with ``x, v [B, N, dim]``, ``C, F [B, N, dim, dim]``; differentiable
            in the positions/velocity parameters.
        """
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
        B, N, dim = batch_size, self.n_particles, self.dim
        x = self.positions.unsqueeze(0).expand(B, N, dim).contiguous()
        vel = self.velocity if velocity is None else torch.as_tensor(velocity, dtype=x.dtype, device=x.device)
        try:
            v = torch.broadcast_to(vel, (B, N, dim)).contiguous()
        except RuntimeError:
            raise ValueError(f"velocity must broadcast to [{B}, {N}, {dim}], got {list(vel.shape)}") from None
        C = x.new_zeros(B, N, dim, dim)
        F = torch.eye(dim, dtype=x.dtype, device=x.device).expand(B, N, dim, dim).contiguous()
        return State(x, v, C, F)

    def observation_dim(self, with_target: bool = False) -> int:
        """Length of :meth:`observe`'s vector: ``2 * dim * n_groups (+ dim with a target)``."""
        return observation_dim(self.dim, self.n_groups, with_target)

    def observe(self, state: State, target: Optional[TensorLike] = None) -> torch.Tensor:
        """Controller input for ``state``: :func:`torchmpm.observations.group_observation`.

        Returns:
            ``[B, obs_dim]``: mass-weighted centre of mass and mean velocity of each
            actuator group, then ``target`` (``[B, dim]`` or ``[dim]``) if given.
        """
        weights = group_weights(self.group, self.n_groups, self.mass, dtype=state.x.dtype)
        return group_observation(state.x, state.v, self.group, self.n_groups,
                                 self._target(target, state), weights=weights)

    def _target(self, target: Optional[TensorLike], state: State) -> Optional[torch.Tensor]:
        if target is None:
            return None
        t = torch.as_tensor(target, dtype=state.x.dtype, device=state.x.device)
        if t.dim() == 1:
            t = t.unsqueeze(0).expand(state.batch_size, -1)
        if tuple(t.shape) != (state.batch_size, self.dim):
            raise ValueError(f"target must have shape [{self.dim}] or [{state.batch_size}, {self.dim}], "
                             f"got {list(t.shape)}")
        return t

    def actuation_stress(self, activation: torch.Tensor) -> torch.Tensor:
        """Material-space actuation stress ``strength * sum_k a[channel_k] basis_k``.

        Args:
            activation: ``[B, n_actuators]``.
        Returns:
            ``[B, N, dim, dim]``, zero for passive particles; differentiable in ``activation``.
        """
        B = activation.shape[0] if activation.dim() == 2 else -1
        self._check_activation(activation, B, "activation")
        a_pad = torch.cat((activation, activation.new_zeros(B, 1)), dim=1)
        a_p = a_pad[:, self.act_channel]  # [B, N, m]
        return self.strength * torch.einsum("bnm,nmij->bnij", a_p, self.act_basis.to(activation.dtype))

    def particle_activation(self, activation: torch.Tensor) -> torch.Tensor:
        """Per-particle scalar activation ``[B, N]`` (mean over a particle's channels, 0 if passive), for rendering.

        Args:
            activation: ``[B, n_actuators]`` or ``[n_actuators]``.
        """
        squeeze = activation.dim() == 1
        a = activation.unsqueeze(0) if squeeze else activation
        a_pad = torch.cat((a, a.new_zeros(a.shape[0], 1)), dim=1)
        used = (self.act_channel < self.n_actuators).to(a.dtype)  # [N, m]
        out = (a_pad[:, self.act_channel] * used).sum(-1) / used.sum(-1).clamp(min=1)
        return out[0] if squeeze else out

    def _check_activation(self, a: object, B: int, who: object) -> None:
        name = who if isinstance(who, str) else f"controller {type(who).__name__}"
        expected = f"[{B}, {self.n_actuators}] (batch, n_actuators)"
        if not isinstance(a, torch.Tensor):
            raise TypeError(f"{name} must return a tensor of shape {expected}, got {type(a).__name__}")
        if a.dim() != 2 or (B >= 0 and a.shape[0] != B) or a.shape[1] != self.n_actuators:
            raise ValueError(f"{name} output has shape {list(a.shape)}, expected {expected}")
        if not a.is_floating_point():
            raise TypeError(f"{name} output must be floating point, got {a.dtype}")

    def _step(self, t: int, state: State, params: Dict[str, torch.Tensor],
              actuation: Optional[torch.Tensor]) -> State:
        try:
            out = self.step_fn(state.x, state.v, state.C, state.F, **params, actuation=actuation,
                               **self.scene_kwargs())
        except ValueError as exc:
            raise ValueError(f"step {t}: {exc}") from exc
        if self.n_fixed:
            out = self._pin(State(*out))
        return State(*out)

    def _pin(self, s: State) -> State:
        # Fixed particles back to rest: x = rest position, v = 0, C = 0, F = I.
        m1 = self.fixed.view(1, -1, 1)
        m2 = self.fixed.view(1, -1, 1, 1)
        x0 = self.positions.to(s.x.dtype).unsqueeze(0)
        eye = torch.eye(self.dim, dtype=s.F.dtype, device=s.F.device)
        return State(torch.where(m1, x0, s.x), s.v.masked_fill(m1, 0.0), s.C.masked_fill(m2, 0.0),
                     torch.where(m2, eye, s.F))

    def step(self, state: State, activation: Optional[torch.Tensor] = None, *,
             actuation: Optional[torch.Tensor] = None) -> State:
        """Advance ``state`` by one step.

        Args:
            state: :class:`State` with batch ``B``.
            activation: optional ``[B, n_actuators]`` controller activations (scaled by
                ``strength`` and the fibre basis).
            actuation: optional raw material-space stress ``[B, N, dim, dim]``
                (exclusive with ``activation``).
        Returns:
            The next :class:`State`.
        """
        if activation is not None and actuation is not None:
            raise ValueError("give activation or actuation, not both")
        if activation is not None:
            self._check_activation(activation, state.batch_size, "activation")
            actuation = self.actuation_stress(activation.to(state.x.dtype))
        return self._step(0, State(*state), self.step_kwargs(), actuation)

    def rollout(self, state: Optional[State], steps: int, controller: Optional[Controller] = None, *,
                target: Optional[TensorLike] = None, record: Sequence[str] = (),
                callback: Optional[Callable[[int, State], None]] = None,
                checkpoint_every: Optional[int] = None, t0: int = 0,
                progress: Union[bool, ProgressBar] = False) -> RolloutResult:
        """Run ``steps`` steps from ``state`` (``None``: ``initial_state(1)``), driven by ``controller``.

        Each step ``t`` (``t0 <= t < t0 + steps``): ``obs = observe(state, target)``;
        ``a = controller(t, obs)`` (``[B, n_actuators]``); ``state = step(state, a)``.
        Controllers with ``uses_observation = False`` get an empty ``[B, 0]``
        observation (the observation is not computed for them).

        Args:
            state: initial :class:`State`, or None for the rest state with ``B = 1``.
            steps: number of steps ``T >= 1``.
            controller: ``controller(t: int, obs: Tensor[B, obs_dim]) -> Tensor[B, n_actuators]``
                (an ``nn.Module`` from :mod:`torchmpm.controllers` or your own); None for no actuation.
            target: ``[dim]`` or ``[B, dim]``, appended to the observation.
            record: any of ``"x", "v", "C", "F"`` (state after each step, stacked to
                ``[T, B, ...]``), ``"observation"``, ``"activation"``.
            callback: ``callback(t, state_after_step_t)``, called once per step during
                the forward pass (never during checkpoint recomputation). Do not use it
                to build a loss: its tensors are not part of what is checkpointed.
            checkpoint_every: ``k``: keep only every k-th state and recompute each
                k-step segment during backward (``torch.utils.checkpoint``), so memory
                grows like ``T / k`` states plus one segment's graph. Gradients equal
                the un-checkpointed ones. Recorded tensors are still kept in full.
            t0: step index of the first step (what the controller sees).
            progress: True (or a :class:`ProgressBar`) to show forward progress.
        Returns:
            :class:`RolloutResult` with the final state and what was recorded.
        """
        if not isinstance(steps, int) or steps < 1:
            raise ValueError(f"steps must be an int >= 1, got {steps!r}")
        if checkpoint_every is not None and (not isinstance(checkpoint_every, int) or checkpoint_every < 1):
            raise ValueError(f"checkpoint_every must be an int >= 1 or None, got {checkpoint_every!r}")
        bad = [r for r in record if r not in _RECORDABLE]
        if bad or isinstance(record, str):
            raise ValueError(f"record must be a sequence of names from {_RECORDABLE}, got {record!r}")
        if state is None:
            state = self.initial_state(1)
        state = State(*state)
        if state.dim != self.dim or state.n_particles != self.n_particles:
            raise ValueError(f"state has {state.n_particles} particles in {state.dim}D but the simulator has "
                             f"{self.n_particles} in {self.dim}D")
        if controller is not None and self.n_actuators == 0:
            raise ValueError("a controller was given but this simulator has no actuators (n_actuators=0)")
        if "activation" in record and controller is None:
            raise ValueError("record=('activation',) needs a controller")
        B = state.batch_size
        params = self.step_kwargs()
        self.check_stability(params, velocity=state.v)
        target_t = self._target(target, state)
        want_obs = "observation" in record or (controller is not None and getattr(controller, "uses_observation", True))
        weights = group_weights(self.group, self.n_groups, self.mass, dtype=state.x.dtype) if want_obs else None
        state_keys = [r for r in ("x", "v", "C", "F") if r in record]
        rec_obs, rec_act = "observation" in record, "activation" in record
        bar = progress if isinstance(progress, ProgressBar) else ProgressBar(steps, "rollout", enabled=None if progress else False)
        done_segments = set()

        def segment(t_start: int, n: int, *tensors: torch.Tensor) -> Tuple[torch.Tensor, ...]:
            # Runs once in the forward pass and again during backward when checkpointed;
            # side effects (callback, progress) only happen the first time.
            first = t_start not in done_segments
            s = State(*tensors)
            traj = {k: [] for k in state_keys}
            obs_list, act_list = [], []
            for t in range(t_start, t_start + n):
                actuation = None
                obs = None
                if want_obs:
                    obs = group_observation(s.x, s.v, self.group, self.n_groups, target_t, weights=weights)
                if controller is not None:
                    a = controller(t, obs if obs is not None else s.x.new_zeros(B, 0))
                    self._check_activation(a, B, controller)
                    a = a.to(s.x.dtype)
                    actuation = self.actuation_stress(a)
                    if rec_act:
                        act_list.append(a)
                if rec_obs:
                    obs_list.append(obs)
                s = self._step(t, s, params, actuation)
                for k in state_keys:
                    traj[k].append(getattr(s, k))
                if first:
                    if callback is not None:
                        callback(t, s)
                    bar.update()
            done_segments.add(t_start)
            out = list(s)
            out += [torch.stack(traj[k]) for k in state_keys]
            if rec_obs:
                out.append(torch.stack(obs_list))
            if rec_act:
                out.append(torch.stack(act_list))
            return tuple(out)

        use_ckpt = checkpoint_every is not None and torch.is_grad_enabled()
        k = checkpoint_every if use_ckpt else steps
        chunks = []
        tensors = tuple(state)
        try:
            for t_start in range(t0, t0 + steps, k):
                n = min(k, t0 + steps - t_start)
                if use_ckpt:
                    out = checkpoint(segment, t_start, n, *tensors, use_reentrant=False)
                else:
                    out = segment(t_start, n, *tensors)
                tensors = out[:4]
                chunks.append(out[4:])
        finally:
            if not isinstance(progress, ProgressBar):
                bar.close()
        result = RolloutResult(State(*tensors), steps=steps)
        for i, key in enumerate(state_keys):
            result.trajectory[key] = torch.cat([c[i] for c in chunks]) if len(chunks) > 1 else chunks[0][i]
        j = len(state_keys)
        if rec_obs:
            result.observations = torch.cat([c[j] for c in chunks]) if len(chunks) > 1 else chunks[0][j]
            j += 1
        if rec_act:
            result.activations = torch.cat([c[j] for c in chunks]) if len(chunks) > 1 else chunks[0][j]
        return result

    def forward(self, state: Optional[State], steps: int, controller: Optional[Controller] = None,
                **kwargs) -> RolloutResult:
        """Same as :meth:`rollout`."""
        return self.rollout(state, steps, controller, **kwargs)

    def extra_repr(self) -> str:
        params = [n[4:] for n, _ in self.named_parameters(recurse=False) if n.startswith("raw_")]
        return (f"dim={self.dim}, n_particles={self.n_particles}, grid_res={self.grid_res}, dx={self.dx:.6g}, "
                f"dt={self.dt:.6g}, material={self.material!r}, n_groups={self.n_groups}, "
                f"n_actuators={self.n_actuators}, strength={self.strength}, n_fixed={self.n_fixed}, parameters={params}")
