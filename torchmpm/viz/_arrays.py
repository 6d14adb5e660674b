"""The array coercions every drawing function shares: inputs to numpy, point sets, image sizes, the floor.

Torch tensors are accepted everywhere and copied to the CPU, so frames can be
drawn on a headless machine without a GPU or a display.
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple, Union

import numpy as np

ArrayLike = Union[np.ndarray, "torch.Tensor", Sequence]  # noqa: F821


def to_numpy(a: ArrayLike, dtype=np.float64) -> np.ndarray:
    """``a`` (a tensor, array or nested sequence) as a numpy array of ``dtype``, on the CPU."""
    if hasattr(a, "detach"):
        a = a.detach().cpu().numpy()
    return np.asarray(a, dtype=dtype)


def particle_points(x: ArrayLike, dim: int, batch_index: int) -> np.ndarray:
    """``[N, dim]`` positions from ``x`` ``[N, dim]`` or ``[B, N, dim]`` (element ``batch_index``)."""
    p = to_numpy(x)
    if p.ndim == 3:
        if not 0 <= batch_index < p.shape[0]:
            raise IndexError(f"batch_index {batch_index} out of range for a batch of {p.shape[0]}")
        p = p[batch_index]
    if p.ndim != 2 or p.shape[1] != dim:
        raise ValueError(f"x must have shape [N, {dim}] or [B, N, {dim}], got {list(np.shape(p))}")
    return p


def image_size(resolution: Union[int, Tuple[int, int]]) -> Tuple[int, int]:
    """``(H, W)`` from ``resolution``: ``H`` (a square image) or ``(H, W)``, both positive."""
    if isinstance(resolution, int):
        resolution = (resolution, resolution)
    H, W = (int(r) for r in resolution)
    if H < 1 or W < 1:
        raise ValueError(f"resolution must be positive (H, W), got {resolution!r}")
    return H, W


def floor_height(floor: Union[float, str, None], p: np.ndarray, axis: int, radius: float) -> Optional[float]:
    """The floor height to draw: a number, None, or ``"auto"`` (just under the lowest of ``p`` ``[N, dim]``)."""
    if isinstance(floor, str):
        if floor != "auto":
            raise ValueError(f"floor must be a height, None or 'auto', got {floor!r}")
        fin = p[np.isfinite(p).all(1)]
        return float(fin[:, axis].min()) - radius if fin.shape[0] else None
    return None if floor is None else float(floor)


def to_image(img: np.ndarray) -> np.ndarray:
    """``uint8 [H, W, 3]`` from float RGB ``[H, W, 3]`` in ``[0, 1]`` (clipped, rounded)."""
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
