"""The kernels' collider layout and the packing of a step's colliders into it.

The compiled step receives all colliders of a call as one ``[Bp, K, PACKED_STRIDE]``
tensor (a row per collider: the fields of :data:`ROW_FIELDS`, then the shape's
fields, :attr:`Collider.fields`) plus one flat buffer of height / SDF samples. The
kernels' side of the layout is ``TORCHMPM_COLLIDER_ROW`` / ``_KINDS`` / ``_FIELDS``
in ``csrc/include/torchmpm/colliders.h``; :func:`check_kernel_layout` compares the
two when the extension loads.
"""
from __future__ import annotations

from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

import torch
import torch.nn.functional as Fn

from .base import Collider, check_colliders
from .shapes import SHAPES

#: The packed row, ``(field, size)`` in order: the kind id and friction (``inf``: sticky), the pose
#: ``t`` [3], ``Q`` [3x3 row-major], the velocity ``u`` [3], ``w`` [3] (2D: leading entries, ``w[0]``
#: the scalar), then the shape's fields (:attr:`Collider.fields`, zero-padded).
ROW_FIELDS: Tuple[Tuple[str, int], ...] = (("kind", 1), ("friction", 1), ("t", 3), ("Q", 9), ("u", 3), ("w", 3),
                                           ("shape", 12))


def _offsets(fields: Sequence[Tuple[str, int]]) -> Dict[str, Tuple[int, int]]:
    out, at = {}, 0
    for name, size in fields:
        out[name] = (at, size)
        at += size
    return out


_ROW = _offsets(ROW_FIELDS)
PACKED_STRIDE = sum(size for _, size in ROW_FIELDS)
FIELD_KIND, FIELD_FRICTION, FIELD_T, FIELD_Q, FIELD_U, FIELD_W, FIELD_SHAPE = (
    _ROW[f][0] for f in ("kind", "friction", "t", "Q", "u", "w", "shape"))
SHAPE_FIELDS = _ROW["shape"][1]
# float32 represents every integer below 2^24 exactly: the bound on sample offsets.
_FLOAT32_EXACT = 1 << 24


def kernel_kinds() -> Dict[str, Tuple[int, Tuple[Tuple[str, int], ...]]]:
    """``kind -> (kind id, shape fields)`` of the kernels, derived from :data:`SHAPES`.

    Raises:
        TypeError: two shapes of one kind disagree on its id or fields, two kinds share
        an id, or a shape's fields overflow the row's ``SHAPE_FIELDS``.
    """
    out: Dict[str, Tuple[int, Tuple[Tuple[str, int], ...]]] = {}
    for cls in SHAPES.values():
        entry = (cls.kind_id, tuple(cls.fields))
        if out.setdefault(cls.kind, entry) != entry:
            raise TypeError(f"shape {cls.__name__} has kind {cls.kind!r} with id/fields {entry}, but another shape "
                            f"of that kind has {out[cls.kind]}")
        if sum(size for _, size in cls.fields) > SHAPE_FIELDS:
            raise TypeError(f"shape {cls.__name__}'s fields {cls.fields} need more than {SHAPE_FIELDS} numbers")
    ids = [kid for kid, _ in out.values()]
    if len(set(ids)) != len(ids):
        raise TypeError(f"collider kinds share an id: {({k: v[0] for k, v in out.items()})}")
    return dict(sorted(out.items(), key=lambda kv: kv[1][0]))


#: Kernel kind name -> id.
KIND_IDS: Dict[str, int] = {kind: kid for kind, (kid, _) in kernel_kinds().items()}


def layout_lines() -> List[str]:
    """The layout as the kernels' ``torch.ops.torchmpm.collider_layout()`` states it: ``row FIELD OFFSET
    SIZE`` per row field, ``kind NAME ID`` per kind, ``field KIND FIELD OFFSET SIZE`` per shape field."""
    lines = [f"row {name} {off} {size}" for name, (off, size) in _ROW.items()]
    kinds = kernel_kinds()
    lines += [f"kind {kind} {kid}" for kind, (kid, _) in kinds.items()]
    for kind, (_, fields) in kinds.items():
        lines += [f"field {kind} {name} {off} {size}" for name, (off, size) in _offsets(fields).items()]
    return lines


