"""Robots with a material per particle (docs/physics.md): ids, plastic parameters, combine, builders, files."""
import numpy as np
import pytest
import torch

from torchmpm.materials import MATERIAL_IDS, MATERIALS
from torchmpm.robot import Robot, box, column, fluid_block, material_block, sand_bed, walker2d

PTS = np.array([[0.1, 0.1], [0.2, 0.1], [0.1, 0.2], [0.2, 0.2]])


def test_material_per_particle_by_name_or_id():
    r = Robot(PTS, particle_volume=0.01, material=["sand", "fluid", 0, "von_mises"], friction_angle=30.0,
              yield_stress=[np.nan, np.nan, np.nan, 5.0])
    assert r.material_id.tolist() == [MATERIAL_IDS["sand"], MATERIAL_IDS["fluid"], 0, MATERIAL_IDS["von_mises"]]
    assert r.materials == ("neo_hookean", "fluid", "sand", "von_mises")
    assert torch.equal(r.material, r.material_id)  # mixed: mpm_step takes the ids
    assert Robot(PTS, particle_volume=0.01, material=MATERIAL_IDS["linear"]).material == "linear"
    assert not r.has_snow and torch.isnan(r.yield_stress[:3]).all() and torch.equal(r.Jp, torch.ones(4, dtype=torch.float64))


@pytest.mark.parametrize("kwargs, message", [
    (dict(material="rubber"), r"material must be one of .*'rubber'"),
    (dict(material=[0, 1, 2, 7]), r"unknown material id 7 at particle 3"),
    (dict(material=[0.0, 1.0, 2.0, 3.0]), r"names or integer ids"),
    (dict(material="sand"), r"friction_angle is required \(in \(0, 90\) degrees\) for sand particles"),
    (dict(material="sand", friction_angle=90.0), r"friction_angle must be in \(0, 90\) degrees .*= 90.0"),
    (dict(material="sand", friction_angle=[30.0, 30.0, 0.0, 30.0]), r"friction_angle\[2\] = 0.0"),
    (dict(material="von_mises", yield_stress=-1.0), r"yield_stress must be finite and > 0 .*= -1.0"),
    (dict(material="von_mises"), r"yield_stress is required"),
    (dict(material="snow", theta_c=1.5), r"theta_c must be in \[0, 1\)"),
    (dict(material="snow", Jp=[1.0, 1.0, 0.0, 1.0]), r"Jp must be finite and > 0 for snow particles, got Jp\[2\]"),
    (dict(material="sand", friction_angle=[30.0, 30.0]), r"friction_angle must be a number or have shape \[4\]"),
])
def test_bad_materials_are_named(kwargs, message):
    with pytest.raises((ValueError, TypeError), match=message):
        Robot(PTS, particle_volume=0.01, **kwargs)


def test_parameters_of_other_models_are_free():
    # A friction angle outside (0, 90) is fine where no particle is sand.
    r = Robot(PTS, particle_volume=0.01, material=["sand", "linear", "linear", "linear"],
              friction_angle=[35.0, -1.0, np.nan, 400.0])
    kw = r.material_kwargs(dtype=torch.float64)
    assert torch.equal(kw["friction_angle"], torch.full((4,), 35.0, dtype=torch.float64))  # the readers' mean
    assert set(kw) == {"material", "friction_angle"}
    assert r.material_kwargs(batch_size=3)["friction_angle"].shape == (3, 4)


def test_combine_keeps_materials_groups_and_per_particle_arguments():
    dx = 1 / 32
    walker = walker2d(dx=dx, offset=(0.1, 0.2))
    bed = sand_bed((0.1, 0.1), (0.9, 0.18), friction_angle=33.0, dx=dx, E=500.0, density=2.0)
    tank = fluid_block((0.1, 0.3), (0.3, 0.4), dx=dx, E=100.0)
    snow = material_block((0.5, 0.3), (0.6, 0.4), "snow", dx=dx, xi=5.0, Jp=0.9)
    scene = Robot.combine(walker, bed, tank, snow)
    assert torch.equal(Robot.combine([walker, bed, tank, snow]).positions, scene.positions)
    parts = (walker, bed, tank, snow)
    assert torch.equal(scene.material_id, torch.cat([p.material_id for p in parts]))
    assert scene.groups == walker.groups and scene.n_passive == walker.n_passive + bed.n_particles + \
        tank.n_particles + snow.n_particles
    for name in ("E", "nu", "density", "particle_volume", "theta_c", "theta_s", "xi", "Jp"):
        assert torch.equal(getattr(scene, name), torch.cat([getattr(p, name) for p in parts])), name
    want = {k: torch.cat([p.step_kwargs(torch.float64)[k] for p in parts]) for k in ("mass", "volume", "mu", "lam")}
    got = scene.step_kwargs(torch.float64)
    assert all(torch.equal(got[k], want[k]) for k in want)
    kw = scene.material_kwargs(torch.float64)
    assert torch.equal(kw["material"], scene.material_id) and set(kw) == {"material", "friction_angle", "theta_c",
                                                                          "theta_s", "xi"}
    assert scene.has_snow and scene.initial_Jp(2).shape == (2, scene.n_particles)
    assert float(scene.initial_Jp(1, torch.float64)[0, -1]) == 0.9
    assert walker.initial_Jp() is None


