"""Rendering, videos, loss curves and the progress bar."""
import io

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from torchmpm.progress import ProgressBar, progress
from torchmpm.viz import (GROUP_COLORS, Camera, draw_text, particle_colors, plot_loss_curve, render_frame_2d,
                          render_frame_3d, save_video, text_size)

WHITE = np.array([255, 255, 255])


def block(lo, hi, n, dim):
    axes = [np.linspace(lo[d], hi[d], n) for d in range(dim)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim)


def foreground(img, background):
    return np.any(img.astype(int) != np.asarray(background).reshape(1, 1, 3), axis=-1)


def test_2d_block_renders_where_it_is():
    x = block((0.1, 0.2), (0.3, 0.5), 20, 2)
    img = render_frame_2d(x, resolution=(100, 200), radius=2)
    assert img.shape == (100, 200, 3) and img.dtype == np.uint8
    fg = foreground(img, WHITE)
    rows, cols = np.nonzero(fg)
    # x in [0.1, 0.3] -> columns [20, 60]; y in [0.2, 0.5] -> rows [50, 80] (y up).
    assert 17 <= cols.min() and cols.max() <= 63
    assert 47 <= rows.min() and rows.max() <= 83
    assert fg[55:75, 25:55].mean() > 0.9  # the block is solid in its interior
    assert fg[:, 100:].sum() == 0 and fg[:40].sum() == 0
    # Same block moved to the right renders on the right.
    right = foreground(render_frame_2d(x + [0.5, 0.0], resolution=(100, 200), radius=2), WHITE)
    assert np.nonzero(right)[1].min() >= 100 - 2


def test_2d_batch_domain_and_colours():
    x = block((1.0, 1.0), (2.0, 2.0), 10, 2)
    xb = torch.tensor(np.stack([x, x + 5.0]))
    groups = np.where(x[:, 0] < 1.5, 0, 1)
    img = render_frame_2d(xb, groups=groups, domain=((0.0, 4.0), (0.0, 4.0)), resolution=80, batch_index=0)
    c0 = (GROUP_COLORS[0] * 255 + 0.5).astype(np.uint8)
    c1 = (GROUP_COLORS[1] * 255 + 0.5).astype(np.uint8)
    is0, is1 = np.all(img == c0, -1), np.all(img == c1, -1)
    assert is0.sum() > 20 and is1.sum() > 20
    assert np.nonzero(is0)[1].mean() < np.nonzero(is1)[1].mean()  # group 0 is the left half
    # Batch element 1 lies outside the domain: nothing drawn.
    assert not foreground(render_frame_2d(xb, batch_index=1, domain=((0.0, 4.0), (0.0, 4.0)), resolution=80),
                          WHITE).any()
    with pytest.raises(ValueError, match=r"x must have shape \[N, 2\]"):
        render_frame_2d(np.zeros((5, 3)))


def test_activation_colours_red_and_blue():
    groups = np.array([0, 0, 1, 1, -1])
    cols = particle_colors(5, groups=groups, activation=np.array([1.0, 0.5, -1.0, -0.5, 1.0]))
    assert cols[0, 0] > 0.8 and cols[0, 2] < 0.2  # full contraction: red
    assert cols[2, 2] > 0.8 and cols[2, 0] < 0.2  # full extension: blue
    base = particle_colors(5, groups=groups)
    assert cols[1, 0] - cols[1, 2] > base[1, 0] - base[1, 2]  # half contraction: redder than the group colour
    assert cols[3, 2] - cols[3, 0] > base[3, 2] - base[3, 0]  # half extension: bluer
    np.testing.assert_allclose(cols[4], particle_colors(5, groups=groups)[4])  # passive unaffected
    with pytest.raises(ValueError, match=r"activation must have shape \[5\]"):
        particle_colors(5, groups=groups, activation=np.zeros(4))
    x = block((0.3, 0.3), (0.6, 0.6), 12, 2)
    img = render_frame_2d(x, groups=np.zeros(len(x), int), activation=np.ones(len(x)), resolution=64)
    fg = foreground(img, WHITE)
    assert (img[fg][:, 0].astype(int) - img[fg][:, 2]).mean() > 150


