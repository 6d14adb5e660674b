"""Software rendering of particle states: 2D discs, 3D point splats, videos, loss curves.

Everything is numpy (torch tensors are accepted and copied to the CPU), so frames
can be produced on a headless machine without a GPU or a display. Images are
``uint8 [H, W, 3]`` arrays with row 0 at the top.

Colours: particles are coloured by actuator group (:data:`GROUP_COLORS`, passive
particles grey), or, given a material id per particle, passive particles by their
material (:data:`MATERIAL_COLORS`: sand ochre, fluid blue, snow pale blue, von Mises
clay) while actuated ones keep their group's colour. When a per-particle activation in ``[-1, 1]`` is given, active
particles blend towards red for ``a > 0`` (a tensile active stress: the muscle
contracts along its fibre) and towards blue for ``a < 0`` (extension).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Iterable, Optional, Sequence, Tuple, Union

import numpy as np

from .materials import MATERIALS

__all__ = ["GROUP_COLORS", "PASSIVE_COLOR", "FIXED_COLOR", "MATERIAL_COLORS", "Camera", "particle_colors", "render_frame_2d", "render_frame_3d",
           "save_video", "plot_loss_curve", "draw_text", "text_size"]

ArrayLike = Union[np.ndarray, "torch.Tensor", Sequence]  # noqa: F821

#: Colour of actuator group ``g`` is ``GROUP_COLORS[g % len(GROUP_COLORS)]`` (RGB in [0, 1]).
GROUP_COLORS = np.array([
    [0.12, 0.47, 0.71], [1.00, 0.50, 0.05], [0.17, 0.63, 0.17], [0.58, 0.40, 0.74],
    [0.55, 0.34, 0.29], [0.89, 0.47, 0.76], [0.74, 0.74, 0.13], [0.09, 0.75, 0.81],
    [0.84, 0.15, 0.16], [0.50, 0.50, 0.50],
])
PASSIVE_COLOR = np.array([0.35, 0.35, 0.38])
#: Particles a scene holds in place (``Robot.fixed``), in previews.
FIXED_COLOR = np.array([0.12, 0.12, 0.12])
#: Colour of each material, by name (:data:`torchmpm.materials.MATERIALS`); elastic ones are greys.
MATERIAL_COLORS = {
    "neo_hookean": PASSIVE_COLOR, "fixed_corotated": np.array([0.45, 0.40, 0.50]),
    "linear": np.array([0.40, 0.46, 0.40]), "fluid": np.array([0.22, 0.52, 0.92]),
    "snow": np.array([0.68, 0.80, 0.93]), "sand": np.array([0.85, 0.70, 0.42]),
    "von_mises": np.array([0.78, 0.42, 0.32]),
}
_MATERIAL_TABLE = np.stack([MATERIAL_COLORS[m] for m in MATERIALS])
_CONTRACT = np.array([0.90, 0.10, 0.10])
_EXTEND = np.array([0.10, 0.25, 0.90])


def _np(a: ArrayLike, dtype=np.float64) -> np.ndarray:
    if hasattr(a, "detach"):
        a = a.detach().cpu().numpy()
    return np.asarray(a, dtype=dtype)


def _points(x: ArrayLike, dim: int, batch_index: int) -> np.ndarray:
    p = _np(x)
    if p.ndim == 3:
        if not 0 <= batch_index < p.shape[0]:
            raise IndexError(f"batch_index {batch_index} out of range for a batch of {p.shape[0]}")
        p = p[batch_index]
    if p.ndim != 2 or p.shape[1] != dim:
        raise ValueError(f"x must have shape [N, {dim}] or [B, N, {dim}], got {list(np.shape(p))}")
    return p


def _resolution(resolution: Union[int, Tuple[int, int]]) -> Tuple[int, int]:
    if isinstance(resolution, int):
        resolution = (resolution, resolution)
    H, W = (int(r) for r in resolution)
    if H < 1 or W < 1:
        raise ValueError(f"resolution must be positive (H, W), got {resolution!r}")
    return H, W


def _rgb(color: Union[Sequence[float], np.ndarray]) -> np.ndarray:
    c = np.asarray(color, dtype=np.float64)
    return c / 255.0 if c.max(initial=0) > 1.0 else c


def particle_colors(n: int, groups: Optional[ArrayLike] = None, colors: Optional[ArrayLike] = None,
                    activation: Optional[ArrayLike] = None, batch_index: int = 0,
                    materials: Optional[ArrayLike] = None) -> np.ndarray:
    """Per-particle RGB colours ``[N, 3]`` in ``[0, 1]``.

    Args:
        n: number of particles ``N``.
        groups: ``[N]`` group id per particle (``-1`` passive), coloured from :data:`GROUP_COLORS`.
        colors: ``[N, 3]`` explicit colours (``[0, 1]`` floats or ``0..255``); overrides
            ``groups`` and ``materials``.
        materials: ``[N]`` material id per particle (``Robot.material_id``,
            ``Simulator.material_id``): particles outside actuator groups (all, without
            ``groups``) take their material's :data:`MATERIAL_COLORS`.
        activation: ``[N]`` (or ``[B, N]``, ``batch_index`` picked) per-particle activation in
            ``[-1, 1]``; active particles (``groups >= 0``, or all if no groups) blend
            towards red (``a > 0``) or blue (``a < 0``) by ``|a|``.
    """
    if colors is not None:
        c = _rgb(_np(colors))
        if c.shape != (n, 3):
            raise ValueError(f"colors must have shape [{n}, 3], got {list(c.shape)}")
        out = c.copy()
    elif groups is not None:
        g = _np(groups, np.int64)
        if g.shape != (n,):
            raise ValueError(f"groups must have shape [{n}], got {list(g.shape)}")
        out = np.where((g >= 0)[:, None], GROUP_COLORS[np.maximum(g, 0) % len(GROUP_COLORS)], PASSIVE_COLOR)
    else:
        out = np.tile(GROUP_COLORS[0], (n, 1))
    if colors is None and materials is not None:
        m = _np(materials, np.int64)
        if m.shape != (n,):
            raise ValueError(f"materials must have shape [{n}] (one id per particle), got {list(m.shape)}")
        if ((m < 0) | (m >= len(MATERIALS))).any():
            i = int(np.flatnonzero((m < 0) | (m >= len(MATERIALS)))[0])
            raise ValueError(f"materials[{i}] = {int(m[i])} is not a material id (0..{len(MATERIALS) - 1}: "
                             f"{', '.join(MATERIALS)})")
        passive = np.ones(n, bool) if groups is None else _np(groups, np.int64) < 0
        out = np.where(passive[:, None], _MATERIAL_TABLE[m], out)
    if activation is not None:
        a = _np(activation)
        if a.ndim == 2:
            a = a[batch_index]
        if a.shape != (n,):
            raise ValueError(f"activation must have shape [{n}] (one value per particle) or [B, {n}], "
                             f"got {list(a.shape)}")
        a = np.clip(np.nan_to_num(a), -1.0, 1.0)
        active = np.ones(n, bool) if groups is None else _np(groups, np.int64) >= 0
        tint = np.where((a > 0)[:, None], _CONTRACT, _EXTEND)
        w = (np.abs(a) * active)[:, None]
        out = out * (1.0 - w) + tint * w
    return np.clip(out, 0.0, 1.0)


def _floor(floor: Union[float, str, None], p: np.ndarray, axis: int, radius: float) -> Optional[float]:
    """The floor height to draw: a number, None, or ``"auto"`` (just under the lowest particle)."""
    if isinstance(floor, str):
        if floor != "auto":
            raise ValueError(f"floor must be a height, None or 'auto', got {floor!r}")
        fin = p[np.isfinite(p).all(1)]
        return float(fin[:, axis].min()) - radius if fin.shape[0] else None
    return None if floor is None else float(floor)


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
                    colliders=None, materials: Optional[ArrayLike] = None) -> np.ndarray:
    """Draw 2D particles as discs (over the colliders' areas, if given).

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
    Returns:
        ``uint8 [H, W, 3]`` image.
    """
    p = _points(x, 2, batch_index)
    H, W = _resolution(resolution)
    (x0, x1), (y0, y1) = domain
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"domain must be ((x_lo, x_hi), (y_lo, y_hi)) with lo < hi, got {domain!r}")
    img = np.empty((H, W, 3))
    img[:] = _rgb(background)
    r = radius if radius is not None else max(1.0, min(H, W) / 200.0)
    floor = _floor(floor, p, 1, r * (y1 - y0) / H)
    if floor is not None:
        row = int(round((y1 - floor) / (y1 - y0) * H))
        if 0 <= row < H:
            img[row:, :] = img[row:, :] * 0.85
            img[row:row + max(1, H // 200)] = 0.2
    if colliders is not None:
        from .collider_drawing import COLLIDER_COLOR, inside_mask_2d
        img[inside_mask_2d(colliders, H, W, domain, batch_index)] = COLLIDER_COLOR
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
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


@dataclass
class Camera:
    """Look-at camera for :func:`render_frame_3d`.

    Attributes:
        eye: camera position (world).
        target: point looked at.
        up: approximate up direction (default +y, the simulator's vertical axis 1).
        fov: vertical field of view in degrees (perspective).
        orthographic: parallel projection instead of perspective.
        ortho_height: world height covered by the image when orthographic.
    """

    eye: Sequence[float] = (0.5, 0.75, 2.2)
    target: Sequence[float] = (0.5, 0.3, 0.5)
    up: Sequence[float] = (0.0, 1.0, 0.0)
    fov: float = 35.0
    orthographic: bool = False
    ortho_height: float = 1.2

    @classmethod
    def framing(cls, points: ArrayLike, *, aspect: float = 1.0, direction: Sequence[float] = (0.0, 0.45, 1.7),
                fov: float = 35.0, margin: float = 1.2, floor: Optional[float] = None,
                up: Sequence[float] = (0.0, 1.0, 0.0)) -> "Camera":
        """A perspective camera that frames the bounding box of ``points``.

        Args:
            points: ``[N, 3]``, or ``[..., N, 3]`` (e.g. ``[T, N, 3]``, every frame
                of a video, so one still camera sees the whole motion).
            aspect: image width / height the camera will render.
            direction: from the box's centre towards the eye (default: in front,
                +z, and somewhat above).
            fov: vertical field of view in degrees; margin: >= 1, room around the box.
            floor: also keep the floor under the box (the shadows) in view.
        Returns:
            A :class:`Camera` looking at the box's centre from ``direction``, at the
            nearest distance where every corner of the box is inside the image.
        """
        p = _np(points).reshape(-1, 3)
        p = p[np.isfinite(p).all(1)]
        if p.shape[0] == 0:
            raise ValueError("Camera.framing needs at least one finite point")
        lo, hi = p.min(0), p.max(0)
        if floor is not None:
            lo[1] = min(lo[1], float(floor))
        centre = 0.5 * (lo + hi)
        half = np.maximum(0.5 * (hi - lo), 1e-6 * max(float(np.abs(hi - lo).max()), 1.0))
        d = np.asarray(direction, dtype=np.float64)
        probe = cls(eye=tuple(centre + d), target=tuple(centre), up=tuple(up), fov=fov)
        _, r, u, f = probe.basis()
        corners = centre + half * np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)])
        rel = corners - centre
        t = math.tan(math.radians(fov) / 2) / margin
        # Corner at depth (dist + rel.f) must satisfy |rel.u| <= t (dist + rel.f), and |rel.r| <= aspect t (...).
        dist = max(float(np.max(np.abs(rel @ u) / t - rel @ f)),
                   float(np.max(np.abs(rel @ r) / (aspect * t) - rel @ f)),
                   float(np.max(-rel @ f)) + 1e-6)
        eye = centre - f * dist
        return cls(eye=tuple(float(v) for v in eye), target=tuple(float(v) for v in centre), up=tuple(up), fov=fov)

    def basis(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(eye, right, up, forward)`` orthonormal camera frame."""
        eye, tgt, up = (np.asarray(v, dtype=np.float64) for v in (self.eye, self.target, self.up))
        f = tgt - eye
        if np.linalg.norm(f) < 1e-12:
            raise ValueError("Camera eye and target coincide")
        f = f / np.linalg.norm(f)
        r = np.cross(f, up)
        if np.linalg.norm(r) < 1e-9:
            raise ValueError("Camera up is parallel to the viewing direction")
        r = r / np.linalg.norm(r)
        u = np.cross(r, f)
        return eye, r, u, f

    def project(self, p: np.ndarray, H: int, W: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Project world points ``[N, 3]`` to ``(row, col, depth, pixels_per_world_unit)``, each ``[N]``."""
        eye, r, u, f = self.basis()
        d = p - eye
        xc, yc, zc = d @ r, d @ u, d @ f
        if self.orthographic:
            scale = np.full_like(zc, H / self.ortho_height)
        else:
            focal = 0.5 * H / math.tan(math.radians(self.fov) / 2)
            with np.errstate(divide="ignore", invalid="ignore"):
                scale = np.where(zc > 1e-9, focal / zc, np.nan)
        return 0.5 * H - yc * scale, 0.5 * W + xc * scale, zc, scale

    def rays(self, H: int, W: int) -> Tuple[np.ndarray, np.ndarray]:
        """Ray origins and unit directions ``[H, W, 3]`` through pixel centres."""
        eye, r, u, f = self.basis()
        jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
        if self.orthographic:
            s = self.ortho_height / H
            origin = eye + ((jj - 0.5 * W) * s)[..., None] * r - ((ii - 0.5 * H) * s)[..., None] * u
            return origin, np.broadcast_to(f, origin.shape)
        focal = 0.5 * H / math.tan(math.radians(self.fov) / 2)
        d = f + ((jj - 0.5 * W) / focal)[..., None] * r - ((ii - 0.5 * H) / focal)[..., None] * u
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        return np.broadcast_to(eye, d.shape), d


def render_frame_3d(x: ArrayLike, *, camera: Optional[Camera] = None, groups: Optional[ArrayLike] = None,
                    colors: Optional[ArrayLike] = None, activation: Optional[ArrayLike] = None,
                    resolution: Union[int, Tuple[int, int]] = 256, radius: float = 0.006,
                    floor: Union[float, str, None] = "auto", background: Sequence[float] = (0.93, 0.95, 1.0),
                    light: Sequence[float] = (0.4, 1.0, 0.6), depth_shading: float = 0.35,
                    shadows: bool = True, batch_index: int = 0, colliders=None,
                    materials: Optional[ArrayLike] = None) -> np.ndarray:
    """Splat 3D particles as shaded spheres with a z-buffer.

    Args:
        x: ``[N, 3]`` positions (or ``[B, N, 3]``, element ``batch_index`` drawn); axis 1 is up.
        camera: :class:`Camera`; default :meth:`Camera.framing` of these particles
            (for a video, make one camera from all frames so it stays still).
        groups, colors, activation, materials: colouring, see :func:`particle_colors`.
        resolution: ``H`` or ``(H, W)``.
        radius: sphere radius in world units (about ``dx / 4`` looks solid for a
            lattice of spacing ``dx / 2``).
        floor: world height (axis 1) of a checkered floor plane, or None for none.
            ``"auto"`` (default) puts it under the lowest particle, where a robot
            resting on the simulator's floor (``bound * dx``) stands; pass
            ``bound * dx`` itself for a robot in the air, or one height for all
            frames of a video.
        background: sky colour.
        light: direction towards the light, for Lambert shading of the spheres.
        depth_shading: how much farther particles are darkened (0 = none).
        shadows: darken the floor straight below particles.
        colliders: optional :mod:`torchmpm.colliders` of this frame, drawn as points on
            their surfaces (every ``1.5 radius``) splatted like particles, in grey.
    Returns:
        ``uint8 [H, W, 3]`` image.
    """
    p = _points(x, 3, batch_index)
    H, W = _resolution(resolution)
    floor = _floor(floor, p, 1, radius)
    cam = camera or Camera.framing(p, aspect=W / H, floor=floor)
    n = p.shape[0]
    col = particle_colors(n, groups, colors, activation, batch_index, materials)
    if colliders is not None:
        from .collider_drawing import COLLIDER_COLOR, surface_points_3d
        q = surface_points_3d(colliders, 1.5 * radius, batch_index)
        p = np.concatenate([p, q])
        col = np.concatenate([col, np.tile(_rgb(COLLIDER_COLOR), (len(q), 1))])
        n = p.shape[0]
    img = np.empty((H, W, 3))
    img[:] = _rgb(background)
    zbuf = np.full((H, W), np.inf)

    if floor is not None:
        origin, d = cam.rays(H, W)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (floor - origin[..., 1]) / d[..., 1]
        hit = np.isfinite(s) & (s > 0)
        hp = origin + np.where(hit, s, 0.0)[..., None] * d
        _, _, _, f = cam.basis()
        depth = np.where(hit, ((hp - cam.basis()[0]) @ f) if not cam.orthographic else s, np.inf)
        cell = 0.1
        checker = (np.floor(hp[..., 0] / cell) + np.floor(hp[..., 2] / cell)) % 2
        shade = np.where(checker[..., None] > 0, 0.78, 0.68) * np.ones(3)
        fade = np.exp(-0.15 * np.where(hit, s, 0.0))[..., None]
        floor_rgb = shade * fade + _rgb(background) * (1 - fade)
        img = np.where(hit[..., None], floor_rgb, img)
        zbuf = np.where(hit, depth, zbuf)
        if shadows and n:
            sp = p.copy()
            sp[:, 1] = floor
            row, colj, zc, scale = cam.project(sp, H, W)
            ok = np.isfinite(row) & np.isfinite(colj)
            rad = np.maximum(radius * scale[ok] * 2.0, 1.0)
            mask = np.zeros((H, W), bool)
            ci, cj = np.floor(row[ok]).astype(np.int64), np.floor(colj[ok]).astype(np.int64)
            kmax = int(math.ceil(min(np.max(rad, initial=1.0), 32)))
            for oy in range(-kmax, kmax + 1):
                for ox in range(-kmax, kmax + 1):
                    sel = oy * oy + ox * ox <= rad * rad
                    i, j = ci[sel] + oy, cj[sel] + ox
                    inb = (i >= 0) & (i < H) & (j >= 0) & (j < W)
                    mask[i[inb], j[inb]] = True
            img = np.where((mask & hit)[..., None], img * 0.55, img)

    if n:
        fin = np.isfinite(p).all(1)
        row, colj, zc, scale = cam.project(p[fin], H, W)
        c = col[fin]
        ok = np.isfinite(row) & np.isfinite(colj) & (zc > 0)
        row, colj, zc, scale, c = row[ok], colj[ok], zc[ok], scale[ok], c[ok]
        if zc.size:
            rad = np.maximum(radius * scale, 0.5)
            # Depth cue: farther particles darker, normalised over the visible particles.
            span = max(float(zc.max() - zc.min()), 1e-12)
            cue = 1.0 - depth_shading * (zc - zc.min()) / span
            L = np.asarray(light, dtype=np.float64)
            L = L / np.linalg.norm(L)
            eye, r_, u_, f_ = cam.basis()
            Lc = np.array([L @ r_, L @ u_, -(L @ f_)])  # light in (right, up, towards camera) coords
            ci, cj = np.floor(row).astype(np.int64), np.floor(colj).astype(np.int64)
            kmax = int(math.ceil(min(rad.max(), 64)))
            pix, dep, rgb = [], [], []
            for oy in range(-kmax, kmax + 1):
                for ox in range(-kmax, kmax + 1):
                    # Offset from the projected centre, in units of the sphere's screen radius.
                    qy = (ci + oy + 0.5 - row) / rad
                    qx = (cj + ox + 0.5 - colj) / rad
                    q2 = qx * qx + qy * qy
                    sel = q2 <= 1.0
                    i, j = ci[sel] + oy, cj[sel] + ox
                    inb = (i >= 0) & (i < H) & (j >= 0) & (j < W)
                    if not inb.any():
                        continue
                    nz = np.sqrt(np.maximum(1.0 - q2[sel][inb], 0.0))
                    normal = np.stack((qx[sel][inb], -qy[sel][inb], nz), 1)
                    lam = np.clip(normal @ Lc, 0.0, 1.0)
                    shade = (0.35 + 0.65 * lam) * cue[sel][inb]
                    pix.append(i[inb] * W + j[inb])
                    dep.append(zc[sel][inb] - radius * nz)
                    rgb.append(c[sel][inb] * shade[:, None])
            if pix:
                pix, dep, rgb = np.concatenate(pix), np.concatenate(dep), np.concatenate(rgb)
                # z-buffer: per pixel keep the nearest fragment (sort by pixel, then depth).
                order = np.lexsort((dep, pix))
                pix, dep, rgb = pix[order], dep[order], rgb[order]
                first = np.ones(pix.size, bool)
                first[1:] = pix[1:] != pix[:-1]
                pix, dep, rgb = pix[first], dep[first], rgb[first]
                flat_z = zbuf.reshape(-1)
                front = dep < flat_z[pix]
                flat = img.reshape(-1, 3)
                flat[pix[front]] = rgb[front]
                img = flat.reshape(H, W, 3)
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def _even(frame: np.ndarray) -> np.ndarray:
    # H.264 with yuv420p needs even dimensions; replicate the last row/column.
    H, W = frame.shape[:2]
    if H % 2:
        frame = np.concatenate((frame, frame[-1:]), 0)
    if W % 2:
        frame = np.concatenate((frame, frame[:, -1:]), 1)
    return frame


def save_video(frames: Iterable[np.ndarray], path: Union[str, os.PathLike], fps: float = 30.0) -> str:
    """Write frames to an MP4 (``.mp4``/``.mov``/``.mkv``/``.avi``, H.264 via imageio-ffmpeg) or a GIF.

    Args:
        frames: iterable of ``uint8 [H, W, 3]`` images (all the same size), or a
            ``[T, H, W, 3]`` array.
        path: output file; the format follows the extension.
        fps: frames per second.

    Note: the GIF writer (Pillow) merges consecutive identical frames into one
    longer frame, so a GIF of a static scene reads back with fewer frames (same
    duration); MP4 keeps every frame.
    Returns:
        ``path`` as a string.
    """
    import imageio.v2 as imageio

    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if not (isinstance(fps, (int, float)) and fps > 0):
        raise ValueError(f"fps must be > 0, got {fps!r}")
    frames = [np.asarray(f) for f in frames]
    if not frames:
        raise ValueError("save_video needs at least one frame")
    shape = frames[0].shape
    for k, f in enumerate(frames):
        if f.shape != shape or f.ndim != 3 or f.shape[2] != 3:
            raise ValueError(f"frame {k} has shape {list(f.shape)}; every frame must be [H, W, 3] like frame 0 "
                             f"{list(shape)}")
    frames = [f.astype(np.uint8) if f.dtype != np.uint8 else f for f in frames]
    parent = os.path.dirname(path)
    if parent:
        os.makedirs(parent, exist_ok=True)
    if ext == ".gif":
        import imageio.v3 as iio
        iio.imwrite(path, np.stack(frames), extension=".gif", duration=1000.0 / fps, loop=0)
    elif ext in (".mp4", ".mov", ".mkv", ".avi"):
        with imageio.get_writer(path, fps=fps, codec="libx264", pixelformat="yuv420p", macro_block_size=1,
                                quality=8) as writer:
            for f in frames:
                writer.append_data(_even(f))
    else:
        raise ValueError(f"save_video writes .mp4, .mov, .mkv, .avi or .gif; got {path!r}")
    return path


# 3x5 bitmap font for labels (rows top to bottom, bits left to right); lower case draws as upper case.
_GLYPHS = {
    "0": "111101101101111", "1": "010110010010111", "2": "111001111100111", "3": "111001111001111",
    "4": "101101111001001", "5": "111100111001111", "6": "111100111101111", "7": "111001010010010",
    "8": "111101111101111", "9": "111101111001111", ".": "000000000000010", "-": "000000111000000",
    "+": "000010111010000", " ": "000000000000000", ":": "000010000010000", ",": "000000000010100",
    "(": "001010010010001", ")": "100010010010100", "/": "001001010100100", "=": "000111000111000",
    "_": "000000000000111", "'": "010010000000000", "%": "101001010100101", "^": "010101000000000",
    "<": "001010100010001", ">": "100010001010100", "*": "000101010101000",
    "A": "010101111101101", "B": "110101110101110", "C": "011100100100011", "D": "110101101101110",
    "E": "111100110100111", "F": "111100110100100", "G": "011100101101011", "H": "101101111101101",
    "I": "111010010010111", "J": "001001001101010", "K": "101101110101101", "L": "100100100100111",
    "M": "101111111101101", "N": "110101101101101", "O": "010101101101010", "P": "110101110100100",
    "Q": "010101101110011", "R": "110101110101101", "S": "011100010001110", "T": "111010010010010",
    "U": "101101101101011", "V": "101101101010010", "W": "101101111111101", "X": "101101010101101",
    "Y": "101101010010010", "Z": "111001010100111",
}


def text_size(text: str, scale: int = 2) -> Tuple[int, int]:
    """``(height, width)`` in pixels of ``text`` drawn by :func:`draw_text`."""
    return 5 * scale, max(len(text) * 4 - 1, 0) * scale


def draw_text(img: np.ndarray, text: str, top: int, left: int, scale: int = 2,
              color: Sequence[float] = (0.1, 0.1, 0.1)) -> None:
    """Write ``text`` into ``img`` (``[H, W, 3]``, in place) with the built-in 3x5 pixel font.

    ``top``/``left``: pixel of the first glyph's top-left corner; ``scale``: pixels
    per font pixel. Letters draw as capitals; unknown characters as spaces;
    whatever falls outside the image is clipped.
    """
    H, W = img.shape[:2]
    for k, ch in enumerate(text):
        bits = _GLYPHS.get(ch.upper(), _GLYPHS[" "])
        for idx, b in enumerate(bits):
            if b == "1":
                r, c = divmod(idx, 3)
                y, x = top + r * scale, left + (k * 4 + c) * scale
                img[min(max(y, 0), H):min(max(y + scale, 0), H), min(max(x, 0), W):min(max(x + scale, 0), W)] = color


def _draw_line(img: np.ndarray, p0: Tuple[float, float], p1: Tuple[float, float],
               color: Sequence[float], width: int = 1) -> None:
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


def _label(v: float) -> str:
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
        _draw_line(img, (r, left), (r, right), grid)
        _draw_line(img, (r, left - 5), (r, left), axis)
        text = _label(float(v))
        th, tw = text_size(text)
        draw_text(img, text, int(r) - th // 2, max(left - 8 - tw, 0))
    _draw_line(img, (top, left), (bottom, left), axis, 2)
    _draw_line(img, (bottom, left), (bottom, right), axis, 2)
    T = y.size
    for tick in _nice_ticks(0, max(T - 1, 1), 6) if T > 1 else [0.0]:
        if tick != int(tick):
            continue
        c = left + (right - left) * tick / max(T - 1, 1)
        _draw_line(img, (bottom, c), (bottom + 5, c), axis)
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
            _draw_line(img, (ys[prev], xs[prev]), (ys[k], xs[k]), color, 2)
        elif T == 1 or (k + 1 < T and not fin[k + 1]) or k == T - 1:
            _draw_line(img, (ys[k] - 1, xs[k] - 1), (ys[k] + 1, xs[k] + 1), color, 3)
        prev = k
    out = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    if path is not None:
        import imageio.v3 as iio
        path = os.fspath(path)
        parent = os.path.dirname(path)
        if parent:
            os.makedirs(parent, exist_ok=True)
        iio.imwrite(path, out, extension=".png")
    return out
