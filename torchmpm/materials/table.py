"""The material table: one record per model, from which every list in the library derives.

A model is a small frozen class (:class:`NeoHookean`, :class:`Sand`, ...): its
class attributes are the model's facts (kernel id, kind, colour, whether its
stress needs ``det F > 0``), its fields are the model's own parameters, each
described by a :class:`Param` (meaning, valid values, default, how it is made
learnable). An instance is a material value: ``Sand(friction_angle=30)``.

The kernels' copy of the table is the X-macro ``TORCHMPM_MATERIALS`` in
``csrc/include/torchmpm/materials.h``; loading the extension checks names, ids,
kinds and parameter counts against this one (``torchmpm.ops.extension.load``), and the
order of the op's packed plastic parameters against :data:`PLASTIC_PARAMS`.
docs/physics.md "Material models" and "Plasticity" give the formulas.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable, ClassVar, Dict, Optional, Tuple, Type, Union

import torch

__all__ = ["Param", "Material", "NeoHookean", "FixedCorotated", "Linear", "Fluid", "Snow", "Sand", "VonMises",
           "MODELS", "MATERIALS", "MATERIAL_IDS", "PLASTIC", "ELASTIC", "HENCKY", "MATERIAL_PATH", "NEEDS_POSITIVE_DET",
           "PLASTIC_PARAMS", "PARAMS", "PARAM_DEFAULTS", "VISCOSITY", "material_id", "model_of"]

#: A parameter's value: a number, or per particle (``[N]`` / ``[B, N]`` tensor or array).
ParamValue = Union[float, int, torch.Tensor]


@dataclass(frozen=True)
class Param:
    """One parameter of a model.

    Attributes:
        name: the keyword (``"friction_angle"``); filled in from the field name.
        meaning: what it is, for messages (``"sand's friction angle phi in degrees"``).
        expected: the valid values in words (``"in (0, 90) degrees"``).
        valid: ``tensor -> bool tensor``, elementwise validity.
        default: the value when none is given, or None when it is required.
        parametrization: how :meth:`torchmpm.Simulator.make_parameter` makes it
            learnable: ``"log"`` (> 0), ``"interval"`` (inside :attr:`interval`) or
            ``"identity"``.
        interval: ``(lo, hi)`` for ``"interval"``.
        example: a typical valid value (for documentation and the table's tests).
    """

    meaning: str
    expected: str
    valid: Callable[[torch.Tensor], torch.Tensor]
    example: float
    default: Optional[float] = None
    parametrization: str = "identity"
    interval: Optional[Tuple[float, float]] = None
    name: str = ""


def _param(**kw) -> dataclasses.Field:
    # A model field: None until given; its Param rides in the field's metadata.
    return dataclasses.field(default=None, metadata={"param": Param(**kw)})


def _nonnegative(t: torch.Tensor) -> torch.Tensor:
    return (t >= 0) & torch.isfinite(t)


#: The Kelvin-Voigt viscosity every model may carry (docs/physics.md "Viscous damping").
VISCOSITY = Param(meaning="the Kelvin-Voigt viscosity eta in Pa s", expected="finite and >= 0", valid=_nonnegative,
                  example=0.02, name="viscosity")


@dataclass(frozen=True)
class Material:
    """A material model and the values of its own parameters (None: not given here).

    Every model also takes ``viscosity=`` (keyword only): a Kelvin-Voigt viscosity
    ``eta >= 0`` (Pa s), a number or per-particle values, which
    :func:`torchmpm.mpm_step` and :class:`torchmpm.Simulator` read.

    Subclasses are the table's records. Class attributes:
        name: the model's name (``"sand"``); id: the kernels' id;
        kind: ``"elastic"`` (stress only) or ``"plastic"`` (a return map after G2P);
        color: RGB in [0, 1] of passive particles of this model in frames;
        needs_positive_det: whether ``det F <= 0`` is an inverted particle for it
            (the finite check's rule);
        lanes: whether the CPU kernels have its stress on SIMD lanes (else it runs the
            per-particle material path);
        stress: the stress family (``"neo_hookean"``, ``"fixed_corotated"``,
            ``"linear"``, ``"volumetric"``, ``"snow"``, ``"hencky"``).
    """

    viscosity: Optional[Union[float, int, torch.Tensor]] = dataclasses.field(default=None, kw_only=True,
                                                                          metadata={"common": VISCOSITY})

    name: ClassVar[str]
    id: ClassVar[int]
    kind: ClassVar[str]
    color: ClassVar[Tuple[float, float, float]]
    needs_positive_det: ClassVar[bool]
    lanes: ClassVar[bool]
    stress: ClassVar[str]

    @classmethod
    def params(cls) -> Tuple[Param, ...]:
        """The model's parameters, in field order."""
        return tuple(dataclasses.replace(f.metadata["param"], name=f.name) for f in dataclasses.fields(cls)
                     if "param" in f.metadata)

    def given(self) -> Dict[str, ParamValue]:
        """``name -> value`` of the parameters this value sets (None ones left out)."""
        return {p.name: getattr(self, p.name) for p in self.params() if getattr(self, p.name) is not None}

    def __post_init__(self) -> None:
        for p in self.params() + (VISCOSITY,):
            value = getattr(self, p.name)
            if value is None or isinstance(value, torch.Tensor) or (hasattr(value, "__len__") and
                                                                    not isinstance(value, (str, bytes))):
                continue  # per-particle values are checked where they meet the particles
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError(f"{type(self).__name__}: {p.name} must be a number or per-particle values, got "
                                f"{type(value).__name__}")
            if not bool(p.valid(torch.tensor(float(value), dtype=torch.float64))):
                raise ValueError(f"{type(self).__name__}: {p.name} ({p.meaning}) must be {p.expected}, got {value!r}")

    def __repr__(self) -> str:
        given = dict(self.given(), **({} if self.viscosity is None else {"viscosity": self.viscosity}))
        args = ", ".join(f"{k}={v!r}" for k, v in given.items())
        return f"{type(self).__name__}({args})"


def _positive_finite(t: torch.Tensor) -> torch.Tensor:
    return (t > 0) & torch.isfinite(t)


def _nonnegative_finite(t: torch.Tensor) -> torch.Tensor:
    return (t >= 0) & torch.isfinite(t)


@dataclass(frozen=True, repr=False)
class NeoHookean(Material):
    """Neo-Hookean elasticity (the default): ``P = mu (F - F^-T) + lam ln(J) F^-T``."""

    name: ClassVar[str] = "neo_hookean"
    lanes: ClassVar[bool] = True
    id: ClassVar[int] = 0
    kind: ClassVar[str] = "elastic"
    color: ClassVar[Tuple[float, float, float]] = (0.35, 0.35, 0.38)
    needs_positive_det: ClassVar[bool] = True
    stress: ClassVar[str] = "neo_hookean"


@dataclass(frozen=True, repr=False)
class FixedCorotated(Material):
    """Fixed corotated elasticity: ``P = 2 mu (F - R) + lam (J - 1) J F^-T``."""

    name: ClassVar[str] = "fixed_corotated"
    lanes: ClassVar[bool] = True
    id: ClassVar[int] = 1
    kind: ClassVar[str] = "elastic"
    color: ClassVar[Tuple[float, float, float]] = (0.45, 0.40, 0.50)
    needs_positive_det: ClassVar[bool] = False
    stress: ClassVar[str] = "fixed_corotated"


@dataclass(frozen=True, repr=False)
class Linear(Material):
    """Linear (small-strain) elasticity: ``P = mu (F + F^T - 2 I) + lam tr(F - I) I``."""

    name: ClassVar[str] = "linear"
    lanes: ClassVar[bool] = True
    id: ClassVar[int] = 2
    kind: ClassVar[str] = "elastic"
    color: ClassVar[Tuple[float, float, float]] = (0.40, 0.46, 0.40)
    needs_positive_det: ClassVar[bool] = False
    stress: ClassVar[str] = "linear"


@dataclass(frozen=True, repr=False)
class Fluid(Material):
    """Weakly compressible fluid: ``F' = J*^(1/dim) I``; ``lam`` is the bulk stiffness, ``mu`` is ignored."""

    name: ClassVar[str] = "fluid"
    lanes: ClassVar[bool] = False
    id: ClassVar[int] = 3
    kind: ClassVar[str] = "plastic"
    color: ClassVar[Tuple[float, float, float]] = (0.22, 0.52, 0.92)
    needs_positive_det: ClassVar[bool] = True
    stress: ClassVar[str] = "volumetric"


@dataclass(frozen=True, repr=False)
class Snow(Material):
    """Snow (Stomakhin et al. 2013): singular values clamped to ``[1 - theta_c, 1 + theta_s]``, hardening ``xi``.

    Carries the plastic volume ratio ``Jp`` from step to step (1 at rest).
    """

    name: ClassVar[str] = "snow"
    lanes: ClassVar[bool] = False
    id: ClassVar[int] = 4
    kind: ClassVar[str] = "plastic"
    color: ClassVar[Tuple[float, float, float]] = (0.68, 0.80, 0.93)
    # Snow's inversion shows as Jp <= 0, which the finite check tests instead.
    needs_positive_det: ClassVar[bool] = False
    stress: ClassVar[str] = "snow"

    theta_c: Optional[ParamValue] = _param(meaning="snow's critical compression theta_c", expected="in [0, 1)",
                                           valid=lambda t: (t >= 0) & (t < 1), example=2.5e-2, default=2.5e-2,
                                           parametrization="interval", interval=(0.0, 1.0))
    theta_s: Optional[ParamValue] = _param(meaning="snow's critical stretch theta_s", expected="finite and >= 0",
                                           valid=_nonnegative_finite, example=7.5e-3, default=7.5e-3)
    xi: Optional[ParamValue] = _param(meaning="snow's hardening coefficient xi", expected="finite and >= 0",
                                      valid=_nonnegative_finite, example=10.0, default=10.0)


@dataclass(frozen=True, repr=False)
class Sand(Material):
    """Drucker-Prager sand (Klar et al. 2016): friction angle in degrees; no cohesion, stress-free in tension."""

    name: ClassVar[str] = "sand"
    lanes: ClassVar[bool] = False
    id: ClassVar[int] = 5
    kind: ClassVar[str] = "plastic"
    color: ClassVar[Tuple[float, float, float]] = (0.85, 0.70, 0.42)
    needs_positive_det: ClassVar[bool] = True
    stress: ClassVar[str] = "hencky"

    friction_angle: Optional[ParamValue] = _param(meaning="sand's friction angle phi in degrees",
                                                  expected="in (0, 90) degrees", valid=lambda t: (t > 0) & (t < 90), example=30.0,
                                                  parametrization="interval", interval=(0.0, 90.0))


@dataclass(frozen=True, repr=False)
class VonMises(Material):
    """Von Mises plasticity (plasticine, clay): yield stress ``tau_Y`` bounds ``2 mu |dev ln s|``."""

    name: ClassVar[str] = "von_mises"
    lanes: ClassVar[bool] = False
    id: ClassVar[int] = 6
    kind: ClassVar[str] = "plastic"
    color: ClassVar[Tuple[float, float, float]] = (0.78, 0.42, 0.32)
    needs_positive_det: ClassVar[bool] = True
    stress: ClassVar[str] = "hencky"

    yield_stress: Optional[ParamValue] = _param(meaning="von Mises' yield stress tau_Y", expected="finite and > 0",
                                                valid=_positive_finite, example=50.0, parametrization="log")


#: The records, in id order.
MODELS: Tuple[Type[Material], ...] = (NeoHookean, FixedCorotated, Linear, Fluid, Snow, Sand, VonMises)
if tuple(m.id for m in MODELS) != tuple(range(len(MODELS))):
    raise AssertionError(f"material ids must be 0..{len(MODELS) - 1} in MODELS order")

#: Material names in id order: ``MATERIALS[id]``.
MATERIALS: Tuple[str, ...] = tuple(m.name for m in MODELS)
#: ``name -> id``.
MATERIAL_IDS: Dict[str, int] = {m.name: m.id for m in MODELS}
#: Models whose G2P output F* is replaced by a return map Z(F*).
PLASTIC: Tuple[str, ...] = tuple(m.name for m in MODELS if m.kind == "plastic")
#: The purely elastic models (no return map, no parameters of their own).
ELASTIC: Tuple[str, ...] = tuple(m.name for m in MODELS if m.kind == "elastic")
#: Models whose stress is St. Venant-Kirchhoff in Hencky strain.
HENCKY: Tuple[str, ...] = tuple(m.name for m in MODELS if m.stress == "hencky")
#: Models that run the per-particle material path of the kernels (a return map, or no SIMD lanes):
#: their forward also returns G2P's trial F* for the backward.
MATERIAL_PATH: Tuple[str, ...] = tuple(m.name for m in MODELS if m.kind == "plastic" or not m.lanes)
#: Models for which ``det F <= 0`` is an inverted particle.
NEEDS_POSITIVE_DET: Tuple[str, ...] = tuple(m.name for m in MODELS if m.needs_positive_det)

#: ``parameter name -> (model, Param)`` over every model's parameters.
PARAMS: Dict[str, Tuple[Type[Material], Param]] = {p.name: (m, p) for m in MODELS for p in m.params()}
#: The order of the op's packed ``[B, N, 5]`` plastic parameters (the kernels' ``PlasticParams``;
#: checked at load against the kernels' own list, and here against the records).
PLASTIC_PARAMS: Tuple[str, ...] = ("yield_stress", "friction_angle", "theta_c", "theta_s", "xi")
if sorted(PLASTIC_PARAMS) != sorted(PARAMS):
    raise AssertionError(f"PLASTIC_PARAMS {PLASTIC_PARAMS} must list every model parameter {tuple(PARAMS)}")
#: ``name -> default`` of the parameters that have one.
PARAM_DEFAULTS: Dict[str, float] = {n: p.default for n, (_, p) in PARAMS.items() if p.default is not None}

for _m in MODELS:
    if not (len(_m.color) == 3 and all(0.0 <= c <= 1.0 and math.isfinite(c) for c in _m.color)):
        raise AssertionError(f"{_m.__name__}.color must be RGB in [0, 1], got {_m.color}")


def material_id(material: str) -> int:
    """The kernels' id of the model named ``material``; ValueError naming the valid names otherwise."""
    if material not in MATERIAL_IDS:
        raise ValueError(f"material must be one of {MATERIALS}, got {material!r}")
    return MATERIAL_IDS[material]


def model_of(name: str) -> Type[Material]:
    """The record (class) of the model named ``name``."""
    return MODELS[material_id(name)]
