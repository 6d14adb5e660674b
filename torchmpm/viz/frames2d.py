"""2D frames: particles as discs over the colliders' areas and an optional floor line.

Images are ``uint8 [H, W, 3]`` arrays with row 0 at the top (``y`` points up in the world).
"""
from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple, Union

import numpy as np

from ._arrays import ArrayLike, floor_height, image_size, particle_points, to_image
from .colliders import BODY_COLOR, COLLIDER_COLOR, body_colliders, inside_mask_2d
from .colors import particle_colors, unit_rgb

__all__ = ["render_frame_2d"]


def _disk_offsets(radius: float) -> np.ndarray:
    r = max(float(radius), 0.5)
    k = int(math.ceil(r))
    oy, ox = np.mgrid[-k:k + 1, -k:k + 1]
    keep = ox * ox + oy * oy <= r * r + 1e-9
    return np.stack((oy[keep], ox[keep]), 1)


def render_frame_2d(x: ArrayLike, *, groups: Optional[ArrayLike] = None, colors: Optional[ArrayLike] = None,
                    activation: Optional[ArrayLike] = None, resolution: Union[int, Tuple[int, int]] = 256,
                    domain: Tuple[Tuple[float, float], Tuple[float, float]] = ((0.0, 1.0), (0.0, 1.0)),
                    radius: Optional[float] = None, background: Sequence[float] = (1.0, 1.0, 1.0),
                    floor: Union[float, str, None] = None, batch_index: int = 0,
                    colliders=None, materials: Optional[ArrayLike] = None, bodies=None) -> np.ndarray:
    """Draw 2D particles as discs (over the colliders' and free bodies' areas, if given).

    Args:
        x: ``[N, 2]`` positions, or ``[B, N, 2]`` (batch element ``batch_index`` drawn).
        groups, colors, activation, materials: colouring, see :func:`particle_colors`.
        resolution: ``H`` (square) or ``(H, W)`` in pixels.
        domain: ``((x_lo, x_hi), (y_lo, y_hi))`` world rectangle mapped onto the image;
            ``y`` points up (row 0 is ``y_hi``).
        radius: disc radius in pixels (default: about 1/200 of the image, at least 1).
        background: RGB in ``[0, 1]`` (or ``0..255``).
        floor: optional world ``y`` of a floor line to draw: the simulator's floor
            is at ``bound * dx``; ``"auto"`` draws it under the lowest particle.
        colliders: optional :mod:`torchmpm.colliders` (a Collider or a list) of this
            frame, drawn as filled areas (terrain included).
        bodies: optional free rigid bodies of this frame, ``(RigidBodies, BodyState)``
            (``(sim.bodies, state.bodies)``), drawn as filled areas in ``BODY_COLOR``.
    Returns:
        ``uint8 [H, W, 3]`` image.
    """
    p = particle_points(x, 2, batch_index)
    H, W = image_size(resolution)
    (x0, x1), (y0, y1) = domain
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"domain must be ((x_lo, x_hi), (y_lo, y_hi)) with lo < hi, got {domain!r}")
    img = np.empty((H, W, 3))
    img[:] = unit_rgb(background)
    r = radius if radius is not None else max(1.0, min(H, W) / 200.0)
    floor = floor_height(floor, p, 1, r * (y1 - y0) / H)
    if floor is not None:
        row = int(round((y1 - floor) / (y1 - y0) * H))
        if 0 <= row < H:
            img[row:, :] = img[row:, :] * 0.85
            img[row:row + max(1, H // 200)] = 0.2
    if colliders is not None:
        img[inside_mask_2d(colliders, H, W, domain, batch_index)] = COLLIDER_COLOR
    if bodies is not None:
        img[inside_mask_2d(body_colliders(bodies), H, W, domain, batch_index)] = BODY_COLOR
    n = p.shape[0]
    col = particle_colors(n, groups, colors, activation, batch_index, materials)
    fin = np.isfinite(p).all(1)
    p, col = p[fin], col[fin]
    cx = (p[:, 0] - x0) / (x1 - x0) * W
    cy = (y1 - p[:, 1]) / (y1 - y0) * H
    ci, cj = np.floor(cy).astype(np.int64), np.floor(cx).astype(np.int64)
    for oy, ox in _disk_offsets(r):
        i, j = ci + oy, cj + ox
        ok = (i >= 0) & (i < H) & (j >= 0) & (j < W)
        img[i[ok], j[ok]] = col[ok]
    return to_image(img)
