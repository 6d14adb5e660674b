"""The material arguments of a step: which model each particle follows, the
plastic parameters and the snow state, checked once for both backends.

docs/physics.md "Material per particle"; a material id is a position in
:data:`torchmpm.materials.MATERIALS`, and every rule on a parameter is its
record's (:mod:`torchmpm.materials.table`). Value checks on tensors are cached per
tensor version, so a rollout over fixed parameters pays for them (and, on CUDA,
their device synchronisation) once.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional, Tuple, Union

import torch

from .table import MATERIALS, NEEDS_POSITIVE_DET, PARAMS, PLASTIC, PLASTIC_PARAMS, Material
from .values import as_material, is_one_material, merge_params


# Value checks already passed, keyed by tensor identity and version. An entry
# holds its tensors, so their memory (and data_ptr) cannot be reused by another
# tensor while the entry exists.
_checked: Dict[tuple, tuple] = {}
_CACHE_SIZE = 64


@dataclass(frozen=True)
class MaterialArgs:
    """The material of every particle and the inputs its model needs.

    ``uniform``: the id when all particles share one model, else None and
    ``ids`` is ``[B, N]`` int32. ``present``: the names of the models in the
    scene. Plastic parameters (PLASTIC_PARAMS) and ``Jp`` are ``[B, N]`` or None
    when no particle reads them.
    """

    uniform: Optional[int]
    ids: Optional[torch.Tensor]
    present: Tuple[str, ...]
    yield_stress: Optional[torch.Tensor]
    friction_angle: Optional[torch.Tensor]
    theta_c: Optional[torch.Tensor]
    theta_s: Optional[torch.Tensor]
    xi: Optional[torch.Tensor]
    Jp: Optional[torch.Tensor]

    @property
    def name(self) -> Optional[str]:
        """The model name when one model for all particles, else None."""
        return None if self.uniform is None else MATERIALS[self.uniform]

    def plastic(self, like: torch.Tensor) -> Optional[torch.Tensor]:
        """The op's ``[B, N, 5]`` plastic parameters (zeros where unread), or None when nothing reads them."""
        params = [getattr(self, k) for k in PLASTIC_PARAMS]
        if all(p is None for p in params) and self.ids is None:
            return None
        B, N = like.shape[:2]
        if not any(p is not None and p.requires_grad for p in params):
            # Made once while the parameters stay the same tensors, unmodified: the stack is a PyTorch
            # copy past its parallel grain at 64k particles, whose idle OpenMP threads then spin beside
            # the step's own (a sand step at 2 threads took 26 ms instead of 16).
            key = ("plastic", B, N, like.dtype, str(like.device)) + tuple(
                None if p is None else _key(p) for p in params)
            if key not in _checked:
                _remember(key, tuple(p for p in params if p is not None), self._stack(params, B, N, like))
            return _checked[key][1]
        return self._stack(params, B, N, like)

    @staticmethod
    def _stack(params, B: int, N: int, like: torch.Tensor) -> torch.Tensor:
        if B > 1 and all(p is None or (p.stride(0) == 0 and not p.requires_grad) for p in params):
            # Shared by the batch (numbers, [N] parameters): one row stacked, expanded; the op makes
            # it dense itself. The [B, N, 5] stack would be PyTorch copies past their parallel
            # grain, whose idle OpenMP threads then spin beside the step's (csrc/step_host.h).
            zero = torch.zeros((1, N), dtype=like.dtype, device=like.device)
            rows = [zero if p is None else p[:1] for p in params]
            return torch.stack(rows, -1).expand(B, N, len(params))
        zero = torch.zeros((B, N), dtype=like.dtype, device=like.device)
        return torch.stack([zero if p is None else p for p in params], -1)


def _key(t: torch.Tensor) -> tuple:
    return (t.data_ptr(), tuple(t.shape), tuple(t.stride()), t._version, t.dtype, str(t.device))


def _remember(key: tuple, tensors: tuple, result) -> None:
    if len(_checked) >= _CACHE_SIZE:
        _checked.clear()
    _checked[key] = (tensors, result)


