"""A material per particle for bodies and scenes: model ids and the plastic parameters they read.

:class:`torchmpm.robot.Robot` and :class:`torchmpm.Simulator` both describe a
scene that may mix models (docs/physics.md, "Material per particle"): a
robot on a sand bed, in a water tank. This module turns what a user writes
(one material value or name for all particles, or a name or id per particle)
into the ``[N]`` int64 ids of :data:`torchmpm.materials.MATERIALS`, and checks
the plastic parameters where a particle's model reads them. The rules on the
values (which model reads which parameter, what is valid, the defaults) are the
records' (:mod:`torchmpm.materials.table`), the same the step checks, so a body
that passes here passes the step.

Conventions of a body's per-particle parameters (``[N]`` float64):

- ``yield_stress`` (von Mises) and ``friction_angle`` (sand): NaN where not
  given; every particle of the model that reads one must have a valid value.
- ``theta_c``, ``theta_s``, ``xi`` (snow): default to their records' values.
- ``Jp`` (snow's initial plastic volume ratio): default 1, finite and > 0.

Particles whose model does not read a parameter may hold anything; the step
arguments built from a body (:func:`fill_unread`) give them the readers' mean,
a valid value that no model reads, so that a per-particle parameter stays a
finite tensor the optimiser can own.
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from .table import MATERIAL_IDS, MATERIALS, PARAM_DEFAULTS, PARAMS, PLASTIC_PARAMS, ParamValue
from .values import as_material, is_one_material, merge_params, split_viscosity  # noqa: F401 (re-exported)

__all__ = ["PLASTIC_PARAMS", "SNOW_DEFAULTS", "MaterialSpec", "material_ids", "material_spec", "present_models",
           "reader", "read_by", "check_plastic", "check_Jp", "fill_unread", "plastic_defaults", "material_fields", "MaterialField"]

#: What :func:`torchmpm.mpm_step`'s ``material=`` takes: one name for all, or ``[N]`` ids.
MaterialSpec = Union[str, torch.Tensor]
#: The defaults of snow's parameters (the parameters that have a default).
SNOW_DEFAULTS = dict(PARAM_DEFAULTS)

_TABLE = ", ".join(f"{i} {n}" for i, n in enumerate(MATERIALS))


def material_ids(material: Union[str, int, Sequence, np.ndarray, torch.Tensor], n: int) -> torch.Tensor:
    """The model id of each of ``n`` particles.

    Args:
        material: one name or id for all particles, or ``[n]`` names or integer ids
            (a list, a numpy array or a tensor), ids as in :data:`torchmpm.materials.MATERIALS`.
        n: number of particles.
    Returns:
        ``[n]`` int64 ids (CPU).
    Raises:
        ValueError: an unknown name or id (naming the first and the table), a wrong length.
        TypeError: floats, bools or other types.
    """
    if isinstance(material, np.integer):
        material = int(material)
    if is_one_material(material):
        material = [as_material(material).id] * n
    if isinstance(material, torch.Tensor):
        material = material.detach().cpu().numpy()
    if isinstance(material, (list, tuple)) and any(isinstance(m, str) for m in material) \
            and not all(isinstance(m, str) for m in material):
        material = np.asarray(material, dtype=object)  # names and ids mixed: one by one
    arr = np.asarray(material)
    if arr.shape != (n,):
        raise ValueError(f"material must be one name or id, or one per particle (shape [{n}]), got shape "
                         f"[{', '.join(str(s) for s in arr.shape)}]")
    if arr.dtype.kind in "US":
        unknown = sorted({str(m) for m in arr.tolist() if str(m) not in MATERIAL_IDS})
        if unknown:
            raise ValueError(f"material must be one of {MATERIALS} (or their ids 0-{len(MATERIALS) - 1}), got "
                             f"unknown name(s) {', '.join(repr(u) for u in unknown)}")
        return torch.tensor([MATERIAL_IDS[str(m)] for m in arr.tolist()], dtype=torch.long)
    if arr.dtype.kind == "O":
        return torch.tensor([int(material_ids(m, 1)[0]) for m in arr.tolist()], dtype=torch.long)
    if arr.dtype.kind not in "iu":
        raise TypeError(f"material must be names or integer ids, got dtype {arr.dtype}")
    bad = (arr < 0) | (arr >= len(MATERIALS))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"unknown material id {int(arr[i])} at particle {i} ({int(bad.sum())} particle(s)); "
                         f"ids are {_TABLE}")
    return torch.from_numpy(arr.astype(np.int64))


def present_models(ids: torch.Tensor) -> Tuple[str, ...]:
    """Names of the models that occur in ``ids`` (``[N]``), in id order."""
    counts = torch.bincount(ids.reshape(-1).cpu(), minlength=len(MATERIALS))
    return tuple(MATERIALS[i] for i in torch.nonzero(counts).flatten().tolist())


def material_spec(ids: torch.Tensor) -> MaterialSpec:
    """``material=`` for the step: the name when every particle has the same model (the fast path), else ``ids``."""
    models = present_models(ids)
    return models[0] if len(models) == 1 else ids


def reader(name: str) -> str:
    """The model that reads plastic parameter ``name`` (one of :data:`PLASTIC_PARAMS`)."""
    if name not in PARAMS:
        raise ValueError(f"unknown plastic parameter {name!r}; they are {PLASTIC_PARAMS}")
    return PARAMS[name][0].name


def read_by(ids: torch.Tensor) -> Tuple[str, ...]:
    """The plastic parameters some particle's model reads, in :data:`PLASTIC_PARAMS` order."""
    models = present_models(ids)
    return tuple(p for p in PLASTIC_PARAMS if reader(p) in models)