def check_kernel_layout(kernel_lines: Sequence[str]) -> None:
    """Raise ValueError naming every entry where the kernels' layout differs from the shape classes'."""
    ours, theirs = layout_lines(), list(kernel_lines)
    if ours == theirs:
        return
    missing = [line for line in ours if line not in theirs]
    extra = [line for line in theirs if line not in ours]
    raise ValueError("the kernels' collider layout (csrc/include/torchmpm/colliders.h) differs from the shape "
                     f"classes' (torchmpm/colliders/): Python has {missing or 'nothing more'}, the kernels have "
                     f"{extra or 'nothing more'}" + ("" if missing or extra else " (the same entries, reordered)"))


def shape_row(c: Collider, data_offset: int) -> List[float]:
    """The ``SHAPE_FIELDS`` numbers of a collider's shape fields, each zero-padded to its size."""
    values = c.field_values(data_offset)
    if set(values) != {name for name, _ in c.fields}:
        raise TypeError(f"{type(c).__name__}.field_values gives {sorted(values)}, but its fields are "
                        f"{[name for name, _ in c.fields]}")
    out: List[float] = []
    for name, size in c.fields:
        v = [float(x) for x in values[name]]
        if len(v) > size:
            raise ValueError(f"{type(c).__name__}.{name} has {len(v)} numbers; its packed field holds {size}")
        out += v + [0.0] * (size - len(v))
    return out + [0.0] * (SHAPE_FIELDS - len(out))


def _pad_to(t: torch.Tensor, n: int) -> torch.Tensor:
    return Fn.pad(t, (0, n - t.shape[-1]))


def packed_rows(head: torch.Tensor, tail: torch.Tensor, t: torch.Tensor, Q: torch.Tensor, u: torch.Tensor,
                w: torch.Tensor) -> torch.Tensor:
    """``[Bc, K, PACKED_STRIDE]`` rows of ``K`` colliders at batched poses, in one concatenation.

    Args:
        head: ``[K, 2]`` kind ids and frictions; tail: ``[K, SHAPE_FIELDS]`` the shapes' fields
            (:func:`shape_row`), both constants of the shapes.
        t, u: ``[Bc, K, dim]``; Q: ``[Bc, K, dim, dim]``; w: ``[Bc, K, 1]`` (2D) or ``[Bc, K, 3]``.
    Differentiable in the pose and velocity; the one home of the row's pose layout (a free body's
    rows are built here every step without a :class:`Collider` per body).
    """
    Bc, K, d = t.shape
    if d == 2:
        Q = Fn.pad(Q, (0, 1, 0, 1))
        t, u, w = _pad_to(t, _ROW["t"][1]), _pad_to(u, _ROW["u"][1]), _pad_to(w, _ROW["w"][1])
    return torch.cat((head.expand(Bc, K, 2), t, Q.reshape(Bc, K, 9), u, w, tail.expand(Bc, K, SHAPE_FIELDS)), -1)


def row_constants(c: Collider, data_offset: int, dtype, device) -> Tuple[torch.Tensor, torch.Tensor]:
    """``(head [2], tail [SHAPE_FIELDS])`` of a collider's row: its kind id and friction, and its shape fields.

    Made once per dtype/device/offset (with_pose copies share the cache: same shape), so that a step
    on a GPU does not copy them from the host every time.
    """
    cache = c.__dict__.setdefault("_packed_constants", {})
    key = (dtype, str(device), data_offset, c.friction)
    if key not in cache:
        cache[key] = (torch.tensor([float(c.kind_id), c.friction], dtype=dtype, device=device),
                      torch.tensor(shape_row(c, data_offset), dtype=dtype, device=device))
    return cache[key]


