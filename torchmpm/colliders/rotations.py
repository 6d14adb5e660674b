"""Rotation matrices from the pose arguments of a collider: an angle (2D), a rotation vector or a
unit quaternion (3D). Differentiable; plain numbers are taken as float64."""
from __future__ import annotations

from typing import Sequence, Union

import torch

TensorLike = Union[torch.Tensor, Sequence[float], float]


def rotation_2d(angle: TensorLike) -> torch.Tensor:
    """The 2D rotation by ``angle`` (radians, counter-clockwise): ``[..., 2, 2]`` for an angle ``[...]``."""
    a = torch.as_tensor(angle, dtype=torch.float64) if not isinstance(angle, torch.Tensor) else angle
    c, s = torch.cos(a), torch.sin(a)
    return torch.stack((torch.stack((c, -s), -1), torch.stack((s, c), -1)), -2)


#: ``[3, 9]``: ``v @ _SKEW`` is the row-major cross-product matrix ``[v]x`` of ``v`` (each entry one of
#: ``0, +-v_k``: exactly the stacked entries, in one operation instead of a dozen).
_SKEW = torch.tensor([[0, 0, 0, 0, 0, -1, 0, 1, 0],
                      [0, 0, 1, 0, 0, 0, -1, 0, 0],
                      [0, -1, 0, 1, 0, 0, 0, 0, 0]], dtype=torch.float64)
_SKEW_CAST: dict = {}


def _constant(name: str, v: torch.Tensor) -> torch.Tensor:
    # _SKEW or the identity in v's dtype and device, made once (not a host-to-device copy per call).
    key = (name, v.dtype, str(v.device))
    E = _SKEW_CAST.get(key)
    if E is None:
        E = _SKEW_CAST[key] = (_SKEW if name == "skew" else torch.eye(3, dtype=torch.float64)).to(dtype=v.dtype,
                                                                                                 device=v.device)
    return E


def _skew(v: torch.Tensor) -> torch.Tensor:
    return (v.unsqueeze(-2) @ _constant("skew", v)).view(*v.shape[:-1], 3, 3)


def axis_angle_to_matrix(axis_angle: TensorLike) -> torch.Tensor:
    """Rodrigues' formula: ``[..., 3]`` rotation vectors (axis times angle) to ``[..., 3, 3]`` matrices.

    Differentiable everywhere, including the zero rotation.
    """
    v = torch.as_tensor(axis_angle, dtype=torch.float64) if not isinstance(axis_angle, torch.Tensor) else axis_angle
    if v.shape[-1:] != (3,):
        raise ValueError(f"axis_angle must have shape [..., 3], got {list(v.shape)}")
    return rodrigues(v)


def rodrigues(v: torch.Tensor) -> torch.Tensor:
    """``rot(v)`` ``[..., 3, 3]`` for angle-axis tensors ``v`` ``[..., 3]`` (unchecked): Rodrigues' formula
    with its series near zero, in few tensor operations (free bodies run it every step on tiny tensors, where
    each operation's fixed cost is what counts)."""
    th2 = (v * v).sum(-1, keepdim=True).unsqueeze(-1)  # [..., 1, 1]
    small = th2 < 1e-8
    th2s = torch.where(small, 1.0, th2)
    ths = torch.sqrt(th2s)
    # sin(th)/th and (1 - cos(th))/th^2, by their series near 0 (where the exact forms lose digits or give 0/0).
    s = torch.where(small, 1.0 - th2 / 6.0, torch.sin(ths) / ths)
    c = torch.where(small, 0.5 - th2 / 24.0, (1.0 - torch.cos(ths)) / th2s)
    K = _skew(v)
    return torch.addcmul(torch.addcmul(_constant("eye", v), s, K), c, K @ K)


def quaternion_to_matrix(quaternion: TensorLike) -> torch.Tensor:
    """Unit quaternions ``[..., 4]`` in ``(w, x, y, z)`` order (normalised here) to ``[..., 3, 3]`` matrices."""
    q = torch.as_tensor(quaternion, dtype=torch.float64) if not isinstance(quaternion, torch.Tensor) else quaternion
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternion must have shape [..., 4] (w, x, y, z), got {list(q.shape)}")
    norm = q.norm(dim=-1, keepdim=True)
    if bool((norm == 0).any()):
        raise ValueError("quaternion must be non-zero")
    w, x, y, z = (q / norm).unbind(-1)
    return torch.stack((
        torch.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), -1),
        torch.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), -1),
        torch.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), -1)), -2)