def check_plastic(name: str, values: torch.Tensor, ids: torch.Tensor) -> None:
    """Raise ValueError unless every particle whose model reads ``name`` has a valid value.

    Args:
        name: one of :data:`PLASTIC_PARAMS`.
        values: ``[N]`` float values (NaN = not given).
        ids: ``[N]`` model ids.
    """
    model_cls, param = PARAMS[name]
    model, rule, expected = model_cls.name, param.valid, param.expected
    readers = ids == MATERIAL_IDS[model]
    bad = readers & ~rule(values)
    if bool(bad.any()):
        i = int(torch.nonzero(bad)[0, 0])
        v = float(values[i])
        what = f"is required ({expected})" if v != v else f"must be {expected}"
        raise ValueError(f"{name} {what} for {model} particles; got {name}[{i}] = {v!r} "
                         f"({int(bad.sum())} of {int(readers.sum())} {model} particle(s))")


def check_Jp(values: torch.Tensor, ids: torch.Tensor) -> None:
    """Raise ValueError unless snow particles' initial plastic volume ratio ``Jp`` (``[N]``) is finite and > 0."""
    bad = (ids == MATERIAL_IDS["snow"]) & ~(torch.isfinite(values) & (values > 0))
    if bool(bad.any()):
        i = int(torch.nonzero(bad)[0, 0])
        raise ValueError(f"Jp must be finite and > 0 for snow particles, got Jp[{i}] = {float(values[i])!r}")


def fill_unread(name: str, values: torch.Tensor, ids: torch.Tensor) -> Optional[torch.Tensor]:
    """``values`` (``[N]``) with particles whose model does not read ``name`` set to the readers' mean.

    Returns None when no particle reads ``name`` (the step needs no such argument).
    Call :func:`check_plastic` first: the readers' values are then valid, and so is their mean.
    """
    readers = ids.to(values.device) == MATERIAL_IDS[reader(name)]
    if not bool(readers.any()):
        return None
    if bool(readers.all()):
        return values.clone()
    mean = values[readers].mean()
    return torch.where(readers, values, mean)


def plastic_defaults(n: int) -> Dict[str, torch.Tensor]:
    """Each plastic parameter for ``n`` particles when none is given: NaN, or snow's defaults; ``[n]`` float64."""
    return {p: torch.full((n,), float(PARAM_DEFAULTS.get(p, float("nan"))), dtype=torch.float64)
            for p in PLASTIC_PARAMS}


