"""The step's multi-field arguments (``field``, ``field_friction``, ``field_contact_distance``),
checked once for both backends (docs/physics.md, "Multi-field contact").

:func:`check_fields` and :func:`check_contact_distance` are the reference's checks
(:mod:`torchmpm.reference.multi_field` uses them); :func:`normalize_fields` adds what the
kernels take: ``field`` as ``[B, N]`` int32, the pair coefficients as a contiguous ``[K, K]``
matrix (a 0-dim tensor expanded, so its gradient sums over the pairs) and the gap distance,
or None where one field makes the single-field step. Its checks read values back (the field
indices' range, the coefficients' signs and symmetry): they are cached per tensor version, as
the plastic parameters' are (:mod:`torchmpm.materials.step_args`), so a rollout over the same
fields pays for them once.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional, Tuple, Union

import torch

from ..materials.step_args import _checked, _key, _remember
from .validate import _shape

#: The most fields the kernels take (``kMaxFields`` in csrc/include/torchmpm/multi_field.h).
MAX_FIELDS = 16


def check_fields(field: torch.Tensor, field_friction: Union[torch.Tensor, float, None],
                 x: torch.Tensor) -> Tuple[torch.Tensor, int, torch.Tensor]:
    """Validate the step's ``field`` and ``field_friction``.

    Args:
        field: ``[N]`` or ``[B, N]`` integer field index per particle, each in ``[0, K)``.
        field_friction: a number ``>= 0`` (``inf`` allowed: sticky) for every pair, a 0-dim
            tensor (differentiable), a ``[K, K]`` symmetric tensor of pair coefficients of x's
            dtype and device (entries ``>= 0``, ``inf`` allowed; the diagonal is unused), or
            None (frictionless, 0).
        x: ``[B, N, dim]`` positions (fix ``B``, ``N``, dtype and device).
    Returns:
        ``(field [B, N] int64, K, friction [K, K])``; ``K`` is the matrix's size when a matrix is
        given, else ``max(field) + 1``.
    Raises:
        TypeError, ValueError: naming the argument, its shape and what is expected.
    """
    B, N, _ = x.shape
    if not isinstance(field, torch.Tensor):
        raise TypeError(f"field must be an integer tensor of shape [N] or [B, N], got {type(field).__name__}")
    if field.dtype.is_floating_point or field.dtype.is_complex or field.dtype == torch.bool:
        raise TypeError(f"field must be an integer tensor (int64 or int32) of field indices, got {field.dtype}")
    if field.device != x.device:
        raise ValueError(f"field is on {field.device} but x is on {x.device}; all tensors must share one device")
    if field.dim() == 1 and field.shape[0] == N:
        field = field.unsqueeze(0).expand(B, N)
    elif field.dim() == 2 and field.shape[1] == N and field.shape[0] in (1, B):
        field = field.expand(B, N)
    else:
        raise ValueError(f"field must have shape [{N}] or [{B}, {N}] (N particles, B batch), got {_shape(field)}")
    field = field.long()
    lo, hi = (int(t) for t in torch.aminmax(field)) if field.numel() else (0, 0)
    if lo < 0:
        raise ValueError(f"field must hold field indices >= 0, got {lo}")
    if isinstance(field_friction, torch.Tensor) and field_friction.dim() == 2:
        K = field_friction.shape[0]
        if tuple(field_friction.shape) != (K, K):
            raise ValueError(f"field_friction must be a number or a [K, K] tensor, got {_shape(field_friction)}")
        if hi >= K:
            raise ValueError(f"field holds index {hi} but field_friction is [{K}, {K}]: indices must be < {K}")
    else:
        K = hi + 1
    if field_friction is None:
        field_friction = 0.0
    if isinstance(field_friction, bool) or not isinstance(field_friction, (int, float, torch.Tensor)):
        raise TypeError(f"field_friction must be a number, a 0-dim or [K, K] tensor or None, "
                        f"got {type(field_friction).__name__}")
    if isinstance(field_friction, torch.Tensor):
        if field_friction.dtype != x.dtype:
            raise TypeError(f"field_friction has dtype {field_friction.dtype} but x has {x.dtype}; "
                            "all tensors must share one dtype")
        if field_friction.device != x.device:
            raise ValueError(f"field_friction is on {field_friction.device} but x is on {x.device}; "
                             "all tensors must share one device")
        if field_friction.dim() == 0:
            mat = field_friction.expand(K, K)
        elif field_friction.dim() == 2:
            mat = field_friction
        else:
            raise ValueError("field_friction must be a number or a 0-dim or [K, K] tensor, "
                             f"got {_shape(field_friction)}")
    else:
        mat = torch.full((K, K), float(field_friction), dtype=x.dtype, device=x.device)
    with torch.no_grad():
        m = mat.detach()
        if bool(torch.isnan(m).any()) or bool((m < 0).any()):
            raise ValueError("field_friction must hold coefficients >= 0 (inf allowed: sticky), got "
                             f"{m.min().item() if not bool(torch.isnan(m).any()) else float('nan')}")
        if not bool((m == m.T).all()):
            raise ValueError("field_friction must be a symmetric [K, K] matrix (entry [k, l] is the pair's "
                             "coefficient)")
    return field, K, mat


def check_contact_distance(distance: Optional[float], dx: float) -> Optional[float]:
    """Validate ``field_contact_distance``: None gives the default ``dx``; ``inf`` gives None (no gap criterion).

    Raises:
        TypeError, ValueError: not a number, NaN or negative.
    """
    if distance is None:
        return float(dx)
    if isinstance(distance, bool) or not isinstance(distance, (int, float)):
        raise TypeError("field_contact_distance must be a number (a length >= 0) or None, "
                        f"got {type(distance).__name__}")
    distance = float(distance)
    if not distance >= 0:
        raise ValueError(f"field_contact_distance must be a length >= 0 (inf: no gap criterion), got {distance}")
    return None if distance == float("inf") else distance


@dataclass(frozen=True)
class KernelFields:
    """A step's fields as the kernels take them (the op's ``field``, ``field_friction``, ``field_contact_distance``).

    Attributes:
        field: ``[B, N]`` int32, contiguous.
        friction: ``[K, K]`` of x's dtype, contiguous (differentiable where the argument was).
        distance: the gap criterion's ``h``, or None for none.
        count: ``K >= 2``.
    """

    field: torch.Tensor
    friction: torch.Tensor
    distance: Optional[float]
    count: int


def normalize_fields(field: Optional[torch.Tensor], field_friction: Union[torch.Tensor, float, None],
                     field_contact_distance: Optional[float], x: torch.Tensor,
                     dx: float) -> Optional[KernelFields]:
    """Validate a step's multi-field arguments for the kernels.

    Args:
        field, field_friction, field_contact_distance: as :func:`torchmpm.mpm_step`.
        x: ``[B, N, dim]`` positions; dx: the cell size (the default contact distance).
    Returns:
        The :class:`KernelFields`, or None without ``field`` or with one field (``K = 1``: the
        single-field step, bitwise).
    Raises:
        TypeError, ValueError: as :func:`check_fields` and :func:`check_contact_distance`; and
        for more than :data:`MAX_FIELDS` fields.
    """
    if field is None:
        if field_friction is not None or field_contact_distance is not None:
            raise ValueError("field_friction and field_contact_distance need field (a field index per particle)")
        return None
    key = _cache_key(field, field_friction, field_contact_distance, x, dx)
    if key is not None and key in _checked:
        fields = _checked[key][1]
        if fields is not None and isinstance(field_friction, torch.Tensor) and field_friction.requires_grad:
            # The checks hold; the matrix is made anew so that this step's graph reaches the argument.
            mat = field_friction.expand(fields.count, fields.count) if field_friction.dim() == 0 else field_friction
            fields = dataclasses.replace(fields, friction=mat.contiguous())
        return fields
    field_long, K, friction = check_fields(field, field_friction, x)
    distance = check_contact_distance(field_contact_distance, dx)
    fields = None
    if K > MAX_FIELDS:
        raise ValueError(f"field: {K} fields, but the kernels take at most {MAX_FIELDS} "
                         "(torchmpm.reference.mpm_step takes any number)")
    if K > 1:
        fields = KernelFields(field_long.to(torch.int32).contiguous(), friction.contiguous(), distance, K)
    if key is not None:
        _remember(key, (field, field_friction), fields)
    return fields


def _cache_key(field, field_friction, distance, x: torch.Tensor, dx: float) -> Optional[tuple]:
    """What a checked call of :func:`normalize_fields` depends on, or None when it is not a tensor call."""
    def number(a) -> bool:
        return isinstance(a, (int, float)) and not isinstance(a, bool)

    if not isinstance(field, torch.Tensor) or not (distance is None or number(distance)):
        return None
    if isinstance(field_friction, torch.Tensor):
        friction = _key(field_friction)
    elif field_friction is None or number(field_friction):
        friction = ("number", field_friction)
    else:
        return None
    return ("fields",) + _key(field) + friction + (distance, float(dx), tuple(x.shape), x.dtype, str(x.device))
