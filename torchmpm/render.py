"""Deprecated: moved to :mod:`torchmpm.viz` (frames, camera, videos, plots, colours).

This module re-exports those names for one release.
"""
from ._deprecation import warn_moved
from .viz import (FIXED_COLOR, GROUP_COLORS, MATERIAL_COLORS, PASSIVE_COLOR, Camera, draw_text, particle_colors,
                  plot_loss_curve, render_frame_2d, render_frame_3d, save_video, text_size)

__all__ = ["GROUP_COLORS", "PASSIVE_COLOR", "FIXED_COLOR", "MATERIAL_COLORS", "Camera", "particle_colors",
           "render_frame_2d", "render_frame_3d", "save_video", "plot_loss_curve", "draw_text", "text_size"]

warn_moved("torchmpm.render", "torchmpm.viz")
