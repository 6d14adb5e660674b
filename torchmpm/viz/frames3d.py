"""3D frames: particles splatted as shaded spheres with a z-buffer, a checkered floor and shadows.

Images are ``uint8 [H, W, 3]`` arrays with row 0 at the top; world axis 1 is up.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple, Union

import numpy as np

from ._arrays import ArrayLike, floor_height, image_size, particle_points, to_image
from .camera import Camera
from .colliders import BODY_COLOR, COLLIDER_COLOR, body_colliders, surface_points_3d
from .colors import particle_colors, unit_rgb

__all__ = ["render_frame_3d"]


def render_frame_3d(x: ArrayLike, *, camera: Optional[Camera] = None, groups: Optional[ArrayLike] = None,
                    colors: Optional[ArrayLike] = None, activation: Optional[ArrayLike] = None,
                    resolution: Union[int, Tuple[int, int]] = 256, radius: float = 0.006,
                    floor: Union[float, str, None] = "auto", background: Sequence[float] = (0.93, 0.95, 1.0),
                    light: Sequence[float] = (0.4, 1.0, 0.6), depth_shading: float = 0.35,
                    shadows: bool = True, batch_index: int = 0, colliders=None,
                    materials: Optional[ArrayLike] = None, bodies=None) -> np.ndarray:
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
        bodies: optional free rigid bodies of this frame, ``(RigidBodies, BodyState)``
            (``(sim.bodies, state.bodies)``), drawn as the colliders are, in ``BODY_COLOR``.
    Returns:
        ``uint8 [H, W, 3]`` image.
    """
    p = particle_points(x, 3, batch_index)
    H, W = image_size(resolution)
    floor = floor_height(floor, p, 1, radius)
    cam = camera or Camera.framing(p, aspect=W / H, floor=floor)
    n = p.shape[0]
    col = particle_colors(n, groups, colors, activation, batch_index, materials)
    if colliders is not None:
        q = surface_points_3d(colliders, 1.5 * radius, batch_index)
        p = np.concatenate([p, q])
        col = np.concatenate([col, np.tile(unit_rgb(COLLIDER_COLOR), (len(q), 1))])
        n = p.shape[0]
    if bodies is not None:
        q = surface_points_3d(body_colliders(bodies), 1.5 * radius, batch_index)
        p = np.concatenate([p, q])
        col = np.concatenate([col, np.tile(unit_rgb(BODY_COLOR), (len(q), 1))])
        n = p.shape[0]
    img = np.empty((H, W, 3))
    img[:] = unit_rgb(background)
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
        floor_rgb = shade * fade + unit_rgb(background) * (1 - fade)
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
    return to_image(img)
