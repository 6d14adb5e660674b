"""Rendering by material: one palette (viz.colors.MATERIAL_COLORS) for 2D and 3D frames."""
import numpy as np
import pytest

from torchmpm import viz
from torchmpm.materials import MATERIAL_IDS, MATERIALS


def test_passive_particles_take_their_material_colour_and_actuated_ones_their_group():
    ids = [MATERIAL_IDS["sand"], MATERIAL_IDS["fluid"], MATERIAL_IDS["neo_hookean"], MATERIAL_IDS["snow"]]
    col = viz.particle_colors(4, groups=[-1, -1, 0, -1], materials=ids)
    assert np.allclose(col[0], viz.MATERIAL_COLORS["sand"]) and np.allclose(col[1], viz.MATERIAL_COLORS["fluid"])
    assert np.allclose(col[2], viz.GROUP_COLORS[0]) and np.allclose(col[3], viz.MATERIAL_COLORS["snow"])
    assert set(viz.MATERIAL_COLORS) == set(MATERIALS)
    assert len({tuple(c) for c in viz.MATERIAL_COLORS.values()}) == len(MATERIALS)  # one colour each
    with pytest.raises(ValueError, match=r"materials\[1\] = 9 is not a material id"):
        viz.particle_colors(2, materials=[0, 9])
    with pytest.raises(ValueError, match=r"materials must have shape \[2\]"):
        viz.particle_colors(2, materials=[0, 1, 2])


def test_a_material_without_a_colour_fails_at_use_naming_it(monkeypatch):
    monkeypatch.delitem(viz.colors.MATERIAL_COLORS, "sand")
    sand, fluid = MATERIAL_IDS["sand"], MATERIAL_IDS["fluid"]
    assert np.allclose(viz.particle_colors(2, materials=[fluid, fluid]), viz.MATERIAL_COLORS["fluid"])
    with pytest.raises(ValueError, match=r"material model 'sand' has no colour: it is not a model of the table"):
        viz.particle_colors(2, materials=[fluid, sand])
    with pytest.raises(ValueError, match="'sand' has no colour"):
        viz.render_frame_2d(np.full((2, 2), 0.5), materials=[sand, fluid], resolution=16)


def _has(img: np.ndarray, rgb) -> bool:
    want = np.round(np.asarray(rgb) * 255)
    return bool((np.abs(img.astype(float) - want).max(-1) <= 1).any())


def test_frames_show_each_material_in_2d_and_3d():
    ids = np.array([MATERIAL_IDS["sand"]] * 8 + [MATERIAL_IDS["fluid"]] * 8)
    x2 = np.concatenate([np.stack([np.linspace(0.2, 0.4, 8), np.full(8, 0.5)], 1),
                         np.stack([np.linspace(0.6, 0.8, 8), np.full(8, 0.5)], 1)])
    img = viz.render_frame_2d(x2, materials=ids, resolution=64, radius=2.0)
    assert _has(img, viz.MATERIAL_COLORS["sand"]) and _has(img, viz.MATERIAL_COLORS["fluid"])
    plain = viz.render_frame_2d(x2, resolution=64, radius=2.0)
    assert not _has(plain, viz.MATERIAL_COLORS["sand"])
    x3 = np.concatenate([x2, np.full((16, 1), 0.5)], 1)
    img3 = viz.render_frame_3d(x3, materials=ids, resolution=64, radius=0.03, floor=None, depth_shading=0.0)
    plain3 = viz.render_frame_3d(x3, resolution=64, radius=0.03, floor=None, depth_shading=0.0)
    # Shaded spheres: compare the hue of the particles' pixels, sand (warm) against the default blue.
    warm = lambda im: int(((im[..., 0].astype(int) - im[..., 2].astype(int)) > 40).sum())  # noqa: E731
    assert warm(img3) > 20 and warm(plain3) == 0
