"""Plots drawn into numpy images (matplotlib is not a dependency): loss curves, and the line and
tick-label primitives other plots are drawn with."""
from __future__ import annotations

import math
import os
from typing import Optional, Sequence, Tuple, Union

import numpy as np

from ._arrays import to_image
from .text import draw_text, text_size

__all__ = ["plot_loss_curve", "draw_line", "tick_label"]


def draw_line(img: np.ndarray, p0: Tuple[float, float], p1: Tuple[float, float],
              color: Sequence[float], width: int = 1) -> None:
    """Draw a straight line into ``img`` (``[H, W, 3]``, in place) from pixel ``p0`` to ``p1`` (``(row, col)``).

    ``color``: RGB in ``[0, 1]``; ``width``: line width in pixels; what falls outside the image is clipped.
    """
    H, W = img.shape[:2]
    n = int(max(abs(p1[0] - p0[0]), abs(p1[1] - p0[1]))) * 2 + 2
    rr = np.linspace(p0[0], p1[0], n)
    cc = np.linspace(p0[1], p1[1], n)
    h = width // 2
    for dy in range(-h, width - h):
        for dxx in range(-h, width - h):
            i = np.round(rr).astype(np.int64) + dy
            j = np.round(cc).astype(np.int64) + dxx
            ok = (i >= 0) & (i < H) & (j >= 0) & (j < W)
            img[i[ok], j[ok]] = color


def _nice_ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    """About ``n`` round tick values (steps of 1, 2 or 5 times a power of ten) inside ``[lo, hi]``."""
    raw = (hi - lo) / max(n - 1, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw * 0.999)
    ticks = np.arange(math.ceil(lo / step - 1e-9), math.floor(hi / step + 1e-9) + 1) * step
    return np.where(np.abs(ticks) < step * 1e-9, 0.0, ticks)


def tick_label(v: float) -> str:
    """A short axis label of ``v``: three significant digits, exponents without a leading zero."""
    return f"{v:.3g}".replace("e+0", "e").replace("e-0", "e-")


def plot_loss_curve(losses: Sequence[float], path: Optional[Union[str, os.PathLike]] = None, *,
                    size: Tuple[int, int] = (360, 540), log_y: bool = False,
                    color: Sequence[float] = (0.12, 0.47, 0.71), title: str = "Training loss",
                    xlabel: str = "iteration", ylabel: Optional[str] = None) -> np.ndarray:
    """Draw a loss curve (title, axis labels, ticks, polyline) and optionally save it as PNG.

    Args:
        losses: sequence of ``T`` numbers (non-finite values are skipped); value
            ``k`` is drawn at x = ``k``.
        path: ``.png`` file to write, or None to only return the image.
        size: ``(H, W)`` in pixels.
        log_y: plot ``log10(loss)`` (needs positive losses).
        color: line colour, RGB in ``[0, 1]``.
        title, xlabel: text above the plot and under the x axis; ylabel: text
            over the y axis (default ``"loss"``, ``"log10 loss"`` with ``log_y``).
    Returns:
        ``uint8 [H, W, 3]`` image.
    """
    y = np.asarray([float(v) for v in losses], dtype=np.float64)
    if y.size == 0:
        raise ValueError("plot_loss_curve needs at least one loss value")
    if log_y:
        if np.any(y[np.isfinite(y)] <= 0):
            raise ValueError("log_y needs positive losses")
        y = np.log10(y)
    if ylabel is None:
        ylabel = "log10 loss" if log_y else "loss"
    H, W = size
    img = np.ones((H, W, 3))
    left, right, top, bottom = 70, W - 24, 48, H - 52
    if right - left < 10 or bottom - top < 10:
        raise ValueError(f"size {size} is too small for a plot")
    fin = np.isfinite(y)
    lo, hi = (float(y[fin].min()), float(y[fin].max())) if fin.any() else (0.0, 1.0)
    if hi - lo < 1e-12 * max(1.0, abs(hi)):
        lo, hi = lo - 0.5 * max(abs(lo), 1.0) * 0.1, hi + 0.5 * max(abs(hi), 1.0) * 0.1
    pad = 0.05 * (hi - lo)
    lo, hi = lo - pad, hi + pad
    axis = (0.1, 0.1, 0.1)
    grid = (0.88, 0.88, 0.88)
    for v in _nice_ticks(lo, hi):
        r = bottom - (bottom - top) * (v - lo) / (hi - lo)
        draw_line(img, (r, left), (r, right), grid)
        draw_line(img, (r, left - 5), (r, left), axis)
        text = tick_label(float(v))
        th, tw = text_size(text)
        draw_text(img, text, int(r) - th // 2, max(left - 8 - tw, 0))
    draw_line(img, (top, left), (bottom, left), axis, 2)
    draw_line(img, (bottom, left), (bottom, right), axis, 2)
    T = y.size
    for tick in _nice_ticks(0, max(T - 1, 1), 6) if T > 1 else [0.0]:
        if tick != int(tick):
            continue
        c = left + (right - left) * tick / max(T - 1, 1)
        draw_line(img, (bottom, c), (bottom + 5, c), axis)
        text = str(int(tick))
        th, tw = text_size(text)
        draw_text(img, text, bottom + 9, int(round(min(max(c - tw / 2, 0), W - tw))))
    th, tw = text_size(title, 3)
    draw_text(img, title, 8, max((W - tw) // 2, 0), 3)
    draw_text(img, ylabel, top - 22, 4)
    th, tw = text_size(xlabel)
    draw_text(img, xlabel, H - 8 - th, left + max((right - left - tw) // 2, 0))
    xs = left + (right - left) * (np.arange(T) / max(T - 1, 1))
    ys = bottom - (bottom - top) * (y - lo) / (hi - lo)
    prev = None
    for k in range(T):
        if not fin[k]:
            prev = None
            continue
        if prev is not None:
            draw_line(img, (ys[prev], xs[prev]), (ys[k], xs[k]), color, 2)
        elif T == 1 or (k + 1 < T and not fin[k + 1]) or k == T - 1:
            draw_line(img, (ys[k] - 1, xs[k] - 1), (ys[k] + 1, xs[k] + 1), color, 3)
        prev = k
    out = to_image(img)
    if path is not None:
        import imageio.v3 as iio
        path = os.fspath(path)
        parent = os.path.dirname(path)
        if parent:
            os.makedirs(parent, exist_ok=True)
        iio.imwrite(path, out, extension=".png")
    return out
