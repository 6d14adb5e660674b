"""The stored per-particle quantities of a simulated body, any of which can be trained.

:class:`ParticleQuantities` holds initial positions and velocity, the material
(``E`` and ``nu``, or Lamé parameters ``mu`` and ``lam`` directly) and the mass
(``density``, or ``mass`` directly) and volume, each as a buffer ``raw_<name>``
that :meth:`~ParticleQuantities.make_parameter` turns into an ``nn.Parameter``.

The parametrisation enforces the physics bounds: a positive quantity (``E``,
``density``, ``mu``, ``mass``, ``volume``) is stored as its logarithm, so it
stays > 0 whatever an optimiser does; optional ``(lo, hi)`` bounds clamp on top
in the forward pass. Derived quantities (Lamé parameters, masses) are computed
from the stored ones on each call, so gradients reach what is stored.

The plastic parameters (docs/physics.md) are stored only where a particle's
model reads them: ``yield_stress`` (von Mises, log: > 0), ``friction_angle``
(sand, degrees, stored as the logit of ``phi / 90``: always in ``(0, 90)``),
``theta_c`` (snow, logit: in ``(0, 1)``), ``theta_s`` and ``xi`` (snow, the value,
clamped at 0), and snow's initial plastic volume ratio ``Jp`` (log: > 0).

The Kelvin-Voigt ``viscosity`` (docs/physics.md) is stored only where given:
the value, clamped at 0 in the forward pass, so that it may be 0 and still be
learnt (the clamp passes the gradient at 0).
"""
from __future__ import annotations

import math
from typing import Dict, Optional, Sequence, Tuple, Union

import torch
from torch import nn

from ..materials.table import PARAMS, PLASTIC_PARAMS
from ..physics import lame_parameters, particle_step_kwargs

__all__ = ["ParticleQuantities", "QUANTITIES", "INTERVALS", "PLASTIC_QUANTITIES", "Bounds", "check_bounds",
           "check_positions"]

TensorLike = Union[torch.Tensor, float, Sequence[float]]
Bounds = Optional[Tuple[Optional[float], Optional[float]]]

#: How each stored quantity is parametrised. "log": the raw tensor is log(value), so
#: the value is > 0 by construction; "identity": raw is the value.
QUANTITIES = {
    "positions": "identity",
    "velocity": "identity",
    "E": "log",
    "nu": "identity",
    "density": "log",
    "mu": "log",
    "lam": "identity",
    "mass": "log",
    "volume": "log",
    # The material parameters as their records say (torchmpm/materials/table.py).
    **{name: PARAMS[name][1].parametrization for name in PLASTIC_PARAMS},
    "Jp": "log",
    "viscosity": "identity",
}

#: The open interval ``(lo, hi)`` of each "interval" quantity: raw = logit((value - lo) / (hi - lo)).
INTERVALS = {name: p.interval for name, (_, p) in PARAMS.items() if p.parametrization == "interval"}

#: The plastic parameters a :class:`ParticleQuantities` may store (docs/physics.md).
# What particle_kwargs derives its arguments from (volume last).
_PARTICLE_KWARGS_READS = ("E", "nu", "mu", "lam", "density", "mass", "volume")

PLASTIC_QUANTITIES = PLASTIC_PARAMS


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


def check_positions(positions: TensorLike) -> torch.Tensor:
    """``positions`` as a tensor ``[N, dim]`` (``N >= 1``, dim 2 or 3), or a ValueError."""
    if not isinstance(positions, torch.Tensor):
        positions = torch.as_tensor(positions)
    if positions.dim() != 2 or positions.shape[1] not in (2, 3):
        raise ValueError(f"positions must have shape [N, dim] with dim 2 or 3, got {list(positions.shape)}")
    if positions.shape[0] < 1:
        raise ValueError("the robot has no particles")
    return positions


def check_bounds(name: str, bounds: Bounds, positive: bool) -> Bounds:
    """``bounds`` as a pair of floats/None after checking it (``positive``: both ends > 0)."""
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


