"""A quick look at a robot: an orthographic particle scatter coloured by group, as a PNG.

Plain numpy + imageio (no plotting library): 2D robots give one panel, 3D
robots three (front x-y, side z-y, top x-z), nearer particles drawn last and
shaded brighter. Each panel is titled with its view and axes and marked with
the coordinates of the robot's bounding box; a legend under the panels names
the groups. Colours are the renderer's (:mod:`torchmpm.viz.colors`), so a group
looks the same here and in a video.
"""
from __future__ import annotations

import math
import os
from typing import List, Optional, Tuple, Union

import numpy as np

from ..materials import ELASTIC, MATERIALS
from ..viz.colors import FIXED_COLOR, GROUP_COLORS, PASSIVE_COLOR, material_color
from ..viz.colors import particle_colors as _group_colors
from ..viz.text import draw_text, text_size
from .robot import Robot

_AXIS = "xyz"
_FRAME = np.array((0.75, 0.75, 0.75))
_INK = (0.15, 0.15, 0.15)


def _by_material(robot: Robot) -> bool:
    # A purely elastic robot of one model keeps the plain passive grey; a scene of
    # sand, fluid, snow or clay (or several models) shows which particle is which.
    models = robot.materials
    return len(models) > 1 or models[0] not in ELASTIC


def particle_colors(robot: Robot) -> np.ndarray:
    """``[N, 3]`` float RGB in ``[0, 1]``: the renderer's group colours, passive and fixed greys.

    Passive particles take their material's colour (:data:`torchmpm.viz.colors.MATERIAL_COLORS`)
    when the robot has several models or a non-elastic one, as in the renderer's frames.
    """
    materials = robot.material_id if _by_material(robot) else None
    col = _group_colors(robot.n_particles, groups=robot.group, materials=materials)
    col[robot.fixed.numpy()] = FIXED_COLOR
    return col


def _text_scale(size: int) -> int:
    return 2 if size >= 256 else 1


