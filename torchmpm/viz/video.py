"""Videos of frames: MP4 (H.264 via imageio-ffmpeg) or GIF (Pillow)."""
from __future__ import annotations

import os
from typing import Iterable, Union

import numpy as np

__all__ = ["save_video"]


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