def _packed_row(c: Collider, data_offset: int, dtype, device) -> torch.Tensor:
    """``[Bc, PACKED_STRIDE]`` row of one collider, differentiable in its pose and velocity.

    A collider whose pose and velocity were all given as plain numbers (a static wall, a floor) has
    the same row at every step: it is made once per dtype, device and data offset.
    """
    static = all(getattr(c, f) is not None and f in c._flexible for f in ("t", "Q", "u", "w"))
    if static:
        cache = c.__dict__.setdefault("_packed_row_cache", {})  # emptied by every new pose (Collider._set_pose)
        key = (dtype, str(device), data_offset, c.friction)
        if key not in cache:
            cache[key] = _make_packed_row(c, data_offset, dtype, device)
        return cache[key]
    return _make_packed_row(c, data_offset, dtype, device)


def _make_packed_row(c: Collider, data_offset: int, dtype, device) -> torch.Tensor:
    d = c.dim
    t, Q, u, w = c.pose_tensors(dtype, device)
    Bc = t.shape[0]
    head, tail = row_constants(c, data_offset, dtype, device)
    return packed_rows(head.view(1, 2), tail.view(1, -1), t.view(Bc, 1, d), Q.view(Bc, 1, d, d), u.view(Bc, 1, d),
                       w.reshape(Bc, 1, -1))[:, 0]


class PackedColliders(NamedTuple):
    """A step's colliders already packed (:func:`pack_colliders`'s two results), accepted wherever the
    compiled step takes ``colliders``: a caller that builds the rows itself every step
    (:func:`torchmpm.bodies.coupled_step`) skips a :class:`Collider` per row.

    Attributes:
        params: ``[Bp, K, PACKED_STRIDE]`` in the particles' dtype and device.
        data: ``[M]`` the height / SDF samples the rows point into, or None.
    """

    params: torch.Tensor
    data: Optional[torch.Tensor] = None


def pack_colliders(colliders, x: torch.Tensor) -> Tuple[Optional[torch.Tensor], Optional[torch.Tensor]]:
    """The colliders of a step as the op's ``(collider_params, collider_data)``.

    Returns:
        ``collider_params`` ``[Bp, K, PACKED_STRIDE]`` in x's dtype and device (Bp = 1 when
        no pose is batched, else x's batch size), differentiable in every pose and
        velocity; ``collider_data`` ``[M]``, the height / SDF samples of all sampled
        colliders (None when there are none). ``(None, None)`` without colliders.
    """
    if isinstance(colliders, PackedColliders):
        return _check_packed(colliders, x)
    cs = check_colliders(colliders, x)
    if not cs:
        return None, None
    B = x.shape[0]
    Bp = B if any(c.batch not in (None, 1) for c in cs) else 1
    rows, data, offset = [], [], 0
    for c in cs:
        s = c.samples()
        rows.append(_packed_row(c, offset, x.dtype, x.device).expand(Bp, PACKED_STRIDE))
        if s is not None:
            data.append(s)
            offset += s.numel()
    if x.dtype == torch.float32 and offset >= _FLOAT32_EXACT:
        raise ValueError(f"the colliders hold {offset} height/SDF samples; float32 steps support fewer than "
                         f"{_FLOAT32_EXACT} (use float64 or coarser samples)")
    params = torch.stack(rows, 1).contiguous()
    cdata = torch.cat(data).to(dtype=x.dtype, device=x.device) if data else None
    return params, cdata


def _check_packed(packed: PackedColliders, x: torch.Tensor) -> Tuple[torch.Tensor, Optional[torch.Tensor]]:
    # The checks pack_colliders makes of Collider values, on the packed rows (shapes only: no host sync).
    p = packed.params
    B = x.shape[0]
    if not isinstance(p, torch.Tensor) or p.dim() != 3 or p.shape[-1] != PACKED_STRIDE or p.shape[0] not in (1, B):
        raise ValueError(f"PackedColliders.params must have shape [1 or {B}, K, {PACKED_STRIDE}], got "
                         f"{list(p.shape) if isinstance(p, torch.Tensor) else type(p).__name__}")
    if p.dtype != x.dtype or p.device != x.device:
        raise TypeError(f"PackedColliders.params is {p.dtype} on {p.device}; x is {x.dtype} on {x.device}")
    data = packed.data
    if data is not None and (data.dtype != x.dtype or data.device != x.device):
        raise TypeError(f"PackedColliders.data is {data.dtype} on {data.device}; x is {x.dtype} on {x.device}")
    return p.contiguous(), data
