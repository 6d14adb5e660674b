"""What a user writes for a material, turned into a material value of the table.

Everywhere a material is accepted, one model for all particles may be given as
a value (``Sand(friction_angle=30)``), a class (``Sand``), a name (``"sand"``),
a name with parameters (``"sand:friction_angle=30"``, the command line's form)
or an id. :func:`as_material` makes each of them the value.
"""
from __future__ import annotations

import dataclasses
from typing import Dict, Mapping, Optional, Type, Union

from .table import MATERIALS, MODELS, PARAMS, Material, ParamValue

__all__ = ["MaterialLike", "as_material", "is_one_material", "parse_material", "merge_params", "split_viscosity"]

#: One model for all particles, in any of the accepted forms.
MaterialLike = Union[Material, Type[Material], str, int]


def parse_material(text: str) -> Material:
    """``"name"`` or ``"name:param=value,param=value"`` as a material value.

    Example: ``parse_material("sand:friction_angle=30")`` is ``Sand(friction_angle=30.0)``.

    Raises:
        ValueError: an unknown model or parameter (naming the valid ones), a value that is
            not a number, or one outside the parameter's range.
    """
    name, _, rest = text.partition(":")
    name = name.strip()
    if name not in MATERIALS:
        raise ValueError(f"material must be one of {MATERIALS} (optionally 'name:param=value,...'), got {text!r}")
    model = MODELS[MATERIALS.index(name)]
    known = [p.name for p in model.params()] + ["viscosity"]
    values: Dict[str, float] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, raw = item.partition("=")
        key = key.strip()
        if not eq or key not in known:
            raise ValueError(f"material {text!r}: {item!r} is not 'param=value' with a parameter of {name} "
                             f"({', '.join(known) if known else 'it has none'})")
        try:
            values[key] = float(raw)
        except ValueError:
            raise ValueError(f"material {text!r}: {key} must be a number, got {raw.strip()!r}") from None
    return model(**values)


def as_material(material: MaterialLike) -> Material:
    """The material value of ``material`` (a value, a model class, a name, ``"name:p=v"`` or an id).

    Raises:
        ValueError: an unknown name or id. TypeError: anything else.
    """
    if isinstance(material, Material):
        return material
    if isinstance(material, type) and issubclass(material, Material) and material is not Material:
        return material()
    if isinstance(material, str):
        return parse_material(material)
    if isinstance(material, int) and not isinstance(material, bool):
        if not 0 <= material < len(MODELS):
            raise ValueError(f"material id must be in 0..{len(MODELS) - 1} ({', '.join(MATERIALS)}), got {material}")
        return MODELS[material]()
    raise TypeError(f"material must be a material value (e.g. torchmpm.materials.Sand(friction_angle=30)), a model "
                    f"name of {MATERIALS} or an id, got {type(material).__name__}")


def is_one_material(material: object) -> bool:
    """Whether ``material`` names one model for all particles (not per-particle ids or names)."""
    return (isinstance(material, (Material, str)) or (isinstance(material, int) and not isinstance(material, bool))
            or (isinstance(material, type) and issubclass(material, Material)))


def merge_params(material: Material, explicit: Mapping[str, Optional[ParamValue]]) -> Dict[str, Optional[ParamValue]]:
    """``explicit`` keyword parameters with the value's own parameters filled in.

    A parameter given both ways is an error, whatever the values (so no silent precedence).
    Parameters of other models are left as given (the caller decides whether they are read).
    """
    out = dict(explicit)
    for name, value in material.given().items():
        if out.get(name) is not None:
            raise ValueError(f"{name} is given twice: by the material {material!r} and as the keyword "
                             f"{name}=; give it once")
        out[name] = value
    for name in out:
        if name not in PARAMS:
            raise ValueError(f"unknown material parameter {name!r}; they are {tuple(PARAMS)}")
    return out


def split_viscosity(material, viscosity):
    """``(material without its viscosity, viscosity)``: a material value's own ``viscosity`` taken out as the
    keyword's, so that what reads the material (ids, plastic parameters) never sees it.

    Giving it both in the value and as ``viscosity=`` is an error, whatever the values.
    """
    if not isinstance(material, Material) or material.viscosity is None:
        return material, viscosity
    if viscosity is not None:
        raise ValueError(f"viscosity is given twice: by the material {material!r} and as the keyword viscosity=; "
                         f"give it once")
    return dataclasses.replace(material, viscosity=None), material.viscosity
