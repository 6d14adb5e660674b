"""The :class:`Robot`: the particles, materials and actuator groups of one soft robot.

A robot is plain data (float64 tensors on the CPU) plus the few functions that
turn it into what :func:`torchmpm.mpm_step` takes: per-particle mass, volume and
Lamé parameters, an initial state, and the actuation stress ``S_p`` of
docs/physics.md "Actuation" built from per-group activations.
"""
from __future__ import annotations

import math
import numbers
import os
from dataclasses import dataclass
from typing import Dict, Iterable, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from ..actuation import KINDS, kind_basis, n_channels
from ..domain import check_inside_box, particle_box
from ..materials import MATERIALS, MaterialLike
from ..materials.per_particle import (PLASTIC_PARAMS, MaterialSpec, MaterialField, check_Jp, check_plastic, fill_unread,
                                      material_fields, material_spec, plastic_defaults, present_models, read_by)
from ..physics import lame_parameters, particle_step_kwargs, rest_state

# Version 2 stores a material id per particle, the plastic parameters and the initial Jp.
_FILE_VERSION = 2
_PER_PARTICLE_FLOATS = PLASTIC_PARAMS + ("Jp",)

ArrayLike = Union[torch.Tensor, np.ndarray, Sequence[float], float]


def _shape_str(shape: Sequence[int]) -> str:
    return "[" + ", ".join(str(int(s)) for s in shape) + "]"


def _as_array(name: str, value: ArrayLike) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a number or an array of numbers, got {type(value).__name__}") from exc
    return arr


def _unchecked_per_particle(name: str, value: ArrayLike, n: int) -> torch.Tensor:
    """A per-particle float parameter (a number or ``[N]``) as a float64 tensor ``[N]``, values unchecked."""
    arr = _as_array(name, value)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    elif arr.shape != (n,):
        raise ValueError(f"{name} must be a number or have shape [{n}] (one value per particle), "
                         f"got shape {_shape_str(arr.shape)}")
    return torch.from_numpy(arr.copy())


def _per_particle(name: str, value: ArrayLike, n: int) -> torch.Tensor:
    """A per-particle float parameter (a number or ``[N]``) as a finite float64 tensor ``[N]``."""
    out = _unchecked_per_particle(name, value, n)
    arr = out.numpy()
    bad = ~np.isfinite(arr)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name} must be finite for every particle, got {name}[{i}] = {arr[i]}")
    return out


def _field_indices(field: Optional[ArrayLike], n: int) -> torch.Tensor:
    """``field`` as ``[n]`` int64 contact-field indices ``>= 0`` (all 0 when None)."""
    if field is None:
        return torch.zeros(n, dtype=torch.long)
    if isinstance(field, torch.Tensor):
        field = field.detach().cpu().numpy()
    raw = np.asarray(field)
    if raw.ndim == 0:
        raw = np.full(n, raw)
    if raw.shape != (n,):
        raise ValueError(f"field must be an int or have shape [{n}] (one field index per particle), "
                         f"got {_shape_str(raw.shape)}")
    if raw.dtype.kind not in "iu" and not (raw.dtype.kind == "f" and np.all(raw == np.round(raw))):
        raise TypeError(f"field must hold integer field indices, got dtype {raw.dtype}")
    out = raw.astype(np.int64)
    if (out < 0).any():
        i = int(np.flatnonzero(out < 0)[0])
        raise ValueError(f"field must hold field indices >= 0, got field[{i}] = {out[i]}")
    return torch.from_numpy(out.copy())


def _batch(batch_size) -> int:
    if not isinstance(batch_size, int) or isinstance(batch_size, bool) or batch_size < 1:
        raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
    return batch_size


def _first_bad(name: str, t: torch.Tensor, bad: torch.Tensor, expected: str) -> None:
    if bool(bad.any()):
        i = int(torch.nonzero(bad)[0, 0])
        raise ValueError(f"{name} must be {expected} for every particle, got {name}[{i}] = {float(t[i])!r}"
                         f" ({int(bad.sum())} particle(s) out of range)")