def test_3d_block_position_depth_and_floor():
    cam = Camera(eye=(0.5, 0.5, 3.0), target=(0.5, 0.5, 0.5), fov=30.0)
    left = block((0.15, 0.4, 0.4), (0.3, 0.55, 0.55), 8, 3)
    bg = (0.0, 0.0, 0.0)
    img = render_frame_3d(left, camera=cam, resolution=(120, 160), floor=None, background=bg, radius=0.01)
    fg = foreground(img, np.zeros(3))
    cols = np.nonzero(fg)[1]
    assert fg.sum() > 50 and cols.max() < 80  # block left of centre -> left half of the image
    right = foreground(render_frame_3d(left + [0.5, 0, 0], camera=cam, resolution=(120, 160), floor=None,
                                       background=bg, radius=0.01), np.zeros(3))
    assert np.nonzero(right)[1].min() > 80
    # z-buffer: a red block in front of a blue one at the same screen position shows red.
    near = block((0.45, 0.45, 1.0), (0.55, 0.55, 1.1), 8, 3)
    far = block((0.4, 0.4, 0.2), (0.6, 0.6, 0.3), 8, 3)
    x = np.concatenate([far, near])
    colors = np.concatenate([np.tile([0.0, 0.0, 1.0], (len(far), 1)), np.tile([1.0, 0.0, 0.0], (len(near), 1))])
    for order in (slice(None), slice(None, None, -1)):  # independent of draw order
        img = render_frame_3d(x[order], camera=cam, colors=colors[order], resolution=(120, 160), floor=None,
                              background=bg, radius=0.01, depth_shading=0.0)
        centre = img[55:65, 75:85].astype(int)
        assert (centre[..., 0] > centre[..., 2]).all()
        assert (img[..., 2].astype(int) > img[..., 0] + 50).any()  # the far block is visible around it
    # Floor: with the camera above it, the lower image rows show the floor, not the sky.
    cam2 = Camera(eye=(0.5, 0.6, 2.0), target=(0.5, 0.1, 0.5))
    img = render_frame_3d(near, camera=cam2, resolution=(100, 100), floor=0.0, background=(1.0, 1.0, 1.0))
    assert foreground(img[-10:], WHITE).mean() > 0.95


def test_3d_defaults_frame_the_robot_on_its_floor():
    """No camera: the robot fills the view; floor "auto": it stands on its shadow, not above it."""
    dx, h = 1 / 64, 1 / 128
    x = block((0.3, 3 * dx + h / 2, 0.4), (0.4, 3 * dx + h / 2 + 0.03, 0.45), 8, 3)  # resting on the floor
    radius = 0.6 * h
    img = render_frame_3d(x, resolution=(120, 160), radius=radius, shadows=False)
    # the same picture as the floor placed explicitly under the lowest sphere
    lowest = float(x[:, 1].min()) - radius
    assert np.array_equal(img, render_frame_3d(x, resolution=(120, 160), radius=radius, shadows=False,
                                               floor=lowest))
    # ... and the framed robot covers a good part of the image (the old unit-cube camera: under 2%)
    robot = render_frame_3d(x, resolution=(120, 160), radius=radius, floor=None, background=(0, 0, 0))
    fg = foreground(robot, np.zeros(3))
    assert fg.mean() > 0.15
    rows, cols = np.nonzero(fg)
    assert 0 < rows.min() and rows.max() < 119 and 0 < cols.min() and cols.max() < 159  # all of it in view
    # every corner of the box (and of the floor under it) projects into the image
    cam = Camera.framing(x, aspect=160 / 120, floor=0.0)
    lo, hi = x.min(0), x.max(0)
    lo[1] = 0.0
    corners = np.array([[a, b, c] for a in (lo[0], hi[0]) for b in (lo[1], hi[1]) for c in (lo[2], hi[2])])
    r, c, depth, _ = cam.project(corners, 120, 160)
    assert (depth > 0).all() and (r >= 0).all() and (r <= 120).all() and (c >= 0).all() and (c <= 160).all()
    with pytest.raises(ValueError, match="floor must be a height, None or 'auto'"):
        render_frame_3d(x, floor="ground")


