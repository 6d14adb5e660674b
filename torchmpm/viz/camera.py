"""The look-at camera of 3D frames: its basis, projection and pixel rays."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

from ._arrays import ArrayLike, to_numpy

__all__ = ["Camera"]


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
        p = to_numpy(points).reshape(-1, 3)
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
