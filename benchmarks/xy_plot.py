"""A small line-and-points plot for the physics benchmarks (matplotlib is not a dependency): simulated
curves as lines, measured data as dots, numeric axis labels. Drawn with torchmpm.viz's primitives."""
from __future__ import annotations

import os
from typing import Optional, Sequence, Tuple

import numpy as np

from torchmpm.viz import draw_line, draw_text, tick_label

COLORS = ((0.12, 0.47, 0.71), (0.84, 0.15, 0.16), (0.17, 0.63, 0.17), (0.58, 0.40, 0.74), (1.0, 0.5, 0.05))


def plot_xy(path: str, lines: Sequence[Tuple[Sequence[float], Sequence[float]]] = (),
            points: Sequence[Tuple[Sequence[float], Sequence[float]]] = (), *,
            x_range: Optional[Tuple[float, float]] = None, y_range: Optional[Tuple[float, float]] = None,
            size: Tuple[int, int] = (420, 600)) -> np.ndarray:
    """Writes a PNG with each of ``lines`` as a polyline and each of ``points`` as dots (colours in order:
    lines first, then points), and returns the ``uint8 [H, W, 3]`` image."""
    H, W = size
    img = np.ones((H, W, 3))
    left, right, top, bottom = 70, W - 20, 20, H - 40
    xs = np.concatenate([np.asarray(s[0], float) for s in list(lines) + list(points)])
    ys = np.concatenate([np.asarray(s[1], float) for s in list(lines) + list(points)])
    x_lo, x_hi = x_range or (float(xs.min()), float(xs.max()))
    y_lo, y_hi = y_range or (float(ys.min()), float(ys.max()))
    px = lambda x: left + (right - left) * (np.asarray(x, float) - x_lo) / (x_hi - x_lo)  # noqa: E731
    py = lambda y: bottom - (bottom - top) * (np.asarray(y, float) - y_lo) / (y_hi - y_lo)  # noqa: E731
    axis, grid = (0.1, 0.1, 0.1), (0.88, 0.88, 0.88)
    for k in range(5):
        r = top + (bottom - top) * k / 4
        c = left + (right - left) * k / 4
        draw_line(img, (r, left), (r, right), grid)
        draw_line(img, (top, c), (bottom, c), grid)
        draw_text(img, tick_label(y_hi - (y_hi - y_lo) * k / 4), int(r) - 5, 4)
        draw_text(img, tick_label(x_lo + (x_hi - x_lo) * k / 4), bottom + 8, int(c) - 10)
    draw_line(img, (top, left), (bottom, left), axis, 2)
    draw_line(img, (bottom, left), (bottom, right), axis, 2)
    k = 0
    for x, y in lines:
        cx, cy = px(x), py(y)
        for i in range(len(cx) - 1):
            draw_line(img, (cy[i], cx[i]), (cy[i + 1], cx[i + 1]), COLORS[k % len(COLORS)], 2)
        k += 1
    for x, y in points:
        for cx, cy in zip(px(x), py(y)):
            draw_line(img, (cy - 3, cx - 3), (cy + 3, cx + 3), COLORS[k % len(COLORS)], 3)
            draw_line(img, (cy - 3, cx + 3), (cy + 3, cx - 3), COLORS[k % len(COLORS)], 3)
        k += 1
    out = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    import imageio.v3 as iio

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    iio.imwrite(path, out, extension=".png")
    return out