def _present_ids(ids: torch.Tensor) -> Tuple[int, ...]:
    key = ("ids",) + _key(ids)
    if key not in _checked:
        with torch.no_grad():
            bad = (ids < 0) | (ids >= len(MATERIALS))
            if bool(bad.any()):
                N = ids.shape[-1]
                flat = int(torch.nonzero(bad.reshape(-1))[0, 0])
                raise ValueError(f"material has {int(bad.sum())} unknown material id(s) (first: "
                                 f"{int(ids.reshape(-1)[flat])} at particle {flat % N}"
                                 + (f" of batch {flat // N}" if ids.dim() == 2 else "")
                                 + f"); ids are 0..{len(MATERIALS) - 1}: "
                                 + ", ".join(f"{i} {n}" for i, n in enumerate(MATERIALS)))
            counts = torch.bincount(ids.reshape(-1).long(), minlength=len(MATERIALS))
        _remember(key, (ids,), tuple(int(i) for i in torch.nonzero(counts).flatten()))
    return _checked[key][1]


def _material_ids(material, x: torch.Tensor):
    """``(uniform id or None, [B, N] int32 ids or None, present ids)``."""
    B, N, _ = x.shape
    if isinstance(material, str):
        if material not in MATERIALS:
            raise ValueError(f"material must be one of {MATERIALS} or a tensor of ids, got {material!r}")
        i = MATERIALS.index(material)
        return i, None, (i,)
    if isinstance(material, bool) or not isinstance(material, (int, torch.Tensor)):
        raise TypeError(f"material must be a name, an int id or an integer tensor of ids [N] or [B, N], "
                        f"got {type(material).__name__}")
    if isinstance(material, int):
        if not 0 <= material < len(MATERIALS):
            raise ValueError(f"material id must be in 0..{len(MATERIALS) - 1} ({', '.join(MATERIALS)}), "
                             f"got {material}")
        return material, None, (material,)
    if material.dtype.is_floating_point or material.dtype.is_complex or material.dtype == torch.bool:
        raise TypeError(f"material ids must be an integer tensor, got dtype {material.dtype}")
    if material.device != x.device:
        raise ValueError(f"material is on {material.device} but x is on {x.device}")
    if tuple(material.shape) not in ((N,), (B, N), (1, N)):
        raise ValueError(f"material ids must have shape [{N}] or [{B}, {N}], got "
                         f"[{', '.join(str(s) for s in material.shape)}]")
    present = _present_ids(material)
    if len(present) <= 1:
        return (present[0] if present else 0), None, present or (0,)
    # int32 at [1, N] (or [B, N] where given so), once per ids tensor, expanded: no [B, N] PyTorch
    # copy per step (its idle OpenMP threads spin beside the step's; the op makes ids dense itself),
    # and one tensor for the value checks' cache to recognise.
    key = ("ids32",) + _key(material)
    if key not in _checked:
        _remember(key, (material,), material.reshape(-1, N).to(torch.int32))
    return None, _checked[key][1].expand(B, N), present


def _check_values(name: str, t: torch.Tensor, model: str, ids: Optional[torch.Tensor]) -> None:
    _, param = PARAMS[name]
    rule, bound = param.valid, param.expected
    key = (name,) + _key(t) + (() if ids is None else _key(ids))
    if key in _checked:
        return
    with torch.no_grad():
        bad = ~rule(t.detach())
        if ids is not None:
            bad &= ids == MATERIALS.index(model)
        if bool(bad.any()):
            raise_first_bad(t, bad, f"{name} must be {bound} for {model} particles")
    _remember(key, (t, ids), None)


def raise_first_bad(t: torch.Tensor, bad: torch.Tensor, what: str) -> None:
    """Raise ValueError ``what``, with how many particles and the first (value, particle, batch).

    Args:
        t: ``[B, N]`` values (stride 0 on the batch axis: one value per particle for all).
        bad: ``[B, N]`` bool, some True.
    """
    N = t.shape[-1]
    shared = t.stride(0) == 0  # one value per particle for the whole batch
    if shared:
        bad = bad.any(0, keepdim=True)
    flat = int(torch.nonzero(bad.reshape(-1))[0, 0])
    where = f"particle {flat % N}" + ("" if shared else f" of batch {flat // N}")
    raise ValueError(f"{what}; {int(bad.sum())} particle(s) are not (first: {float(t.reshape(-1)[flat])!r} "
                     f"at {where})")


