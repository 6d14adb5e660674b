"""A quick look at a robot: an orthographic particle scatter coloured by group, as a PNG.

Plain numpy + imageio (no plotting library): 2D robots give one panel, 3D
robots three (front x-y, side z-y, top x-z), nearer particles drawn last and
shaded brighter.
"""
from __future__ import annotations

import os
from typing import Optional, Tuple, Union

import numpy as np

from .robot import Robot

# A colour-blind friendly qualitative palette (Okabe-Ito, then Tableau extras).
PALETTE = np.array([
    (230, 159, 0), (86, 180, 233), (0, 158, 115), (240, 228, 66), (0, 114, 178), (213, 94, 0),
    (204, 121, 167), (148, 103, 189), (140, 86, 75), (188, 189, 34), (23, 190, 207), (227, 119, 194),
], dtype=np.float64)
PASSIVE = np.array((150, 150, 150), dtype=np.float64)
FIXED = np.array((60, 60, 60), dtype=np.float64)


def particle_colors(robot: Robot) -> np.ndarray:
    """``[N, 3]`` float RGB: palette colour per group (cycled), grey passive, dark grey fixed."""
    g = robot.group.numpy()
    col = np.where(g[:, None] >= 0, PALETTE[np.maximum(g, 0) % len(PALETTE)], PASSIVE)
    col[robot.fixed.numpy()] = FIXED
    return col


def _panel(pos: np.ndarray, col: np.ndarray, axes: Tuple[int, int], depth_axis: Optional[int], size: int,
           spacing: float) -> np.ndarray:
    img = np.full((size, size, 3), 255.0)
    a, b = axes
    lo = pos.min(0)
    ext = max(float(np.ptp(pos[:, a])), float(np.ptp(pos[:, b])), 1e-12)
    margin = max(4, size // 32)
    scale = (size - 2 * margin) / ext
    u = margin + (pos[:, a] - lo[a]) * scale
    v = size - 1 - margin - (pos[:, b] - lo[b]) * scale
    colour = col
    order = np.arange(pos.shape[0])
    if depth_axis is not None:
        # Camera looks down -depth_axis for front/side views: larger coordinate = nearer.
        d = pos[:, depth_axis]
        t = (d - d.min()) / max(float(np.ptp(d)), 1e-12)
        colour = col * (0.55 + 0.45 * t[:, None])
        order = np.argsort(d, kind="stable")
    r = int(max(0, min(6, round(0.5 * spacing * scale - 0.5))))
    ui = np.clip(np.round(u[order]).astype(np.int64), 0, size - 1)
    vi = np.clip(np.round(v[order]).astype(np.int64), 0, size - 1)
    colour = colour[order]
    for du in range(-r, r + 1):
        for dv in range(-r, r + 1):
            # Later (nearer) particles overwrite earlier ones: fancy assignment keeps the last.
            img[np.clip(vi + dv, 0, size - 1), np.clip(ui + du, 0, size - 1)] = colour
    img[[0, -1], :] = 200
    img[:, [0, -1]] = 200
    return img


def preview_image(robot: Robot, size: int = 512) -> np.ndarray:
    """Render ``robot`` to an ``[size, size * panels, 3]`` uint8 image (panels: 1 in 2D, 3 in 3D)."""
    if not isinstance(size, int) or size < 16:
        raise ValueError(f"size must be an int >= 16 pixels, got {size!r}")
    pos = robot.positions.numpy()
    col = particle_colors(robot)
    spacing = float(robot.particle_volume.mean()) ** (1.0 / robot.dim)
    if robot.dim == 2:
        panels = [_panel(pos, col, (0, 1), None, size, spacing)]
    else:
        panels = [_panel(pos, col, (0, 1), 2, size, spacing),   # front: x right, y up
                  _panel(pos, col, (2, 1), 0, size, spacing),   # side: z right, y up
                  _panel(pos, col, (0, 2), 1, size, spacing)]   # top: x right, z up
    return np.concatenate(panels, 1).round().astype(np.uint8)


def save_preview(robot: Robot, path: Union[str, os.PathLike], size: int = 512) -> str:
    """Write :func:`preview_image` to ``path`` (PNG); returns the path."""
    import imageio.v3 as iio
    path = os.fspath(path)
    iio.imwrite(path, preview_image(robot, size))
    return path