@dataclass(frozen=True)
class ActuatorGroup:
    """One actuator: a set of particles driven by the same activation channel(s).

    Attributes:
        name: unique name within a robot (e.g. ``"leg_left"``).
        fiber: unit fibre direction ``d`` in material space, ``dim`` floats; it is
            normalised on construction. Only ``"uniaxial"`` uses it in the stress;
            the others keep it as metadata (e.g. for rendering).
        kind: ``"uniaxial"`` (1 channel, ``S = s a d d^T``), ``"three_axis"``
            (``dim`` channels, ``S = s diag(a)``) or ``"pneumatic"`` (1 channel,
            ``S = s a I``). Signs: the stress adds ``F S`` to the elastic ``P``,
            so ``a > 0`` acts like tension, which the material relieves by
            contracting (a uniaxial fibre shortens along ``d``, a pneumatic
            chamber shrinks); inflating a pneumatic chamber is ``a < 0``.
    """

    name: str
    fiber: Tuple[float, ...]
    kind: str = "uniaxial"

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"ActuatorGroup name must be a non-empty string, got {self.name!r}")
        if self.kind not in KINDS:
            raise ValueError(f"ActuatorGroup {self.name!r}: kind must be one of {KINDS}, got {self.kind!r}")
        fib = _as_array(f"fiber of group {self.name!r}", self.fiber)
        if fib.ndim != 1 or fib.shape[0] not in (2, 3):
            raise ValueError(f"ActuatorGroup {self.name!r}: fiber must be 2 or 3 numbers, "
                             f"got shape {_shape_str(fib.shape)} ({self.fiber!r})")
        norm = float(np.linalg.norm(fib))
        if not math.isfinite(norm) or norm < 1e-12:
            raise ValueError(f"ActuatorGroup {self.name!r}: fiber must be a finite non-zero vector, got {self.fiber!r}")
        # Only rescale when needed, so that a saved unit fibre reloads bit for bit.
        if abs(norm - 1.0) > 1e-12:
            fib = fib / norm
        object.__setattr__(self, "fiber", tuple(float(f) for f in fib))

    def n_channels(self, dim: int) -> int:
        """Number of activation channels: ``dim`` for three_axis, else 1."""
        return n_channels(self.kind, dim)


def make_group(group: Union[ActuatorGroup, dict, tuple]) -> ActuatorGroup:
    """Coerce an :class:`ActuatorGroup`, a ``dict`` of its fields or a ``(name, fiber[, kind])`` tuple."""
    if isinstance(group, ActuatorGroup):
        return group
    if isinstance(group, dict):
        unknown = set(group) - {"name", "fiber", "kind"}
        if unknown:
            raise ValueError(f"actuator group dict has unknown keys {sorted(unknown)}; expected name, fiber, kind")
        return ActuatorGroup(group["name"], tuple(group["fiber"]), group.get("kind", "uniaxial"))
    if isinstance(group, (tuple, list)) and len(group) in (2, 3):
        return ActuatorGroup(*group)
    raise TypeError(f"actuator group must be an ActuatorGroup, a dict or a (name, fiber, kind) tuple, got {group!r}")


class _Builder:
    """A :class:`Robot` attribute that is a builder function of a sibling module, imported on first use.

    ``Robot.from_mesh`` *is* ``torchmpm.robot.mesh.from_mesh``, so ``help()``
    shows its whole documentation and signature; the import waits for the first
    use because the builder modules import this one.
    """

    def __init__(self, module: str, name: str) -> None:
        self.module, self.name = module, name

    def __get__(self, obj, owner=None):
        import importlib
        return getattr(importlib.import_module(f"{__package__}.{self.module}"), self.name)


