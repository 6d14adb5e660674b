"""2D robots from pictures: each non-background colour of the image is a part."""
from __future__ import annotations

import os
import warnings
from typing import Optional, Sequence, Tuple, Union

import numpy as np

from . import _groups
from ._sampling import centred_axis, check_max_particles, fit_into, grid_points, jitter_points, vector
from ..materials import MaterialLike
from .robot import Robot

ImageSource = Union[str, os.PathLike, np.ndarray]


def read_rgba(source: ImageSource) -> np.ndarray:
    """An image file (or array) as ``[H, W, 4]`` uint8 RGBA.

    Grey, grey+alpha, RGB and RGBA; 8 or 16 bit or float in ``[0, 1]``; the
    first frame of an animation.
    """
    if isinstance(source, np.ndarray):
        img = source
        label = "image array"
    else:
        path = os.fspath(source)
        if not os.path.exists(path):
            raise FileNotFoundError(f"image file not found: {path!r}")
        import imageio.v3 as iio
        try:
            # imageio probes every plugin on a bad file; some warn that they are deprecated.
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                img = iio.imread(path)
        except Exception as exc:
            raise ValueError(f"cannot read {path!r} as an image: {type(exc).__name__}: {exc}") from exc
        label = repr(path)
    img = np.asarray(img)
    if img.ndim == 4:
        img = img[0]
    if img.dtype == bool:
        img = img.astype(np.uint8) * 255
    elif img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype.kind == "f":
        img = np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise ValueError(f"{label}: unsupported pixel type {img.dtype}")
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[2] not in (1, 2, 3, 4) or 0 in img.shape[:2]:
        raise ValueError(f"{label}: expected an [H, W] or [H, W, 1-4] image, got shape {list(img.shape)}")
    c = img.shape[2]
    if c in (1, 2):
        rgb = np.repeat(img[..., :1], 3, axis=2)
        alpha = img[..., 1:2] if c == 2 else np.full(img.shape[:2] + (1,), 255, np.uint8)
    else:
        rgb = img[..., :3]
        alpha = img[..., 3:4] if c == 4 else np.full(img.shape[:2] + (1,), 255, np.uint8)
    return np.concatenate([rgb, alpha], 2)


def background_mask(rgba: np.ndarray, background, tolerance: int = 0) -> np.ndarray:
    """``[H, W]`` bool, True where the pixel is background.

    ``background``: ``"auto"`` (transparent or white), ``"white"``,
    ``"transparent"`` (alpha < 128), an ``(r, g, b)`` colour (plus transparent
    pixels), or None (no background).
    """
    transparent = rgba[..., 3] < 128
    rgb = rgba[..., :3].astype(np.int64)

    def near(color):
        return (np.abs(rgb - np.asarray(color, dtype=np.int64)).max(-1) <= tolerance)

    if background is None:
        return np.zeros(rgba.shape[:2], dtype=bool)
    if isinstance(background, str):
        if background == "auto":
            return transparent | near((255, 255, 255))
        if background == "white":
            return near((255, 255, 255))
        if background == "transparent":
            return transparent
        raise ValueError(f"background must be 'auto', 'white', 'transparent', an (r, g, b) colour or None, "
                         f"got {background!r}")
    return transparent | near(_groups.color_key(background, "background"))


