"""The surface to fill of a triangle mesh: repaired if it can be, and otherwise closed by caps for
the generalised-winding-number inside test (a scan with holes), with a warning.

Shared by ``Robot.from_mesh`` and the ``MeshSDF`` obstacle.
"""
from __future__ import annotations

import warnings
from typing import Optional, Tuple

import numpy as np
import trimesh

from . import inside as _inside


class OpenMeshWarning(UserWarning):
    """A mesh part is not watertight; its inside was taken from generalised winding numbers."""


def solid(mesh: trimesh.Trimesh, label: str, strict: bool = False
          ) -> Tuple[trimesh.Trimesh, Optional[np.ndarray], Optional[_inside.Openness]]:
    """The surface to fill, and the caps that close it if it is open.

    Tries ``merge_vertices`` (files often split vertices along UV or normal
    seams) and ``trimesh.repair.fill_holes`` (single-triangle and quad holes).
    A surface where every edge has an even number of faces (e.g. two boxes
    touching along an edge) counts as closed: the parity inside test only needs
    that. A surface that is still open (a scan with holes) is filled where its
    generalised winding number exceeds 1/2, with an :class:`OpenMeshWarning`
    saying how open it is, or refused with ``strict``.

    Returns:
        ``(mesh, caps, openness)``: ``caps`` (``[C, 3, 3]``, see
        :func:`._inside.boundary_caps`) and ``openness`` are None for a closed surface.
    Raises:
        ValueError: an open surface with ``strict``.
    """
    if mesh.is_watertight:
        return mesh, None, None
    m = mesh.copy()
    m.merge_vertices(merge_tex=True, merge_norm=True)
    if not m.is_watertight:
        try:
            trimesh.repair.fill_holes(m)
        except ImportError:  # trimesh's hole filling needs networkx; the winding numbers do not
            pass
    if m.is_watertight:
        return m, None, None
    _, counts = np.unique(m.edges_sorted, axis=0, return_counts=True)
    if int((counts % 2 == 1).sum()) == 0:
        return m, None, None
    # Some edge has an odd number of faces, so the boundary chain is not empty.
    caps, how = _inside.boundary_caps(m.vertices, m.faces)
    hole = (f"{how.open_edges} open edges around {how.holes} hole{'s' if how.holes != 1 else ''} "
            f"(hole area about {how.hole_area:.3g}, {100 * how.hole_area / max(how.surface_area, 1e-300):.2g}% "
            f"of the surface area {how.surface_area:.3g})")
    if strict:
        raise ValueError(f"{label} is not watertight: {hole} even after merge_vertices and "
                         f"trimesh.repair.fill_holes, and strict=True asks to refuse open surfaces; close the "
                         f"surface (make it manifold), or drop strict to fill it by generalised winding number")
    warnings.warn(f"{label} is not watertight: {hole} after merge_vertices and trimesh.repair.fill_holes; "
                  f"filling the points whose generalised winding number exceeds 1/2 (the holes are closed "
                  f"smoothly, a large hole loses volume); pass strict=True to refuse open meshes",
                  OpenMeshWarning, stacklevel=3)
    return m, caps, how