class Robot:
    """Particles of one soft robot with materials and actuator groups.

    Attributes:
        positions: ``[N, dim]`` float64 initial particle positions (world units).
        E, nu, density, particle_volume: ``[N]`` float64 Young's modulus, Poisson's
            ratio, density and initial particle volume ``V_p``. A fluid ignores
            ``mu``: its bulk stiffness is ``lam(E, nu)``.
        material_id: ``[N]`` int64 model of each particle, an index into
            :data:`torchmpm.materials.MATERIALS` (docs/physics.md).
        material: what :func:`torchmpm.mpm_step`'s ``material=`` takes: the name when
            every particle has the same model, else :attr:`material_id`.
        yield_stress, friction_angle: ``[N]`` float64 von Mises ``tau_Y`` and sand's
            friction angle in degrees; NaN where not given (only their model reads them).
        theta_c, theta_s, xi: ``[N]`` float64 snow parameters (defaults 2.5e-2, 7.5e-3, 10).
        Jp: ``[N]`` float64 snow's initial plastic volume ratio (default 1).
        group: ``[N]`` int64 actuator group id per particle, ``-1`` for passive.
        groups: the :class:`ActuatorGroup` of each id, in id order.
        fixed: ``[N]`` bool, particles the scene should hold in place (e.g. a
            clamped base). The robot only records it; a simulator decides how to
            enforce it (for instance by resetting their velocity every step).
        field: ``[N]`` int64 contact field (body) of each particle: particles of
            different fields meet through multi-field contact, each field with a grid
            velocity field of its own (docs/physics.md, "Multi-field contact"); all 0
            (one body, the single-field step) unless given or made by
            ``Robot.combine(..., separate_fields=True)``.
    """

    #: What the out-of-domain message of :meth:`check_inside` adds for this robot
    #: (a builder's way to size and place it, e.g. ``from_mesh``'s ``fit=``); None for
    #: none. Kept by copies, moves and scalings, not written by :meth:`save`.
    placement_hint: Optional[str] = None

    def __init__(
        self,
        positions: ArrayLike,
        *,
        particle_volume: ArrayLike,
        E: ArrayLike = 1000.0,
        nu: ArrayLike = 0.3,
        density: ArrayLike = 1.0,
        group: Optional[ArrayLike] = None,
        groups: Iterable[Union[ActuatorGroup, dict, tuple]] = (),
        material: Union[MaterialLike, Sequence, np.ndarray, torch.Tensor] = "neo_hookean",
        fixed: Optional[ArrayLike] = None,
        yield_stress: Optional[ArrayLike] = None,
        friction_angle: Optional[ArrayLike] = None,
        theta_c: Optional[ArrayLike] = None,
        theta_s: Optional[ArrayLike] = None,
        xi: Optional[ArrayLike] = None,
        Jp: Optional[ArrayLike] = None,
        field: Optional[ArrayLike] = None,
    ) -> None:
        """Build and validate a robot.

        Args:
            positions: ``[N, dim]`` (dim 2 or 3) particle positions.
            particle_volume, E, nu, density: a number or ``[N]``; ``> 0`` except
                ``nu`` which must lie in ``(-1, 0.5)``.
            group: ``[N]`` ints in ``[-1, len(groups))``; default all passive.
            groups: the actuator groups, see :func:`make_group`.
            material: one model for all particles, as a material value
                (``Sand(friction_angle=30)``; its parameters count as given), a name of
                ``MATERIALS`` (also ``"sand:friction_angle=30"``) or an id; or ``[N]``
                names or ids, one per particle (:func:`torchmpm.materials.per_particle.material_ids`).
            fixed: ``[N]`` bools; default all False.
            yield_stress: a number or ``[N]``; von Mises' ``tau_Y > 0``, required for
                von Mises particles.
            friction_angle: a number or ``[N]``; sand's friction angle in degrees in
                ``(0, 90)``, required for sand particles.
            theta_c, theta_s, xi: numbers or ``[N]``; snow's critical compression
                (in ``[0, 1)``) and stretch and hardening (``>= 0``); docs/physics.md's
                defaults when None.
            Jp: a number or ``[N]``; snow's initial plastic volume ratio (> 0), default 1.
            field: ``[N]`` ints ``>= 0``, the contact field (body) of each particle;
                default all 0.
            A parameter may hold anything (NaN included) at particles whose model
            does not read it.

        Raises:
            ValueError: bad shapes or values, naming the argument and the first bad
                particle: an unknown material name or id, a missing or non-positive
                yield stress, a friction angle outside ``(0, 90)``, ...
        """
        pos = _as_array("positions", positions)
        if pos.ndim != 2 or pos.shape[1] not in (2, 3):
            raise ValueError(f"positions must have shape [N, dim] with dim 2 or 3, got {_shape_str(pos.shape)}")
        n, dim = pos.shape
        if n == 0:
            raise ValueError("positions is empty: a robot needs at least one particle")
        if not np.isfinite(pos).all():
            i = int(np.flatnonzero(~np.isfinite(pos).all(1))[0])
            raise ValueError(f"positions must be finite, got positions[{i}] = {pos[i].tolist()}")
        self.positions = torch.from_numpy(pos.copy())
        self.E = _per_particle("E", E, n)
        self.nu = _per_particle("nu", nu, n)
        self.density = _per_particle("density", density, n)
        self.particle_volume = _per_particle("particle_volume", particle_volume, n)
        _first_bad("E", self.E, self.E <= 0, "> 0")
        _first_bad("nu", self.nu, (self.nu <= -1) | (self.nu >= 0.5), "in (-1, 0.5)")
        _first_bad("density", self.density, self.density <= 0, "> 0")
        _first_bad("particle_volume", self.particle_volume, self.particle_volume <= 0, "> 0")
        self.material_id, given = material_fields(material, n, dict(
            yield_stress=yield_stress, friction_angle=friction_angle, theta_c=theta_c, theta_s=theta_s, xi=xi))
        for name, default in plastic_defaults(n).items():
            values = default if given[name] is None else _unchecked_per_particle(name, given[name], n)
            check_plastic(name, values, self.material_id)
            setattr(self, name, values)
        self.Jp = torch.ones(n, dtype=torch.float64) if Jp is None else _unchecked_per_particle("Jp", Jp, n)
        check_Jp(self.Jp, self.material_id)

        self.groups: List[ActuatorGroup] = [make_group(g) for g in groups]
        names = [g.name for g in self.groups]
        dup = sorted({x for x in names if names.count(x) > 1})
        if dup:
            raise ValueError(f"actuator group names must be unique, got duplicates {dup}")
        for g in self.groups:
            if len(g.fiber) != dim:
                raise ValueError(f"group {g.name!r} has a {len(g.fiber)}-d fiber {g.fiber} but the robot is {dim}-d")

        if group is None:
            grp = np.full(n, -1, dtype=np.int64)
        else:
            if isinstance(group, torch.Tensor):
                group = group.detach().cpu().numpy()
            raw = np.asarray(group)
            if raw.shape != (n,):
                raise ValueError(f"group must have shape [{n}] (one id per particle), got {_shape_str(raw.shape)}")
            if raw.dtype.kind not in "iu" and not (raw.dtype.kind == "f" and np.all(raw == np.round(raw))):
                raise TypeError(f"group must hold integer ids, got dtype {raw.dtype}")
            grp = raw.astype(np.int64)
        bad = (grp < -1) | (grp >= len(self.groups))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"group ids must be in [-1, {len(self.groups) - 1}] (-1 = passive, "
                             f"{len(self.groups)} groups), got group[{i}] = {grp[i]}")
        self.group = torch.from_numpy(grp.copy())

        if fixed is None:
            fx = np.zeros(n, dtype=bool)
        else:
            if isinstance(fixed, torch.Tensor):
                fixed = fixed.detach().cpu().numpy()
            fx = np.asarray(fixed)
            if fx.ndim == 0:
                fx = np.full(n, bool(fx))
            if fx.shape != (n,):
                raise ValueError(f"fixed must be a bool or have shape [{n}], got {_shape_str(fx.shape)}")
            fx = fx.astype(bool)
        self.fixed = torch.from_numpy(fx.copy())
        self.field = _field_indices(field, n)
        self._index_cache: Dict[str, tuple] = {}

    # ------------------------------------------------------------------ sizes
    @property
    def dim(self) -> int:
        """Spatial dimension, 2 or 3."""
        return int(self.positions.shape[1])

    @property
    def n_particles(self) -> int:
        """Number of particles ``N``."""
        return int(self.positions.shape[0])

    def __len__(self) -> int:
        return self.n_particles

    @property
    def mass(self) -> torch.Tensor:
        """``[N]`` float64 particle mass ``density * particle_volume``."""
        return self.density * self.particle_volume

    @property
    def material(self) -> MaterialSpec:
        """The model of all particles by name when they share one, else the ``[N]`` ids :attr:`material_id`."""
        return material_spec(self.material_id)

    @property
    def material_field(self) -> MaterialField:
        """The material of every particle (ids, plastic parameters, initial ``Jp``), as ``Simulator(material=...)`` takes it."""
        return MaterialField(self.material_id, {name: getattr(self, name) for name in PLASTIC_PARAMS}, self.Jp)

    @property
    def materials(self) -> Tuple[str, ...]:
        """Names of the models of this robot's particles, in id order."""
        return present_models(self.material_id)

    @property
    def has_snow(self) -> bool:
        """Whether a particle is snow, i.e. the state carries ``Jp``."""
        return "snow" in self.materials

    @property
    def n_groups(self) -> int:
        """Number of actuator groups."""
        return len(self.groups)

    @property
    def n_actuators(self) -> int:
        """Number of activation channels: 1 per uniaxial/pneumatic group, ``dim`` per three_axis group."""
        return sum(g.n_channels(self.dim) for g in self.groups)

    def actuator_slices(self) -> List[slice]:
        """Channel range of each group: ``activation[:, robot.actuator_slices()[g]]`` drives group ``g``."""
        out, start = [], 0
        for g in self.groups:
            k = g.n_channels(self.dim)
            out.append(slice(start, start + k))
            start += k
        return out

    def channel_groups(self) -> torch.Tensor:
        """``[n_actuators]`` int64: the group id each activation channel belongs to."""
        ids = [gi for gi, g in enumerate(self.groups) for _ in range(g.n_channels(self.dim))]
        return torch.tensor(ids, dtype=torch.long)

    def group_id(self, name: str) -> int:
        """Id of the group called ``name``."""
        for i, g in enumerate(self.groups):
            if g.name == name:
                return i
        raise KeyError(f"no actuator group named {name!r}; groups are {[g.name for g in self.groups]}")

    def group_mask(self, name_or_id: Union[str, int]) -> torch.Tensor:
        """``[N]`` bool mask of the particles of one group (by name or id; ``-1`` = passive)."""
        gid = self.group_id(name_or_id) if isinstance(name_or_id, str) else int(name_or_id)
        return self.group == gid

    def group_counts(self) -> Dict[str, int]:
        """Particles per group name, in id order (passive particles are not included)."""
        counts = torch.bincount(self.group[self.group >= 0], minlength=self.n_groups)
        return {g.name: int(c) for g, c in zip(self.groups, counts)}

    @property
    def n_fields(self) -> int:
        """The number of contact fields (bodies), ``max(field) + 1``; 1 for a single body."""
        return int(self.field.max()) + 1

    @property
    def n_passive(self) -> int:
        """Number of particles in no actuator group."""
        return int((self.group < 0).sum())

    # --------------------------------------------------------------- physics
    def lame(self) -> Tuple[torch.Tensor, torch.Tensor]:
        """Lamé parameters ``(mu [N], lam [N])`` (float64) from ``E`` and ``nu``
        (:func:`torchmpm.physics.lame_parameters`)."""
        return lame_parameters(self.E, self.nu)

    def _basis(self) -> torch.Tensor:
        # One dim x dim matrix per channel, so the stress is a single weighted sum.
        mats = [kind_basis(g.kind, g.fiber, self.dim) for g in self.groups]
        return torch.cat(mats) if mats else torch.zeros(0, self.dim, self.dim, dtype=torch.float64)

    def _particle_index(self, device: torch.device) -> torch.Tensor:
        # Passive particles point at an extra all-zero slot. Cached per device (keyed on
        # the group tensor's identity and version) because a simulator calls this each step.
        key = str(device)
        hit = self._index_cache.get(key)
        if hit is not None and hit[0] is self.group and hit[1] == self.group._version and hit[2] == self.n_groups:
            return hit[3]
        idx = torch.where(self.group >= 0, self.group, torch.full_like(self.group, self.n_groups)).to(device)
        self._index_cache[key] = (self.group, self.group._version, self.n_groups, idx)
        return idx

    def actuation_stress(self, activation: torch.Tensor,
                         strength: Union[float, torch.Tensor] = 1.0) -> torch.Tensor:
        """Material-space actuation stress ``S_p`` of every particle (docs/physics.md "Actuation").

        Args:
            activation: ``[B, n_actuators]`` (or ``[n_actuators]``) activations, channels
                laid out as :meth:`actuator_slices`.
            strength: a number, or ``[n_groups]`` per-group strengths (may require grad).
        Returns:
            ``[B, N, dim, dim]`` (``[N, dim, dim]`` for 1-d ``activation``), dtype and device
            of ``activation``: ``s a d d^T`` (uniaxial), ``s diag(a)`` (three_axis),
            ``s a I`` (pneumatic), zero for passive particles. Differentiable in
            ``activation`` and ``strength``.
        """
        if not isinstance(activation, torch.Tensor):
            raise TypeError(f"activation must be a torch.Tensor of shape [B, {self.n_actuators}], "
                            f"got {type(activation).__name__}")
        if not activation.is_floating_point():
            raise TypeError(f"activation must be a floating point tensor, got dtype {activation.dtype}")
        single = activation.dim() == 1
        act = activation.unsqueeze(0) if single else activation
        if act.dim() != 2 or act.shape[1] != self.n_actuators:
            raise ValueError(f"activation must have shape [B, {self.n_actuators}] (n_actuators = {self.n_actuators}"
                             f" for groups {[(g.name, g.kind) for g in self.groups]}), "
                             f"got {_shape_str(activation.shape)}")
        dtype, device = act.dtype, act.device
        G = self.n_groups
        if isinstance(strength, torch.Tensor):
            s = strength.to(dtype=dtype, device=device)
            if s.dim() == 0:
                s = s.expand(G)
            elif tuple(s.shape) != (G,):
                raise ValueError(f"strength must be a number or a tensor of shape [{G}] (one per group), "
                                 f"got {_shape_str(strength.shape)}")
        elif isinstance(strength, numbers.Real) and not isinstance(strength, bool) and math.isfinite(strength):
            s = torch.full((G,), float(strength), dtype=dtype, device=device)
        else:
            raise TypeError(f"strength must be a finite number or a [{G}] tensor, got {strength!r}")
        B = act.shape[0]
        dim = self.dim
        basis = self._basis().to(dtype=dtype, device=device)  # [C, dim, dim]
        chan = self.channel_groups().to(device)  # [C]
        coef = act * s[chan]  # [B, C]
        per_channel = coef[:, :, None, None] * basis  # [B, C, dim, dim]
        per_group = torch.zeros(B, G + 1, dim, dim, dtype=dtype, device=device).index_add(1, chan, per_channel)
        out = per_group[:, self._particle_index(device)]  # [B, N, dim, dim]
        return out[0] if single else out

    def step_kwargs(self, dtype: torch.dtype = torch.float32, device: Union[str, torch.device] = "cpu",
                    batch_size: Optional[int] = None) -> Dict[str, torch.Tensor]:
        """Per-particle arguments of :func:`torchmpm.mpm_step`.

        Returns:
            ``{"mass", "volume", "mu", "lam"}``, each ``[N]`` (or ``[batch_size, N]``
            when given, an expanded view) in ``dtype`` on ``device``. The material
            name is :attr:`material` (pass it as ``material=``).
        """
        out = particle_step_kwargs(volume=self.particle_volume, density=self.density, E=self.E, nu=self.nu)
        # copy=True so that in-place edits of the result never reach the robot's own data.
        out = {k: v.to(dtype=dtype, device=device, copy=True) for k, v in out.items()}
        if batch_size is not None:
            out = {k: v.unsqueeze(0).expand(_batch(batch_size), -1) for k, v in out.items()}
        return out

    def material_kwargs(self, dtype: torch.dtype = torch.float32, device: Union[str, torch.device] = "cpu",
                        batch_size: Optional[int] = None) -> Dict[str, Union[str, torch.Tensor]]:
        """The material arguments of :func:`torchmpm.mpm_step`: ``material`` and the plastic parameters it reads.

        Returns:
            ``{"material": name or [N] int64 ids, <parameter>: [N] ...}`` with each of
            ``yield_stress``, ``friction_angle``, ``theta_c``, ``theta_s``, ``xi`` that a
            particle's model reads, in ``dtype`` on ``device`` (``[batch_size, N]``
            expanded views when given); particles that do not read one hold the
            readers' mean (:func:`torchmpm.materials.per_particle.fill_unread`). Snow's
            state is :meth:`initial_Jp`.
        """
        spec = self.material
        out: Dict[str, Union[str, torch.Tensor]] = {
            "material": spec if isinstance(spec, str) else spec.to(device)}
        for name in read_by(self.material_id):
            value = fill_unread(name, getattr(self, name), self.material_id).to(dtype=dtype, device=device)
            out[name] = value if batch_size is None else value.unsqueeze(0).expand(_batch(batch_size), -1)
        return out

    def initial_Jp(self, batch_size: int = 1, dtype: torch.dtype = torch.float32,
                   device: Union[str, torch.device] = "cpu") -> Optional[torch.Tensor]:
        """Snow's initial plastic volume ratio ``[batch_size, N]`` (a fresh tensor), or None without snow particles."""
        if not self.has_snow:
            return None
        return self.Jp.to(dtype=dtype, device=device).unsqueeze(0).repeat(_batch(batch_size), 1)

    def initial_state(self, batch_size: int = 1, dtype: torch.dtype = torch.float32,
                      device: Union[str, torch.device] = "cpu",
                      velocity: Optional[ArrayLike] = None) -> Tuple[torch.Tensor, ...]:
        """Rest state ``(x, v, C, F)`` for a batch of ``batch_size`` copies.

        Args:
            velocity: initial velocity, ``[dim]`` (all particles), ``[N, dim]`` or
                ``[B, N, dim]``; default zero.
        Returns:
            ``x [B, N, dim]``, ``v [B, N, dim]``, ``C [B, N, dim, dim]`` (zeros),
            ``F [B, N, dim, dim]`` (identity), fresh contiguous tensors.
        """
        if velocity is not None and not isinstance(velocity, torch.Tensor):
            velocity = torch.as_tensor(np.asarray(velocity, dtype=np.float64))
        return rest_state(self.positions, batch_size, velocity, dtype=dtype, device=device)

    # ------------------------------------------------------------- geometry
    def bounding_box(self) -> Tuple[torch.Tensor, torch.Tensor]:
        """``(lower [dim], upper [dim])`` float64 corners of the particle positions."""
        return self.positions.min(0).values, self.positions.max(0).values

    def _replace(self, **changes) -> "Robot":
        fields = dict(positions=self.positions, particle_volume=self.particle_volume, E=self.E, nu=self.nu,
                      density=self.density, group=self.group, groups=list(self.groups),
                      material=self.material_id, fixed=self.fixed, field=self.field,
                      **{k: getattr(self, k) for k in _PER_PARTICLE_FLOATS})
        fields.update(changes)
        out = Robot(fields.pop("positions"), **fields)
        out.placement_hint = self.placement_hint
        return out

    def copy(self) -> "Robot":
        """An independent copy."""
        return self._replace()

    def translate(self, offset: ArrayLike) -> "Robot":
        """A new robot moved by ``offset`` (``dim`` numbers)."""
        off = _as_array("offset", offset)
        if off.shape != (self.dim,):
            raise ValueError(f"offset must have {self.dim} components, got shape {_shape_str(off.shape)} ({offset!r})")
        return self._replace(positions=self.positions + torch.from_numpy(off))

    def scale(self, factor: float, about: Optional[ArrayLike] = None) -> "Robot":
        """A new robot scaled uniformly by ``factor`` about ``about`` (default: the
        bounding box's lower corner, so a robot standing on the floor stays there).

        Particle volumes scale by ``factor**dim`` so that the mass per volume (and
        the total mass over the total volume) is unchanged.
        """
        if not isinstance(factor, numbers.Real) or not math.isfinite(factor) or factor <= 0:
            raise ValueError(f"factor must be a finite number > 0, got {factor!r}")
        if about is None:
            centre = self.bounding_box()[0]
        else:
            c = _as_array("about", about)
            if c.shape != (self.dim,):
                raise ValueError(f"about must have {self.dim} components, got shape {_shape_str(c.shape)}")
            centre = torch.from_numpy(c)
        return self._replace(positions=centre + (self.positions - centre) * factor,
                             particle_volume=self.particle_volume * factor ** self.dim)

    def check_inside(self, dx: float, grid_res: Union[int, Sequence[int]], bound: Optional[int] = 3) -> None:
        """Raise ``ValueError`` unless every particle lies inside the simulation domain.

        The rule is :func:`torchmpm.domain.particle_box`: per axis of ``R`` nodes,
        ``dx / 2 <= x < (R - 1.5) dx`` so that each particle's 3^dim stencil stays on
        the grid (what :class:`torchmpm.Simulator` and the step require), and with
        walls ``bound`` cells thick also ``bound dx <= x < (R - 1 - bound) dx``:
        the robot starts inside the walls. ``bound=None`` checks the grid rule alone.
        The message gives the valid box per axis as numbers.
        """
        blo, bhi = self.bounding_box()
        span = ", ".join(f"[{float(a):.6g}, {float(b):.6g}] on axis {d}" for d, (a, b) in enumerate(zip(blo, bhi)))
        hint = f"the robot spans {span}; move it with translate() or shrink it with scale()"
        valid_dx = isinstance(dx, numbers.Real) and not isinstance(dx, bool) and math.isfinite(dx) and dx > 0
        if self.placement_hint and valid_dx:
            box = particle_box(dx, grid_res, bound, self.dim)
            fmt = lambda v: "(" + ", ".join(f"{x:.4g}" for x in v) + ")"  # noqa: E731
            # Rounded inwards, so the suggested box lies inside the valid one.
            lo = [math.ceil(a * 1e4) / 1e4 for a, _ in box]
            hi = [math.floor(b * 1e4) / 1e4 for _, b in box]
            hint += f"; {self.placement_hint}, e.g. fit=({fmt(lo)}, {fmt(hi)}), the whole valid box"
        check_inside_box(self.positions, dx, grid_res, bound, hint=hint)

    # ---------------------------------------------------------- combination
    @staticmethod
    def combine(*robots: Union["Robot", Sequence["Robot"]], merge_groups: bool = False,
                separate_fields: bool = False) -> "Robot":
        """Concatenate robots (and passive parts: a sand bed, a water block) into one scene.

        ``Robot.combine(walker, bed)`` or ``Robot.combine([walker, bed])``. Particles
        are concatenated in order with everything they carry: positions, volume,
        ``E``, ``nu``, density, ``fixed``, their material id and plastic parameters
        and initial ``Jp``, so the parts may use different models (docs/physics.md:
        one step mixes them). Group ids are renumbered in order; passive parts stay
        passive. A group name that was already used gets a ``_1``, ``_2``... suffix,
        unless ``merge_groups`` is true: then groups with the same name become one
        group (their kind and fibre must agree). All parts must share ``dim``.

        ``separate_fields``: each part becomes a contact field (body) of its own (its
        fields are numbered after the previous parts'), so that the parts meet through
        multi-field contact (docs/physics.md, "Multi-field contact": they can slip and
        separate, with a pair friction ``Simulator(field_friction=...)``); false (the
        default) keeps each particle's ``field`` as it is, so parts of one field share
        one grid velocity field.
        """
        if len(robots) == 1 and not isinstance(robots[0], Robot):
            robots = tuple(robots[0])
        robots = list(robots)
        if not robots:
            raise ValueError("combine needs at least one robot, got none")
        for r in robots:
            if not isinstance(r, Robot):
                raise TypeError(f"combine takes Robot objects, got {type(r).__name__}")
        dim = robots[0].dim
        for i, r in enumerate(robots):
            if r.dim != dim:
                raise ValueError(f"cannot combine a {dim}-d robot with a {r.dim}-d one (robot {i})")
        groups: List[ActuatorGroup] = []
        by_name: Dict[str, int] = {}
        ids = []
        for r in robots:
            remap = []
            for g in r.groups:
                if g.name in by_name and merge_groups:
                    prev = groups[by_name[g.name]]
                    if prev.kind != g.kind or not np.allclose(prev.fiber, g.fiber, atol=1e-12):
                        raise ValueError(f"cannot merge groups named {g.name!r}: {prev} differs from {g}")
                    remap.append(by_name[g.name])
                    continue
                name = g.name
                k = 1
                while name in by_name:
                    name = f"{g.name}_{k}"
                    k += 1
                by_name[name] = len(groups)
                remap.append(len(groups))
                groups.append(ActuatorGroup(name, g.fiber, g.kind))
            table = torch.tensor(remap + [-1], dtype=torch.long)  # index -1 -> passive
            ids.append(table[r.group])
        cat = lambda attr: torch.cat([getattr(r, attr) for r in robots])  # noqa: E731
        field = cat("field")
        if separate_fields:
            offsets, base = [], 0
            for r in robots:
                offsets.append(torch.full((r.n_particles,), base, dtype=torch.long))
                base += int(r.field.max()) + 1
            field = field + torch.cat(offsets)
        out = Robot(cat("positions"), particle_volume=cat("particle_volume"), E=cat("E"), nu=cat("nu"),
                    density=cat("density"), group=torch.cat(ids), groups=groups, material=cat("material_id"),
                    fixed=cat("fixed"), field=field, **{k: cat(k) for k in _PER_PARTICLE_FLOATS})
        out.placement_hint = "; ".join(dict.fromkeys(r.placement_hint for r in robots if r.placement_hint)) or None
        return out

    def __add__(self, other: "Robot") -> "Robot":
        if not isinstance(other, Robot):
            return NotImplemented
        return Robot.combine([self, other])

    def __radd__(self, other):
        # Lets sum(robots) work (it starts from 0).
        if isinstance(other, int) and other == 0:
            return self
        return NotImplemented

    # ------------------------------------------------------------------ I/O
    def save(self, path: Union[str, os.PathLike]) -> str:
        """Write the robot to an ``.npz`` file (no pickles); returns the path written.

        ``numpy`` adds the ``.npz`` suffix when ``path`` lacks it.
        """
        path = os.fspath(path)
        if not path.endswith(".npz"):
            path += ".npz"
        G = self.n_groups
        np.savez(
            path,
            format=np.array("torchmpm.robot"),
            version=np.array(_FILE_VERSION),
            material=self.material_id.numpy(),
            **{k: getattr(self, k).numpy() for k in _PER_PARTICLE_FLOATS},
            positions=self.positions.numpy(),
            E=self.E.numpy(), nu=self.nu.numpy(), density=self.density.numpy(),
            particle_volume=self.particle_volume.numpy(),
            group=self.group.numpy(), fixed=self.fixed.numpy(), field=self.field.numpy(),
            group_names=np.array([g.name for g in self.groups], dtype=str),
            group_kinds=np.array([g.kind for g in self.groups], dtype=str),
            group_fibers=np.array([g.fiber for g in self.groups], dtype=np.float64).reshape(G, self.dim),
        )
        return path

    @classmethod
    def load(cls, path: Union[str, os.PathLike]) -> "Robot":
        """Read a robot written by :meth:`save` (exact round trip)."""
        path = os.fspath(path)
        if not os.path.exists(path):
            raise FileNotFoundError(f"robot file not found: {path!r}")
        try:
            data = np.load(path, allow_pickle=False)
        except Exception as exc:  # numpy raises several types for non-npz files
            raise ValueError(f"cannot read {path!r} as a .npz robot file: {exc}") from exc
        with data:
            need = ("format", "version", "material", "positions", "E", "nu", "density", "particle_volume",
                    "group", "fixed", "group_names", "group_kinds", "group_fibers")
            missing = [k for k in need if k not in data.files]
            if missing or str(data["format"]) != "torchmpm.robot":
                raise ValueError(f"{path!r} is not a torchmpm robot file (missing {missing or ['format']})")
            if int(data["version"]) > _FILE_VERSION:
                raise ValueError(f"{path!r} has robot file version {int(data['version'])}, newer than "
                                 f"this torchmpm reads ({_FILE_VERSION})")
            groups = [ActuatorGroup(str(n), tuple(float(v) for v in f), str(k))
                      for n, k, f in zip(data["group_names"], data["group_kinds"], data["group_fibers"])]
            # Version 1 wrote one material name and no plastic state.
            material = str(data["material"]) if data["material"].ndim == 0 else data["material"]
            plastic = {k: data[k] for k in _PER_PARTICLE_FLOATS if k in data.files}
            field = data["field"] if "field" in data.files else None  # files before contact fields: one body
            return cls(data["positions"], particle_volume=data["particle_volume"], E=data["E"], nu=data["nu"],
                       density=data["density"], group=data["group"], groups=groups,
                       material=material, fixed=data["fixed"], field=field, **plastic)

    # ------------------------------------------------------------- builders
    #: A 3D robot filling a mesh: :func:`torchmpm.robot.mesh.from_mesh` itself.
    from_mesh = _Builder("mesh", "from_mesh")
    #: A 2D robot from a picture: :func:`torchmpm.robot.image.from_image` itself.
    from_image = _Builder("image", "from_image")

    # ------------------------------------------------------------------ misc
    def summary(self) -> str:
        """Multi-line human-readable description: counts per group, materials, extent."""
        lo, hi = self.bounding_box()
        fmt = lambda t: "(" + ", ".join(f"{float(v):.4g}" for v in t) + ")"  # noqa: E731
        counts = torch.bincount(self.material_id, minlength=len(MATERIALS))
        mats = ", ".join(f"{MATERIALS[i]} {int(counts[i])}" for i in range(len(MATERIALS)) if counts[i])
        lines = [f"{self.n_particles} particles, dim {self.dim}, materials {{{mats}}}, "
                 f"{self.n_groups} actuator groups ({self.n_actuators} channels), "
                 f"{self.n_passive} passive, {int(self.fixed.sum())} fixed"
                 + (f", {self.n_fields} contact fields" if self.n_fields > 1 else ""),
                 f"bounding box {fmt(lo)} .. {fmt(hi)}, total mass {float(self.mass.sum()):.6g}, "
                 f"total volume {float(self.particle_volume.sum()):.6g}"]
        for g, (name, c) in zip(self.groups, self.group_counts().items()):
            lines.append(f"  {name}: {c} particles ({g.kind}, fiber {fmt(g.fiber)})")
        return "\n".join(lines)

    def __repr__(self) -> str:
        counts = ", ".join(f"{k}: {v}" for k, v in self.group_counts().items())
        return (f"Robot(dim={self.dim}, particles={self.n_particles}, materials={self.materials}, "
                f"groups={self.n_groups} {{{counts}}}, actuators={self.n_actuators}, "
                f"passive={self.n_passive}, fixed={int(self.fixed.sum())})")