def material_fields(material, n: int, explicit: Dict[str, Optional[ParamValue]]
                    ) -> Tuple[torch.Tensor, Dict[str, Optional[ParamValue]]]:
    """A body's material ids and plastic parameters from what a builder was given.

    Args:
        material: one model for all particles as a value (``Sand(friction_angle=30)``), a
            class, a name (``"sand"`` or ``"sand:friction_angle=30"``) or an id; or ``[n]``
            names or ids (then the parameters come from ``explicit`` only).
        n: number of particles.
        explicit: the builder's keyword parameters (``name -> value or None``), each a
            name of :data:`PLASTIC_PARAMS`.
    Returns:
        ``([n] int64 ids, explicit with the material value's parameters filled in)``.
    Raises:
        ValueError: a parameter given both by the value and as a keyword, unknown names.
    """
    if is_one_material(material):
        value = as_material(material)
        if value.viscosity is not None:
            raise ValueError(f"the material {value!r} carries a viscosity, which a body's material ids and "
                             f"plastic parameters do not hold: give it to the Simulator (material=... or "
                             f"viscosity=...) or to mpm_step instead")
        return material_ids(value.id, n), merge_params(value, explicit)
    return material_ids(material, n), dict(explicit)


class MaterialField:
    """The material of every particle of a body or scene: model ids, their parameters, snow's Jp.

    What :class:`torchmpm.Simulator` takes as ``material=`` for a scene that mixes
    models with per-particle parameters (a robot on a sand bed); a
    :class:`torchmpm.robot.Robot` gives its own as :attr:`Robot.material_field`.

    Attributes:
        ids: ``[N]`` int64 model ids.
        params: ``name -> [N]`` float64 for every name of :data:`PLASTIC_PARAMS` (NaN
            where not given; valid wherever the particle's model reads it).
        Jp: ``[N]`` float64 snow's initial plastic volume ratio (1 where not given).
    """

    def __init__(self, ids: torch.Tensor, params: Dict[str, torch.Tensor], Jp: torch.Tensor) -> None:
        n = ids.shape[0]
        if set(params) != set(PLASTIC_PARAMS):
            raise ValueError(f"MaterialField params must hold {PLASTIC_PARAMS}, got {tuple(params)}")
        for name, t in list(params.items()) + [("Jp", Jp)]:
            if tuple(t.shape) != (n,):
                raise ValueError(f"MaterialField {name} must have shape [{n}], got {list(t.shape)}")
        for name in PLASTIC_PARAMS:
            check_plastic(name, params[name], ids)
        check_Jp(Jp, ids)
        self.ids, self.params, self.Jp = ids, dict(params), Jp

    @classmethod
    def of(cls, material, n: int, Jp: Optional[ParamValue] = None, **explicit: Optional[ParamValue]
           ) -> "MaterialField":
        """The field of ``n`` particles from one material value / name / id, or ``[n]`` names or ids.

        ``explicit``: parameters as keywords (numbers or ``[n]``), ``Jp``: a number or ``[n]``.
        Raises ValueError as :func:`material_fields` and :func:`check_plastic`.
        """
        ids, given = material_fields(material, n, {p: explicit.pop(p, None) for p in PLASTIC_PARAMS})
        if explicit:
            raise TypeError(f"unknown material parameter(s) {', '.join(sorted(explicit))}; they are "
                            f"{PLASTIC_PARAMS}")
        params = plastic_defaults(n)
        for name, value in given.items():
            if value is not None:
                params[name] = _float64_values(name, value, n)
        jp = torch.ones(n, dtype=torch.float64) if Jp is None else _float64_values("Jp", Jp, n)
        return cls(ids, params, jp)

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def __repr__(self) -> str:
        return f"MaterialField({len(self)} particles, models {present_models(self.ids)})"


def _float64_values(name: str, value: ParamValue, n: int) -> torch.Tensor:
    t = torch.as_tensor(value.detach() if isinstance(value, torch.Tensor) else value, dtype=torch.float64).cpu()
    if t.dim() == 0:
        return t.expand(n).clone()
    if tuple(t.shape) != (n,):
        raise ValueError(f"{name} must be a number or have shape [{n}] (one value per particle), got {list(t.shape)}")
    return t.clone()