def _panel(pos: np.ndarray, col: np.ndarray, axes: Tuple[int, int], depth_axis: Optional[int], size: int,
           spacing: float, title: str) -> np.ndarray:
    """One ``[size, size, 3]`` float view: title, framed scatter, bounding-box coordinates."""
    img = np.ones((size, size, 3))
    ts = _text_scale(size)
    th = text_size("0", ts)[0]
    a, b = axes
    lo, hi = pos.min(0), pos.max(0)
    labels = [(f"{lo[a]:.3g}", f"{hi[a]:.3g}"), (f"{lo[b]:.3g}", f"{hi[b]:.3g}")]
    left = max(text_size(t, ts)[1] for t in labels[1]) + 3 * ts + 4
    top, bottom, right = 2 * th + 8 * ts, size - (2 * th + 8 * ts), size - 4 * ts
    draw_text(img, title, 2 * ts, max((size - text_size(title, ts)[1]) // 2, 0), ts, _INK)
    # Same scale on both axes; the robot's box is centred in the plot area.
    ext = np.array([max(float(hi[a] - lo[a]), 1e-12), max(float(hi[b] - lo[b]), 1e-12)])

    def fit(pad: float) -> float:
        return min((right - left - 2 * pad) / ext[0], (bottom - top - 2 * pad) / ext[1])

    # Squares of side 2r + 1 >= the lattice spacing on screen, so a solid stays solid
    # (a thin plate too) instead of breaking into dots; the pad keeps them off the frame.
    r = int(max(0, min(12, math.ceil(0.5 * (spacing * fit(3 * ts + 2) - 1.0)))))
    scale = fit(3 * ts + 2 + r)
    if not math.isfinite(scale) or scale <= 0:
        raise ValueError(f"preview size {size} is too small for its labels")
    u0 = left + 0.5 * (right - left - ext[0] * scale)
    v0 = bottom - 0.5 * (bottom - top - ext[1] * scale)
    u = u0 + (pos[:, a] - lo[a]) * scale
    v = v0 - (pos[:, b] - lo[b]) * scale
    colour = col
    order = np.arange(pos.shape[0])
    if depth_axis is not None:
        # Camera looks down -depth_axis for front/side views: larger coordinate = nearer.
        d = pos[:, depth_axis]
        span = float(np.ptp(d))
        t = (d - d.min()) / span if span > 1e-12 else np.ones_like(d)  # a flat robot: all nearest
        colour = col * (0.55 + 0.45 * t[:, None])
        order = np.argsort(d, kind="stable")
    ui = np.round(u[order]).astype(np.int64)
    vi = np.round(v[order]).astype(np.int64)
    colour = colour[order]
    for du in range(-r, r + 1):
        for dv in range(-r, r + 1):
            # Later (nearer) particles overwrite earlier ones: fancy assignment keeps the last.
            img[np.clip(vi + dv, 0, size - 1), np.clip(ui + du, 0, size - 1)] = colour
    # Frame of the plot area, ticks at the robot's box with its coordinates.
    img[top, left:right + 1] = img[bottom, left:right + 1] = _FRAME
    img[top:bottom + 1, left] = img[top:bottom + 1, right] = _FRAME
    ua = (int(round(u0)), int(round(u0 + ext[0] * scale)))
    vb = (int(round(v0)), int(round(v0 - ext[1] * scale)))
    for uu, text in zip(ua, labels[0]):
        img[bottom:bottom + 3 * ts, min(max(uu, 0), size - 1)] = _INK
        w = text_size(text, ts)[1]
        draw_text(img, text, bottom + 4 * ts, min(max(uu - w // 2, 0), size - w), ts, _INK)
    for vv, text in zip(vb, labels[1]):
        img[min(max(vv, 0), size - 1), left - 3 * ts:left] = _INK
        w = text_size(text, ts)[1]
        draw_text(img, text, min(max(vv - th // 2, 0), size - th), left - 3 * ts - 2 - w, ts, _INK)
    name = f"{_AXIS[a]} ->"
    draw_text(img, name, bottom + 5 * ts + th, (left + right - text_size(name, ts)[1]) // 2, ts, _INK)
    name = f"^ {_AXIS[b]}"
    draw_text(img, name, top - th - 2 * ts, max(left - 2 * ts, 0), ts, _INK)
    return img


def _legend(robot: Robot, width: int, ts: int) -> np.ndarray:
    """Rows of colour swatches and group names, ``[h, width, 3]`` float."""
    entries = [(GROUP_COLORS[g % len(GROUP_COLORS)], f"{grp.name} ({grp.kind})")
               for g, grp in enumerate(robot.groups)]
    if robot.n_passive and _by_material(robot):
        passive = robot.material_id.numpy()[robot.group.numpy() < 0]
        entries += [(material_color(MATERIALS[k]), f"passive {MATERIALS[k]}") for k in np.unique(passive)]
    elif robot.n_passive:
        entries.append((PASSIVE_COLOR, "passive"))
    if bool(robot.fixed.any()):
        entries.append((FIXED_COLOR, "fixed"))
    th = text_size("0", ts)[0]
    rows: List[List[Tuple[int, np.ndarray, str]]] = [[]]
    x = 4 * ts
    for colour, name in entries:
        w = th + 2 * ts + text_size(name, ts)[1] + 6 * ts
        if rows[-1] and x + w > width:
            rows.append([])
            x = 4 * ts
        rows[-1].append((x, colour, name))
        x += w
    line = th + 4 * ts
    img = np.ones((line * len(rows) + 2 * ts, width, 3))
    for k, row in enumerate(rows):
        y = ts + k * line + 2 * ts
        for x, colour, name in row:
            img[y:y + th, x:x + th] = colour
            draw_text(img, name, y, x + th + 2 * ts, ts, _INK)
    return img


def preview_image(robot: Robot, size: int = 512) -> np.ndarray:
    """Render ``robot`` to a ``[size + legend, size * panels, 3]`` uint8 image.

    Panels: 1 in 2D (x right, y up), 3 in 3D (front: x right, y up; side: z
    right, y up; top: x right, z up); the legend rows under them name each
    group's colour.
    """
    if not isinstance(size, int) or size < 96:
        raise ValueError(f"size must be an int >= 96 pixels, got {size!r}")
    pos = robot.positions.numpy()
    col = particle_colors(robot)
    spacing = float(robot.particle_volume.mean()) ** (1.0 / robot.dim)
    if robot.dim == 2:
        panels = [_panel(pos, col, (0, 1), None, size, spacing, "x-y")]
    else:
        panels = [_panel(pos, col, (0, 1), 2, size, spacing, "front (x-y)"),
                  _panel(pos, col, (2, 1), 0, size, spacing, "side (z-y)"),
                  _panel(pos, col, (0, 2), 1, size, spacing, "top (x-z)")]
    for p in panels[1:]:
        p[:, 0] = _FRAME  # a thin rule between panels
    top = np.concatenate(panels, 1)
    img = np.concatenate([top, _legend(robot, top.shape[1], _text_scale(size))], 0)
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def save_preview(robot: Robot, path: Union[str, os.PathLike], size: int = 512) -> str:
    """Write :func:`preview_image` to ``path`` (PNG); returns the path."""
    import imageio.v3 as iio
    path = os.fspath(path)
    iio.imwrite(path, preview_image(robot, size), extension=".png")
    return path