def test_2d_auto_floor_is_under_the_lowest_particle():
    x = block((0.2, 0.3), (0.4, 0.5), 10, 2)
    img = render_frame_2d(x, resolution=100, radius=1, floor="auto")
    assert np.array_equal(img, render_frame_2d(x, resolution=100, radius=1, floor=0.3 - 0.01))


def test_orthographic_camera_projects_target_to_centre():
    cam = Camera(eye=(0.0, 0.0, 5.0), target=(0.0, 0.0, 0.0), orthographic=True, ortho_height=2.0)
    row, col, depth, scale = cam.project(np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 0.0]]), 100, 100)
    np.testing.assert_allclose([row[0], col[0], depth[0]], [50.0, 50.0, 5.0])
    np.testing.assert_allclose([row[1], col[1]], [25.0, 75.0])  # up is up, right is right
    img = render_frame_3d(np.array([[0.5, 0.5, 0.0]]), camera=cam, resolution=100, floor=None, radius=0.05,
                          background=(0, 0, 0))
    fg = foreground(img, np.zeros(3))
    rows, cols = np.nonzero(fg)
    assert abs(rows.mean() - 25) < 1.5 and abs(cols.mean() - 75) < 1.5
    with pytest.raises(ValueError, match="parallel"):
        Camera(eye=(0, 1, 0), target=(0, 0, 0)).basis()


@pytest.mark.parametrize("ext", [".mp4", ".gif"])
def test_save_video_roundtrip(tmp_path, ext):
    frames = []
    for k in range(7):
        x = block((0.1 + 0.1 * k, 0.2), (0.2 + 0.1 * k, 0.3), 6, 2)
        frames.append(render_frame_2d(x, resolution=(63, 81)))  # odd sizes: padded for H.264
    path = save_video(frames, tmp_path / f"sub/clip{ext}", fps=10)
    back = iio.imread(path)
    assert back.shape[0] == 7
    assert back.shape[1:3] in ((63, 81), (64, 82))
    # The moving block is still where it was drawn (lossy codec: compare coarse position).
    first = foreground(back[0][..., :3], WHITE)
    last = foreground(back[-1][..., :3], WHITE)
    assert np.nonzero(back[0][..., 0] < 128)[1].mean() < np.nonzero(back[-1][..., 0] < 128)[1].mean()
    assert first.any() and last.any()
    with pytest.raises(ValueError, match="frame 1 has shape"):
        save_video([frames[0], frames[0][:10]], tmp_path / "bad.mp4")
    with pytest.raises(ValueError, match="writes .mp4"):
        save_video(frames, tmp_path / "clip.webm")


