"""Deprecated: moved to :mod:`torchmpm.viz.export` (PLY export).

This module re-exports those names for one release.
"""
from ._deprecation import warn_moved
from .viz.export import HALF_SPACE_EXTENT, collider_mesh, export_rollout, write_mesh_ply, write_points_ply

__all__ = ["HALF_SPACE_EXTENT", "collider_mesh", "export_rollout", "write_mesh_ply", "write_points_ply"]

warn_moved("torchmpm.export", "torchmpm.viz.export")