def from_image(source: ImageSource, dx: float, *, pixel_size: Optional[float] = None,
               width: Optional[float] = None, origin: Optional[Sequence[float]] = None,
               lower: Optional[Sequence[float]] = None,
               fit: Optional[Tuple[Sequence[float], Sequence[float]]] = None, particles_per_cell: int = 2,
               jitter: float = 0.0, seed: int = 0, colors: Union[None, str, dict] = None,
               background: Union[str, Tuple[int, int, int], None] = "auto", color_tolerance: int = 0,
               kind: str = "uniaxial", fiber: Optional[Sequence[float]] = None, material: MaterialLike = "neo_hookean",
               E: float = 1000.0, nu: float = 0.3, density: float = 1.0,
               max_particles: int = 5_000_000) -> Robot:
    """A 2D robot from a picture (PNG, ...): every non-background pixel is material.

    y points up (row 0 is the top). Particles sit on a lattice of spacing
    ``h = dx / particles_per_cell``, centred on the object (the bounding box of
    the non-background pixels, so a margin of background changes nothing),
    wherever the pixel under them is not background; each has volume ``h^2``.

    Args:
        source: image path, or an ``[H, W(, C)]`` array.
        dx: grid spacing.
        pixel_size / width: world size of one pixel, or of the whole image
            width (give exactly one, or ``fit``).
        origin: where the image's bottom-left corner goes (default ``(0, 0)``).
        lower: instead of ``origin``: where the object's lower corner (the
            bottom-left of its non-background pixels) goes, as ``lower`` does
            for :func:`torchmpm.robot.from_mesh`.
        fit: ``(lower, upper)``, a box of the domain: the pixel size is the
            largest (aspect ratio kept) at which the object fits in the box, and
            its lower corner goes to the box's ``lower``. Replaces
            ``pixel_size``/``width`` and ``origin``/``lower``.
        colors: ``None``: every distinct colour is its own group ``color_rrggbb``
            (kind ``kind``); or ``{(r, g, b) or '#rrggbb': spec}`` with spec
            ``"passive"``, a group name, an :class:`ActuatorGroup` or
            ``{"name":.., "kind":.., "fiber":..}``; colours not listed are passive,
            listed colours that do not occur are an error; ``"passive"``: no actuators.
        background: see :func:`background_mask`.
        color_tolerance: max channel difference for a pixel to match a key (or the background).
        kind, fiber: defaults for groups; fibre default = principal axis of the group.
        particles_per_cell, jitter, seed, material, E, nu, density, max_particles: as
            :func:`torchmpm.robot.from_mesh`.
    Returns:
        A 2D :class:`Robot`.
    Raises:
        FileNotFoundError: missing file. ValueError: an unreadable image, no
        foreground, conflicting size or placement arguments, ``dx`` larger than
        the object, too many particles, colour keys that do not occur.
    """
    h, fiber = _groups.check_import_args(dx, particles_per_cell, jitter, max_particles, kind, fiber, 2)
    rgba = read_rgba(source)
    H, W = rgba.shape[:2]
    label = "the image" if isinstance(source, np.ndarray) else repr(os.fspath(source))
    fg = ~background_mask(rgba, background, color_tolerance)
    if not fg.any():
        raise ValueError(f"{label} has no foreground pixel (background={background!r}): nothing to fill")
    rows, cols = np.nonzero(fg)
    # The object's box in pixel units, x right and y up from the image's bottom-left corner.
    box_lo = np.array([cols.min(), H - 1 - rows.max()], dtype=np.float64)
    box_px = np.array([cols.max() + 1, H - rows.min()], dtype=np.float64) - box_lo
    if fit is not None:
        if pixel_size is not None or width is not None or origin is not None or lower is not None:
            raise ValueError(f"fit sets the pixel size and the placement; give it without pixel_size, width, "
                             f"origin and lower (got pixel_size={pixel_size!r}, width={width!r}, "
                             f"origin={origin!r}, lower={lower!r})")
        s, lower = fit_into(np.zeros(2), box_px, fit, 2)
    elif (pixel_size is None) == (width is None):
        raise ValueError(f"give exactly one of pixel_size (world size of a pixel) or width (world width of "
                         f"the {W}-pixel image), or fit=(lower, upper), got pixel_size={pixel_size!r}, "
                         f"width={width!r}")
    else:
        s = float(pixel_size) if pixel_size is not None else float(width) / W
    if not np.isfinite(s) or s <= 0:
        raise ValueError(f"pixel_size/width must be > 0, got pixel_size={pixel_size!r}, width={width!r}")
    if origin is not None and lower is not None:
        raise ValueError(f"origin places the image's corner and lower the object's: give one, got "
                         f"origin={origin!r}, lower={lower!r}")
    org = (vector("lower", lower, 2) - box_lo * s if lower is not None
           else vector("origin", origin if origin is not None else (0.0, 0.0), 2))
    extent = box_px * s
    if dx > extent.max():
        raise ValueError(f"dx={dx} is larger than the object in {label} (extents "
                         f"{np.round(extent, 6).tolist()}); use dx well below {extent.max():.4g}, or enlarge "
                         f"the object (pixel_size, width or fit)")
    check_max_particles(fg.sum() * s * s / (h * h), max_particles,
                        f"{label} ({int(fg.sum())} pixels, object {float(f'{extent[0]:.4g}')} x "
                        f"{float(f'{extent[1]:.4g}')})", h, "a smaller pixel_size or width")

    lo = org + box_lo * s
    pts = grid_points([centred_axis(lo[0], lo[0] + extent[0], h), centred_axis(lo[1], lo[1] + extent[1], h)])
    c = np.floor((pts[:, 0] - org[0]) / s).astype(np.int64)
    r = H - 1 - np.floor((pts[:, 1] - org[1]) / s).astype(np.int64)
    ok = (c >= 0) & (c < W) & (r >= 0) & (r < H)
    pts, c, r = pts[ok], c[ok], r[ok]
    keep = fg[r, c]
    pts, c, r = pts[keep], c[keep], r[keep]
    if pts.shape[0] == 0:
        raise ValueError(f"no particle lies inside the foreground of {label} at lattice spacing {h:.4g}; "
                         f"use a smaller dx")
    rgb = rgba[r, c, :3].astype(np.int64)
    present, idx = np.unique(rgb, axis=0, return_inverse=True)
    idx = idx.reshape(-1)
    if isinstance(colors, str) and colors == "passive":
        group, grps = np.full(pts.shape[0], -1, dtype=np.int64), []
    elif colors is None:
        group, grps = _groups.assign(pts, idx, [(_groups.color_name(p), kind, fiber) for p in present])
    elif isinstance(colors, dict):
        # Keys are checked against every foreground pixel, not only sampled ones, so a
        # thin region that got no particle is not reported as a typo.
        pix_colors = np.unique(rgba[fg][:, :3].astype(np.int64), axis=0)
        _groups.match_colors(pix_colors, colors, color_tolerance, "colors")
        key_of, keys, values = _groups.match_colors(present, colors, color_tolerance, "colors", require_all=False)
        specs = [_groups.parse_spec(v, f"colors[{k}]", _groups.color_name(k), kind, fiber, 2)
                 for k, v in zip(keys, values)]
        group, grps = _groups.assign(pts, key_of[idx], specs)
    else:
        raise TypeError(f"colors must be None, 'passive' or a dict {{(r, g, b): spec}}, got {colors!r}")
    pts = jitter_points(pts, h, jitter, seed)
    return Robot(pts, particle_volume=h * h, E=E, nu=nu, density=density, group=group, groups=grps,
                 material=material)