def test_plot_loss_curve(tmp_path):
    losses = [10.0 * np.exp(-k / 8) for k in range(40)]
    img = plot_loss_curve(losses, tmp_path / "loss.png", size=(200, 300))
    back = iio.imread(tmp_path / "loss.png")
    assert back.shape == (200, 300, 3)
    np.testing.assert_array_equal(back, img)
    line = np.all(np.abs(back.astype(int) - [31, 120, 181]) < 30, -1)
    rows, cols = np.nonzero(line)
    assert line.sum() > 100
    left, right = rows[cols < cols.min() + 10].mean(), rows[cols > cols.max() - 10].mean()
    assert left < right - 50  # a decreasing loss goes down the image
    assert (back[:, 65:75].min(-1) < 50).any()  # the y axis is drawn
    # title, axis labels: the text drawn with the built-in font, where the plot leaves room for it
    titled = plot_loss_curve(losses, size=(200, 300), title="TRAINING LOSS", xlabel="ITERATION", ylabel="LOSS")
    assert np.array_equal(titled, img)  # the defaults
    bare = plot_loss_curve(losses, size=(200, 300), title="", xlabel="", ylabel="")
    dark = lambda im: (im.max(-1) < 100)  # noqa: E731
    extra = dark(img) & ~dark(bare)
    rows, cols = np.nonzero(extra)
    assert rows.min() < 20 and rows.max() > 180  # a title at the top, a label at the bottom
    glyphs = np.zeros((20, 200, 3))
    draw_text(glyphs, "TRAINING LOSS", 0, 0, 3)
    assert int(glyphs.any(-1).sum()) == int(dark(img[:24]).sum() - dark(bare[:24]).sum())  # rows 8-22: the title
    assert text_size("TRAINING LOSS", 3) == (15, 153)
    plot_loss_curve([1.0], tmp_path / "one.png")
    plot_loss_curve([1.0, float("nan"), 0.5], tmp_path / "nan.png")
    with pytest.raises(ValueError, match="at least one"):
        plot_loss_curve([])
    with pytest.raises(ValueError, match="positive"):
        plot_loss_curve([1.0, -1.0], log_y=True)


def test_progress_bar():
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    buf = Terminal()  # a terminal: one line redrawn in place
    with ProgressBar(10, "opt", stream=buf, enabled=True, min_interval=0.0) as bar:
        for k in range(10):
            bar.update(loss=1.0 / (k + 1))
    out = buf.getvalue()
    assert "\r" in out and "10/10" in out and "100%" in out and "loss=0.1" in out and out.endswith("\n")
    quiet = io.StringIO()  # not a TTY: silent by default
    for _ in progress(range(5), stream=quiet):
        pass
    assert quiet.getvalue() == ""
    off = io.StringIO()
    bar = ProgressBar(3, stream=off, enabled=False)
    bar.update(3)
    bar.close()
    assert off.getvalue() == "" and bar.n == 3
    unknown = ProgressBar(None, "x", enabled=False)
    unknown.update(3)
    assert unknown.render().startswith("x: 3 [")


def _python(code: str, *flags: str):
    import subprocess
    import sys
    return subprocess.run([sys.executable, *flags, "-c", code], capture_output=True, text=True, timeout=300)


def test_import_torchmpm_makes_viz_available_without_the_shims_or_a_warning():
    code = ("import sys, torchmpm\n"
            "print(torchmpm.viz.render_frame_3d.__name__, [m for m in ('torchmpm.render', 'torchmpm.export') "
            "if m in sys.modules])\n")
    out = _python(code, "-W", "error::DeprecationWarning")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "render_frame_3d []", out.stdout


@pytest.mark.parametrize("shim, new", [("render", "torchmpm.viz"), ("export", "torchmpm.viz.export")])
@pytest.mark.parametrize("how", ["import torchmpm.{shim} as m", "from torchmpm import {shim} as m",
                                 "import torchmpm\nm = torchmpm.{shim}"])
def test_the_old_modules_warn_at_the_users_line_and_re_export_the_new(shim, new, how):
    # Default warning filters: a DeprecationWarning shows only when attributed to __main__ (the -c code),
    # so this also checks that the warning names the importer's line, not the import machinery.
    code = how.format(shim=shim) + "\nimport importlib\nn = importlib.import_module('" + new + "')\n" \
        "assert m.__all__ and all(getattr(m, k) is getattr(n, k) for k in m.__all__), m.__all__\n"
    out = _python(code)
    assert out.returncode == 0, out.stderr
    assert (f"<string>:{how.count(chr(10)) + 1}: DeprecationWarning: torchmpm.{shim} is deprecated" in out.stderr
            and f"import from {new} instead" in out.stderr), out.stderr