def _number_param(name: str, value: float, model: str, param, per_particle, x: torch.Tensor) -> torch.Tensor:
    """The number ``value`` of parameter ``name`` as ``[B, N]`` (an expanded view), checked by its rule.

    Checked and broadcast once per (name, value, N, dtype, device), in the checks' cache; a bad value
    is refused at every call.
    """
    B, N, _ = x.shape
    key = ("number", name, value, N, x.dtype, str(x.device))
    if key not in _checked:
        if not bool(param.valid(torch.tensor(value))):
            raise ValueError(f"{name} must be {param.expected} for {model} particles, got {value!r}")
        _remember(key, (), per_particle(name, value, x[:1]))
    return _checked[key][1].expand(B, N)


def normalize_materials(material: Union[Material, type, str, int, torch.Tensor], x: torch.Tensor, per_particle, *,
                        yield_stress=None, friction_angle=None, theta_c=None, theta_s=None, xi=None,
                        Jp=None) -> MaterialArgs:
    """Validates the material arguments of a step; see :func:`torchmpm.mpm_step` for their meaning.

    ``material`` may be a material value (``Sand(friction_angle=30)``), whose own
    parameters count as given (a parameter given both ways is an error).
    ``per_particle(name, value, x)`` broadcasts a parameter to ``[B, N]``.
    """
    if isinstance(material, str) and material in _PLAIN and Jp is None:
        return _PLAIN[material]  # an elastic model by name: nothing else to check (the common, fast case)
    given = {"yield_stress": yield_stress, "friction_angle": friction_angle, "theta_c": theta_c,
             "theta_s": theta_s, "xi": xi}
    if isinstance(material, Material) and material.kind == "elastic" and Jp is None:
        return _PLAIN[material.name]
    if is_one_material(material):
        value = as_material(material)
        given = merge_params(value, given)
        material = value.id
    uniform, ids, present_ids = _material_ids(material, x)
    present = tuple(MATERIALS[i] for i in present_ids)
    params = {}
    for name in PLASTIC_PARAMS:
        value = given[name]
        model_cls, param = PARAMS[name]
        model = model_cls.name
        if model not in present:
            params[name] = None
            continue
        if value is None:
            if param.default is None:
                raise ValueError(f"{name} is required where material is {model!r}: {param.meaning}, "
                                 f"{param.expected}; a tensor [N] or [B, N] or a number (or give the material "
                                 f"as a value, e.g. {model_cls.__name__}({name}=...))")
            value = param.default
        if not isinstance(value, torch.Tensor) and isinstance(value, (int, float)):
            params[name] = _number_param(name, float(value), model, param, per_particle, x)
        else:
            params[name] = per_particle(name, value, x)
            _check_values(name, params[name], model, ids)
    if Jp is not None:
        Jp = per_particle("Jp", Jp, x)
    elif "snow" in present:
        raise ValueError("Jp is required where material is 'snow': the plastic volume ratio of each particle, "
                         "[N] or [B, N] (1 at rest), carried from step to step (mpm_step returns the new one)")
    return MaterialArgs(uniform, ids, present, Jp=Jp, **params)


# The arguments of the elastic models named for all particles, which read no plastic parameter.
_PLAIN = {name: MaterialArgs(i, None, (name,), None, None, None, None, None, None)
          for i, name in enumerate(MATERIALS) if name not in PLASTIC}


def needs_positive_det(args: MaterialArgs) -> Optional[torch.Tensor]:
    """``[B, N]`` bool (or a bool for all): where ``det F <= 0`` is an inverted particle, for the finite check.

    The models' ``needs_positive_det`` (:data:`torchmpm.materials.NEEDS_POSITIVE_DET`).
    """
    if args.ids is None:
        return args.name in NEEDS_POSITIVE_DET
    table = torch.tensor([m in NEEDS_POSITIVE_DET for m in MATERIALS], device=args.ids.device)
    return table[args.ids.long()]