class ParticleQuantities(nn.Module):
    """Per-particle physical quantities as buffers/parameters ``raw_<name>``.

    Args:
        positions: ``[N, dim]`` initial positions.
        volume: ``[N]`` or a number, initial particle volume.
        E, nu: ``[N]`` or numbers; or
        mu, lam: ``[N]`` or numbers, the Lamé parameters directly (then ``E``/``nu`` are None).
        density: ``[N]`` or a number (mass = density * volume); or
        mass: ``[N]`` or a number directly (then ``density`` is None).
        velocity: initial velocity ``[N, dim]`` or ``[dim]``; default zero.
        E_bounds, nu_bounds, density_bounds: optional ``(lo, hi)`` clamps (``lo``/``hi``
            may be None). ``nu_bounds`` defaults to ``(-0.999, 0.499)`` so that
            ``lam`` stays finite.
        plastic: ``name -> [N]`` values of the plastic parameters to store (some of
            ``PLASTIC_QUANTITIES``), already valid.
        readers: ``name -> [N]`` bool, the particles whose model reads each of them
            (what a shared parameter averages over).
        Jp: ``[N]`` snow's initial plastic volume ratio (> 0), or None.
        viscosity: ``[N]`` or a number, the Kelvin-Voigt viscosity ``eta_p >= 0`` (Pa s), or None.
        dtype, device: of the stored tensors (default: torch's default dtype).
    """

    def __init__(self, positions: torch.Tensor, *, volume: TensorLike,
                 E: Optional[TensorLike] = None, nu: Optional[TensorLike] = None,
                 mu: Optional[TensorLike] = None, lam: Optional[TensorLike] = None,
                 density: Optional[TensorLike] = None, mass: Optional[TensorLike] = None,
                 velocity: Optional[TensorLike] = None, E_bounds: Bounds = None,
                 nu_bounds: Bounds = (-0.999, 0.499), density_bounds: Bounds = None,
                 plastic: Optional[Dict[str, torch.Tensor]] = None, readers: Optional[Dict[str, torch.Tensor]] = None,
                 Jp: Optional[TensorLike] = None, viscosity: Optional[TensorLike] = None,
                 dtype: Optional[torch.dtype] = None, device: Optional[Union[str, torch.device]] = None) -> None:
        super().__init__()
        dtype = dtype or torch.get_default_dtype()
        positions = check_positions(positions)
        N, dim = positions.shape
        self.dim = dim
        self.n_particles = N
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

        self._bounds: Dict[str, Bounds] = {
            "E": check_bounds("E", E_bounds, True),
            "nu": check_bounds("nu", nu_bounds, False),
            "density": check_bounds("density", density_bounds, True),
            "lam": (0.0, None),
            "theta_s": (0.0, None),
            "xi": (0.0, None),
            "viscosity": (0.0, None),
        }
        self._readers: Dict[str, torch.Tensor] = {k: v.to(device) for k, v in (readers or {}).items()}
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
        for name, value in (plastic or {}).items():
            if name not in PLASTIC_QUANTITIES:
                raise ValueError(f"unknown plastic parameter {name!r}; they are {PLASTIC_QUANTITIES}")
            values[name] = (value, vec)
        if Jp is not None:
            values["Jp"] = (Jp, vec)
        if viscosity is not None:
            values["viscosity"] = (viscosity, vec)
        for name, (value, shape) in values.items():
            t = _as_tensor(name, value, shape, dtype, device)
            self._check_value(name, t)
            self._shared[name] = False
            self.register_buffer("raw_" + name, self._to_raw(name, t))

    def _to_raw(self, name: str, value: torch.Tensor) -> torch.Tensor:
        kind = QUANTITIES[name]
        if kind == "interval":
            lo, hi = INTERVALS[name]
            return torch.logit((value - lo) / (hi - lo))
        return torch.log(value) if kind == "log" else value

    def _from_raw(self, name: str, raw: torch.Tensor) -> torch.Tensor:
        kind = QUANTITIES[name]
        if kind == "interval":
            lo, hi = INTERVALS[name]
            return lo + (hi - lo) * torch.sigmoid(raw)
        return torch.exp(raw) if kind == "log" else raw

    def _check_value(self, name: str, t: torch.Tensor) -> None:
        if QUANTITIES[name] == "log" and bool((t <= 0).any()):
            raise ValueError(f"{name} must be > 0 for every particle, got min {float(t.min()):.6g}")
        if QUANTITIES[name] == "interval":
            lo, hi = INTERVALS[name]
            if bool(((t <= lo) | (t >= hi)).any()):
                raise ValueError(f"{name} must lie in the open interval ({lo:g}, {hi:g}) for every particle, got "
                                 f"range [{float(t.min()):.6g}, {float(t.max()):.6g}]")
        b = self._bounds.get(name)
        if b is not None:
            lo, hi = b
            if (lo is not None and bool((t < lo).any())) or (hi is not None and bool((t > hi).any())):
                raise ValueError(f"{name} must lie in the bounds {b}, got range "
                                 f"[{float(t.min()):.6g}, {float(t.max()):.6g}]")

    def quantity(self, name: str) -> torch.Tensor:
        """Current value of a stored quantity, differentiable in its parameter.

        ``name`` is one of ``positions`` ``[N, dim]``, ``velocity`` ``[N, dim]``,
        ``E``, ``nu``, ``density``, ``mu``, ``lam``, ``mass``, ``volume``, the plastic
        parameters and ``Jp`` (``[N]``) -- those stored here (E/nu or mu/lam; density
        or mass; the plastic parameters some particle's model reads).
        """
        raw = self._raw(name)
        value = self._from_raw(name, raw)
        b = self._bounds.get(name)
        if b is not None and (b[0] is not None or b[1] is not None):
            value = torch.clamp(value, b[0], b[1])
        shape = (self.n_particles, self.dim) if name in ("positions", "velocity") else (self.n_particles,)
        return value.expand(shape) if tuple(value.shape) != shape else value

    def _raw(self, name: str) -> torch.Tensor:
        if name not in QUANTITIES:
            raise ValueError(f"unknown quantity {name!r}; choose from {sorted(QUANTITIES)}")
        raw = getattr(self, "raw_" + name, None)
        if raw is None:
            hint = {"E": "mu/lam were given directly", "nu": "mu/lam were given directly",
                    "mu": "E/nu were given", "lam": "E/nu were given",
                    "density": "masses were given directly", "mass": "a density was given",
                    "Jp": "no particle is snow",
                    "viscosity": "no viscosity was given"}.get(name, "no particle's model reads it")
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
        return self.particle_kwargs()["mass"]

    def lame(self) -> Tuple[torch.Tensor, torch.Tensor]:
        """``(mu [N], lam [N])``: from E and nu (:func:`torchmpm.physics.lame_parameters`), or as given."""
        if self.elastic_mode == "lame":
            return self.quantity("mu"), self.quantity("lam")
        return lame_parameters(self.quantity("E"), self.quantity("nu"))

    def particle_kwargs(self) -> Dict[str, torch.Tensor]:
        """``dict(mass, volume, mu, lam)``, each ``[N]``, differentiable in what is stored.

        :func:`torchmpm.physics.particle_step_kwargs` of the stored quantities.
        """
        stored = {name: self.quantity(name) for name in _PARTICLE_KWARGS_READS[:-1]
                  if getattr(self, "raw_" + name, None) is not None}
        return particle_step_kwargs(volume=self.quantity("volume"), **stored)

    def particle_kwargs_sources(self) -> Tuple[torch.Tensor, ...]:
        """The stored tensors (``raw_*`` buffers or parameters, each ``[N]`` or shared) :meth:`particle_kwargs` reads."""
        return tuple(t for t in (getattr(self, "raw_" + n, None) for n in _PARTICLE_KWARGS_READS) if t is not None)

    def plastic_kwargs(self) -> Dict[str, torch.Tensor]:
        """The stored plastic parameters, ``name -> [N]``, differentiable (empty for an elastic body)."""
        return {name: self.quantity(name) for name in PLASTIC_QUANTITIES
                if getattr(self, "raw_" + name, None) is not None}

    def viscosity_kwargs(self) -> Dict[str, torch.Tensor]:
        """``{"viscosity": [N]}``, differentiable, where a viscosity is stored; else empty."""
        return {} if getattr(self, "raw_viscosity", None) is None else {"viscosity": self.quantity("viscosity")}

    def make_parameter(self, name: str, *, shared: bool = False, bounds: Bounds = None) -> nn.Parameter:
        """Turn a stored quantity into a trainable ``nn.Parameter`` and return it.

        Args:
            name: ``"positions"``, ``"velocity"``, ``"E"``, ``"nu"``, ``"density"``,
                ``"mu"``, ``"lam"``, ``"mass"``, ``"volume"``, a plastic parameter
                (``"yield_stress"``, ``"friction_angle"``, ``"theta_c"``, ``"theta_s"``,
                ``"xi"``, where a particle's model reads it), ``"Jp"`` (snow's initial
                plastic volume ratio) or ``"viscosity"`` (where one was given; it may
                start at 0: the value is clamped at 0, whose gradient passes there).
            shared: one value for the whole body (a scalar; a ``[dim]`` vector for
                ``velocity``) initialised to the mean (of a plastic parameter: over the
                particles that read it), instead of one per particle -- what system
                identification of a homogeneous material wants. Positions cannot be shared.
            bounds: optional ``(lo, hi)`` clamp for the value (replaces the
                constructor's ``*_bounds``).
        Returns:
            The parameter, registered as ``raw_<name>``. For ``E``, ``density``,
            ``mu``, ``mass``, ``volume``, ``yield_stress``, ``Jp`` it holds the
            *logarithm* of the value, so the value stays positive under any update;
            for ``friction_angle`` and ``theta_c`` the logit of the value's place in
            its interval (:data:`INTERVALS`); the others hold the value.
        """
        raw = self._raw(name)
        if name == "positions" and shared:
            raise ValueError("positions cannot be shared; make them a per-particle parameter")
        if bounds is not None:
            self._bounds[name] = check_bounds(name, bounds, QUANTITIES[name] == "log")
            self._check_value(name, self.quantity(name).detach())
        data = raw.detach().clone()
        if shared:
            readers = self._readers.get(name)
            data = data[readers].mean(0) if readers is not None and data.dim() > 0 else data.mean(0)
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
            lo, hi = (None if v is None else float(self._to_raw(name, torch.tensor(float(v), dtype=torch.float64)))
                      for v in b)
            raw.clamp_(lo, hi)
