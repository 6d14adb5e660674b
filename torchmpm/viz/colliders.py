"""What the renderer draws of the colliders: their area in a 2D frame (the pixels inside them)
and points on their surfaces for a 3D frame (splatted like particles)."""
from __future__ import annotations

from typing import Sequence, Tuple

import numpy as np
import torch

from ..colliders import Collider, as_collider_list
from ..reference.colliders import contact_geometry
from .export import body_colliders, collider_mesh  # noqa: F401 (body_colliders: the frames' import)

#: Colour of colliders in frames (RGB in [0, 1]).
COLLIDER_COLOR = (0.55, 0.56, 0.62)
#: Colour of free rigid bodies in frames (RGB in [0, 1]): told apart from the static colliders.
BODY_COLOR = (0.80, 0.52, 0.25)


def inside_mask_2d(colliders: Sequence[Collider], H: int, W: int,
                   domain: Tuple[Tuple[float, float], Tuple[float, float]], batch_index: int = 0) -> np.ndarray:
    """``bool [H, W]``: pixels whose centre lies inside or on a collider (``phi <= 0``); row 0 is ``y_hi``."""
    (x0, x1), (y0, y1) = domain
    xs = x0 + (np.arange(W) + 0.5) / W * (x1 - x0)
    ys = y1 - (np.arange(H) + 0.5) / H * (y1 - y0)
    X, Y = np.meshgrid(xs, ys)
    pts = torch.tensor(np.stack((X.ravel(), Y.ravel()), -1), dtype=torch.float64)
    mask = np.zeros(H * W, bool)
    with torch.no_grad():
        for c in as_collider_list(colliders):
            phi = contact_geometry(c, pts)[0]
            mask |= (phi[min(batch_index, phi.shape[0] - 1)] <= 0).numpy()
    return mask.reshape(H, W)


def surface_points_3d(colliders: Sequence[Collider], spacing: float, batch_index: int = 0) -> np.ndarray:
    """``[M, 3]`` points about ``spacing`` apart on the colliders' surfaces (their export meshes)."""
    from ..geometry.surface import surface_samples

    out = [np.zeros((0, 3))]
    for c in as_collider_list(colliders):
        # Cached on the collider for the frames of a video; the key holds the pose, so a moved
        # copy (with_pose) does not reuse it.
        key = (spacing, batch_index, c.t.detach().cpu().numpy().tobytes(), c.Q.detach().cpu().numpy().tobytes())
        cached = c.__dict__.get("_surface_points")
        if cached is None or cached[0] != key:
            v, f = collider_mesh(c, batch_index)
            tri = np.asarray(v)[np.asarray(f)]
            cached = (key, surface_samples(tri, spacing)[0] if len(tri) else np.zeros((0, 3)))
            c.__dict__["_surface_points"] = cached
        out.append(cached[1])
    return np.concatenate(out)