def test_save_load_round_trip_of_a_mixed_scene(tmp_path):
    scene = Robot.combine(box((0.1, 0.3), (0.1, 0.1), dx=1 / 32, actuator="m"),
                          sand_bed((0.1, 0.1), (0.5, 0.2), dx=1 / 32, friction_angle=28.0),
                          material_block((0.6, 0.1), (0.7, 0.2), "von_mises", dx=1 / 32, yield_stress=3.0))
    back = Robot.load(scene.save(tmp_path / "scene"))
    assert torch.equal(back.material_id, scene.material_id) and back.groups == scene.groups
    for name in ("positions", "yield_stress", "friction_angle", "theta_c", "theta_s", "xi", "Jp"):
        a, b = getattr(back, name), getattr(scene, name)
        assert torch.equal(torch.isnan(a), torch.isnan(b)) and torch.equal(a.nan_to_num(), b.nan_to_num()), name
    assert "sand" in scene.summary() and "von_mises" in repr(scene)


@pytest.mark.parametrize("dim", [2, 3])
def test_beds_fill_their_box(dim):
    dx = 1 / 16
    lo, hi = [0.2] * dim, [0.6] + [0.4] * (dim - 1)
    bed = sand_bed(lo, hi, dx=dx, friction_angle=40.0)
    h = dx / 2
    assert bed.n_particles == round(0.4 / h) * round(0.2 / h) ** (dim - 1)
    assert bed.materials == ("sand",) and bed.n_groups == 0
    assert torch.allclose(bed.particle_volume.sum(), torch.tensor(0.4 * 0.2 ** (dim - 1), dtype=torch.float64))
    blo, bhi = bed.bounding_box()
    assert (blo > torch.tensor(lo)).all() and (bhi < torch.tensor(hi)).all()
    assert bool((bed.friction_angle == 40.0).all())
    water = fluid_block(lo, hi, dx=dx)
    assert water.materials == ("fluid",) and water.n_particles == bed.n_particles
    col = column([0.5] * dim, 0.1, 0.3, dx=dx)
    clo, chi = col.bounding_box()
    assert float(clo[1]) > 0.5 and float(chi[1]) < 0.8 and float(chi[0] - clo[0]) < 0.1
    assert col.materials == ("sand",) and float(col.friction_angle[0]) == 30.0
    clay = column([0.5] * dim, 0.1, 0.3, material="von_mises", yield_stress=2.0, dx=dx)
    assert clay.materials == ("von_mises",)


def test_builder_errors():
    with pytest.raises(ValueError, match="upper must exceed lower on every axis"):
        sand_bed((0.1, 0.2), (0.5, 0.2))
    with pytest.raises(ValueError, match="upper has 3 components|must have 2"):
        sand_bed((0.1, 0.2), (0.5, 0.3, 0.4))
    with pytest.raises(ValueError, match=r"friction_angle must be in \(0, 90\)"):
        sand_bed((0.1, 0.1), (0.5, 0.2), friction_angle=0.0)
    with pytest.raises(ValueError, match="width must be a finite number > 0"):
        column((0.5, 0.1), 0.0, 0.2)
    with pytest.raises(ValueError, match="material must be one of"):
        material_block((0.1, 0.1), (0.2, 0.2), "jelly")
    assert len(MATERIALS) == 7


def test_preview_colours_passive_particles_by_material():
    """A walker on a sand bed: the sand shows in the preview in sand's colour, named in the legend;
    an elastic robot alone keeps the plain passive grey."""
    from torchmpm.viz import MATERIAL_COLORS, PASSIVE_COLOR
    from torchmpm.robot import preview_image, walker2d
    from torchmpm.robot.beds import sand_bed
    from torchmpm.robot.preview import particle_colors

    walker = walker2d()
    scene = Robot.combine(walker, sand_bed((0.05, 0.02), (0.95, 0.06), dx=1 / 64))
    col = particle_colors(scene)
    sand = (scene.material_id == MATERIALS.index("sand")).numpy()
    assert sand.any() and np.allclose(col[sand], MATERIAL_COLORS["sand"])
    assert not np.allclose(col[~sand], MATERIAL_COLORS["sand"])
    img = preview_image(scene, 128)
    sand_px = np.all(np.abs(img.astype(int) - np.round(MATERIAL_COLORS["sand"] * 255)) <= 1, -1)
    assert sand_px.sum() > 50
    alone = particle_colors(walker)
    passive = (walker.group < 0).numpy()
    assert np.allclose(alone[passive], PASSIVE_COLOR)
