"""Pictures of particle states without a GPU or a display: 2D discs, 3D point splats, videos,
plots, and PLY export for Blender / ParaView.

Everything is numpy (torch tensors are accepted and copied to the CPU). Images are
``uint8 [H, W, 3]`` arrays with row 0 at the top. One module per concern:

- :mod:`~torchmpm.viz.colors`: the palettes and :func:`particle_colors`;
- :mod:`~torchmpm.viz.frames2d`: :func:`render_frame_2d`;
- :mod:`~torchmpm.viz.camera`, :mod:`~torchmpm.viz.frames3d`: :class:`Camera`, :func:`render_frame_3d`;
- :mod:`~torchmpm.viz.video`: :func:`save_video`;
- :mod:`~torchmpm.viz.text`: the bitmap font (:func:`draw_text`, :func:`text_size`);
- :mod:`~torchmpm.viz.plots`: :func:`plot_loss_curve` and its primitives;
- :mod:`~torchmpm.viz.colliders`: what frames draw of colliders;
- :mod:`~torchmpm.viz.export`: PLY point clouds and collider meshes, one file per frame.
"""
from .camera import Camera
from .colliders import COLLIDER_COLOR
from .colors import FIXED_COLOR, GROUP_COLORS, MATERIAL_COLORS, PASSIVE_COLOR, material_color, particle_colors
from .export import collider_mesh, export_rollout, write_mesh_ply, write_points_ply
from .frames2d import render_frame_2d
from .frames3d import render_frame_3d
from .plots import draw_line, plot_loss_curve, tick_label
from .text import draw_text, text_size
from .video import save_video

__all__ = ["GROUP_COLORS", "PASSIVE_COLOR", "FIXED_COLOR", "MATERIAL_COLORS", "COLLIDER_COLOR", "material_color",
           "particle_colors", "Camera", "render_frame_2d", "render_frame_3d", "save_video", "plot_loss_curve",
           "draw_line", "tick_label", "draw_text", "text_size", "collider_mesh", "export_rollout", "write_mesh_ply",
           "write_points_ply"]
