"""The material table's records and every seam they feed, parametrised over the table itself.

Every model of :data:`torchmpm.materials.MODELS` gets: a valid colour in frames,
a reference stress, an opcheck and a gradcheck case of the compiled step, a
material value accepted (and equal to its name with keywords) by the step, the
robot builders, the command line and the simulator; and the kernels' table
equals the Python one, column by column.
"""
import subprocess
import sys

import numpy as np
import pytest
import torch

import torchmpm
from torchmpm.ops import extension
from torchmpm.materials import (MATERIALS, MODELS, PARAMS, PLASTIC, PLASTIC_PARAMS, MaterialField, Sand, VonMises,
                                as_material, parse_material)
from helpers import random_inputs, step_kwargs

f64 = torch.float64
IDS = [m.name for m in MODELS]


def _example(model) -> dict:
    return {p.name: p.example for p in model.params()}


def _value(model):
    return model(**_example(model))


def test_ids_are_positions_and_parameters_have_complete_records():
    assert [m.id for m in MODELS] == list(range(len(MODELS)))
    assert sorted(PLASTIC_PARAMS) == sorted(PARAMS)
    for name, (model, p) in PARAMS.items():
        assert p.name == name and p.meaning and p.expected
        assert bool(p.valid(torch.tensor(p.example, dtype=f64))), (name, p.example)
        assert p.parametrization in ("log", "interval", "identity")
        assert (p.interval is not None) == (p.parametrization == "interval")


def test_the_kernels_table_equals_the_python_table():
    extension.check_material_table()  # raises on any column that differs
    assert tuple(torch.ops.torchmpm.material_names()) == MATERIALS
    assert tuple(torch.ops.torchmpm.plastic_param_names()) == PLASTIC_PARAMS


def test_a_differing_kernel_table_is_refused_naming_the_column(monkeypatch):
    from torchmpm.materials import table

    monkeypatch.setattr(extension, "MODELS", tuple(reversed(table.MODELS)))
    with pytest.raises(extension.ExtensionError, match="material kinds .* differ"):
        extension.check_material_table()


@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_every_model_has_a_frame_colour(model):
    from torchmpm.viz import particle_colors

    colors = particle_colors(3, materials=np.full(3, model.id))
    assert np.allclose(colors, np.asarray(model.color)[None])


@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_every_model_has_a_reference_stress(model):
    from torchmpm.reference import pk1

    g = torch.Generator().manual_seed(model.id)
    F = torch.eye(3, dtype=f64) + 0.05 * torch.randn(4, 3, 3, generator=g, dtype=f64)
    one = torch.ones(4, dtype=f64)
    P = pk1(model.name, F, one, one, Jp=one, xi=one * 10)
    assert P.shape == F.shape and torch.isfinite(P).all()
    # at rest (F = I) every model's stress vanishes
    assert torch.allclose(pk1(model.name, torch.eye(3, dtype=f64).expand(4, 3, 3), one, one, Jp=one, xi=one * 10),
                          torch.zeros(4, 3, 3, dtype=f64), atol=1e-14)


def _step_inputs(model, dim: int, device="cpu"):
    inp = random_inputs(dim, B=1, N=6, device=device, lo=0.4, hi=0.55, speed=0.2, deform=0.04, actuation=False)
    kw = step_kwargs(dim, grid=10, dt=1e-3)
    kw["material"] = _value(model)
    Jp = torch.ones(1, 6, dtype=f64) if model.name == "snow" else None
    return inp, kw, Jp


@pytest.mark.parametrize("model", MODELS, ids=IDS)
@pytest.mark.parametrize("dim", [2, 3])
def test_every_model_has_an_opcheck_case(model, dim):
    inp, kw, Jp = _step_inputs(model, dim)
    B, N, _ = inp["x"].shape
    plastic = None
    if model.params():
        plastic = torch.tensor([PARAMS[n][1].example for n in PLASTIC_PARAMS], dtype=f64).expand(B, N, 5).contiguous()
    per = [inp[k].expand(B, N).contiguous() for k in ("mass", "volume", "mu", "lam")]
    args = [inp["x"], inp["v"], inp["C"], inp["F"], *per, None, kw["dx"], kw["dt"], [kw["grid_res"]] * dim,
            list(kw["gravity"]), kw["bound"], kw["friction"], model.id, None, None, None, plastic, Jp]
    torch.library.opcheck(torch.ops.torchmpm.mpm_step_forward.default, args)


@pytest.mark.parametrize("model", MODELS, ids=IDS)
@pytest.mark.parametrize("dim", [2, 3])
def test_every_model_has_a_gradcheck_case(model, dim):
    inp, kw, Jp = _step_inputs(model, dim)
    keys = ("x", "v", "C", "F", "mu", "lam")

    def f(*leaves):
        d = dict(zip(keys, leaves))
        extra = {} if Jp is None else {"Jp": Jp}
        return torchmpm.mpm_step(d["x"], d["v"], d["C"], d["F"], mass=inp["mass"], volume=inp["volume"],
                                 mu=d["mu"], lam=d["lam"], **extra, **kw)

    leaves = tuple(inp[k].clone().requires_grad_() for k in keys)
    assert torch.autograd.gradcheck(f, leaves, eps=1e-6, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_a_material_value_steps_as_its_name_with_keywords(model):
    inp, kw, Jp = _step_inputs(model, 2)
    extra = {} if Jp is None else {"Jp": Jp}
    args = (inp["x"], inp["v"], inp["C"], inp["F"])
    common = dict(mass=inp["mass"], volume=inp["volume"], mu=inp["mu"], lam=inp["lam"], **extra)
    by_value = torchmpm.mpm_step(*args, **common, **kw)
    kw_named = dict(kw, material=model.name)
    by_name = torchmpm.mpm_step(*args, **common, **_example(model), **kw_named)
    assert all(torch.equal(a, b) for a, b in zip(by_value, by_name))
    by_text = torchmpm.mpm_step(*args, **common, **dict(kw, material=f"{model.name}:" + ",".join(
        f"{k}={v!r}" for k, v in _example(model).items())))
    assert all(torch.equal(a, b) for a, b in zip(by_value, by_text))


@pytest.mark.parametrize("model", [m for m in MODELS if m.params()], ids=[m.name for m in MODELS if m.params()])
def test_a_parameter_given_twice_is_an_error(model):
    inp, kw, Jp = _step_inputs(model, 2)
    name = model.params()[0].name
    with pytest.raises(ValueError, match=f"{name} is given twice"):
        torchmpm.mpm_step(inp["x"], inp["v"], inp["C"], inp["F"], mass=inp["mass"], volume=inp["volume"],
                          mu=inp["mu"], lam=inp["lam"], Jp=Jp, **{name: PARAMS[name][1].example}, **kw)


@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_parse_and_as_material_round_trip(model):
    assert as_material(model.name) == model()
    assert as_material(model.id) == model()
    assert as_material(model) == model()
    text = model.name + "".join(f"{':' if i == 0 else ','}{k}={v!r}" for i, (k, v) in enumerate(_example(model).items()))
    assert parse_material(text) == _value(model)
    assert eval(repr(_value(model)), vars(torchmpm.materials)) == _value(model)


def test_bad_material_values_name_the_argument():
    with pytest.raises(ValueError, match=r"Sand: friction_angle .* must be in \(0, 90\) degrees, got 95"):
        Sand(friction_angle=95)
    with pytest.raises(ValueError, match=r"VonMises: yield_stress .* must be finite and > 0"):
        VonMises(yield_stress=-1.0)
    with pytest.raises(ValueError, match=r"'sand:angle=30': 'angle=30' is not 'param=value' with a parameter of "
                                         r"sand \(friction_angle, viscosity\)"):
        parse_material("sand:angle=30")
    with pytest.raises(ValueError, match="material must be one of"):
        parse_material("goo")
    with pytest.raises(TypeError, match="friction_angle must be a number"):
        Sand(friction_angle="30")


# ---------------------------------------------------------------- a sand robot, end to end

def _sand_rollout(robot):
    sim = torchmpm.Simulator.from_robot(robot, grid=torchmpm.Grid(1 / 32, 32), dt=5e-4, dtype=f64)
    assert sim.materials == ("sand",)
    res = sim.rollout(None, 5)
    assert torch.isfinite(res.state.x).all()
    return sim


def test_a_sand_robot_from_a_mesh():
    trimesh = pytest.importorskip("trimesh")
    from torchmpm.robot import Robot

    mesh = trimesh.creation.box(extents=(0.2, 0.1, 0.1))
    robot = Robot.from_mesh(mesh, 1 / 32, fit=((0.3, 0.2, 0.3), (0.6, 0.35, 0.6)), material=Sand(friction_angle=35))
    assert robot.materials == ("sand",) and torch.all(robot.friction_angle == 35.0)
    # the name form with its parameter as a keyword is refused by the builder (no such keyword), the text
    # form is not
    robot2 = Robot.from_mesh(mesh, 1 / 32, fit=((0.3, 0.2, 0.3), (0.6, 0.35, 0.6)), material="sand:friction_angle=35")
    assert torch.equal(robot2.friction_angle, robot.friction_angle)
    _sand_rollout(robot)


def test_a_sand_robot_from_an_image(tmp_path):
    imageio = pytest.importorskip("imageio")
    from torchmpm.robot import Robot

    img = np.full((20, 30, 3), 255, np.uint8)
    img[5:15, 5:25] = (200, 150, 50)
    path = tmp_path / "block.png"
    imageio.imwrite(path, img)
    robot = Robot.from_image(str(path), 1 / 32, fit=((0.3, 0.2), (0.6, 0.4)), material=Sand(friction_angle=30))
    assert robot.materials == ("sand",) and torch.all(robot.friction_angle == 30.0)
    _sand_rollout(robot)


def test_a_sand_robot_from_the_command_line(tmp_path):
    pytest.importorskip("trimesh")
    import trimesh

    from torchmpm.robot import Robot

    mesh_path = tmp_path / "block.stl"
    trimesh.creation.box(extents=(0.2, 0.1, 0.1)).export(mesh_path)
    out = tmp_path / "sand.npz"
    cmd = [sys.executable, "-m", "torchmpm.robot", "voxelize", str(mesh_path), "--dx", str(1 / 32),
           "--fit", "0.3", "0.2", "0.3", "0.6", "0.35", "0.6", "--material", "sand:friction_angle=33", "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    robot = Robot.load(out)
    assert robot.materials == ("sand",) and torch.all(robot.friction_angle == 33.0)
    _sand_rollout(robot)
    bad = subprocess.run(cmd[:-4] + ["--material", "sand:angle=33", "--out", str(out)], capture_output=True, text=True)
    assert bad.returncode != 0 and "friction_angle" in bad.stderr


def test_a_material_field_carries_a_mixed_scene_into_the_simulator():
    from torchmpm.robot import beds, shapes

    robot = shapes.box([0.3, 0.2], [0.1, 0.1], dx=1 / 32, material=VonMises(yield_stress=20.0)) + \
        beds.sand_bed([0.1, 0.1], [0.9, 0.18], dx=1 / 32, friction_angle=33.0)
    field = robot.material_field
    assert isinstance(field, MaterialField) and set(torchmpm.materials.per_particle.present_models(field.ids)) == \
        {"von_mises", "sand"}
    sim = torchmpm.Simulator(robot.positions, grid=torchmpm.Grid(1 / 32, 32), dt=5e-4, material=field, E=robot.E,
                             nu=robot.nu, density=1.0, volume=robot.particle_volume, dtype=f64)
    kw = sim.plastic_kwargs()  # stored parametrised (log, logit): equal to rounding
    assert torch.allclose(kw["friction_angle"], torch.full_like(kw["friction_angle"], 33.0), rtol=1e-14)
    assert torch.allclose(kw["yield_stress"], torch.full_like(kw["yield_stress"], 20.0), rtol=1e-14)


def test_deprecated_simulator_keywords_warn_and_give_the_same_simulator():
    pos = torch.rand(20, 2, dtype=f64) * 0.2 + 0.4
    elastic = dict(E=100.0, nu=0.3, density=1.0, dtype=f64)
    new = torchmpm.Simulator(pos, grid=torchmpm.Grid(1 / 16, 16), walls=torchmpm.Walls(bound=2, friction=0.5),
                             dt=1e-3, material=Sand(friction_angle=30), **elastic)
    with pytest.warns(DeprecationWarning, match="dx, friction, friction_angle, grid_res are deprecated"):
        old = torchmpm.Simulator(pos, dx=1 / 16, grid_res=16, friction=0.5, bound=2, dt=1e-3, material="sand",
                                 friction_angle=30.0, **elastic)
    assert (old.dx, old.grid_res, old.bound, old.friction) == (new.dx, new.grid_res, new.bound, new.friction)
    assert torch.equal(old.plastic_kwargs()["friction_angle"], new.plastic_kwargs()["friction_angle"])
    with pytest.raises(TypeError, match="give the grid once"), pytest.warns(DeprecationWarning):
        torchmpm.Simulator(pos, grid=torchmpm.Grid(1 / 16, 16), dx=1 / 16, grid_res=16, dt=1e-3, **elastic)
    with pytest.raises(TypeError, match="unexpected keyword argument"):
        torchmpm.Simulator(pos, grid=torchmpm.Grid(1 / 16, 16), dt=1e-3, frictoin=0.5, **elastic)


@pytest.mark.parametrize("name", PLASTIC)
def test_every_plastic_parameter_is_learnable_in_its_interval(name):
    model = as_material(name)
    params = type(model).params()
    if not params:
        pytest.skip(f"{name} has no parameters of its own")
    pos = torch.rand(12, 2, dtype=f64) * 0.2 + 0.4
    sim = torchmpm.Simulator(pos, grid=torchmpm.Grid(1 / 16, 16), dt=1e-4, material=_value(type(model)), E=100.0,
                             nu=0.3, density=1.0, dtype=f64)
    for p in params:
        prm = sim.make_parameter(p.name)
        assert torch.allclose(sim.quantity(p.name), torch.full_like(sim.quantity(p.name), p.example))
        assert prm.requires_grad


@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_a_material_value_carries_its_viscosity_into_the_step(model):
    inp, kw, Jp = _step_inputs(model, 2)
    extra = {} if Jp is None else {"Jp": Jp}
    args = (inp["x"], inp["v"], inp["C"], inp["F"])
    common = dict(mass=inp["mass"], volume=inp["volume"], mu=inp["mu"], lam=inp["lam"], **extra)
    viscous = model(**_example(model), viscosity=0.05)
    by_value = torchmpm.mpm_step(*args, **common, **dict(kw, material=viscous))
    by_keyword = torchmpm.mpm_step(*args, **common, **kw, viscosity=0.05)
    plain = torchmpm.mpm_step(*args, **common, **kw)
    assert all(torch.equal(a, b) for a, b in zip(by_value, by_keyword))
    assert not torch.equal(by_value[1], plain[1])  # the viscosity acts
    with pytest.raises(ValueError, match="viscosity is given twice"):
        torchmpm.mpm_step(*args, **common, **dict(kw, material=viscous), viscosity=0.05)


def test_a_viscous_value_reaches_the_simulator_and_is_refused_by_a_body():
    from torchmpm.robot import shapes

    pos = torch.rand(12, 2, dtype=f64) * 0.2 + 0.4
    sim = torchmpm.Simulator(pos, grid=torchmpm.Grid(1 / 16, 16), dt=1e-4, E=100.0, nu=0.3, density=1.0,
                             material=Sand(friction_angle=30, viscosity=0.1), dtype=f64)
    assert torch.allclose(sim.viscosity_kwargs()["viscosity"], torch.full((12,), 0.1, dtype=f64))
    with pytest.raises(ValueError, match="carries a viscosity, which a body's material ids"):
        shapes.box([0.3, 0.3], [0.1, 0.1], dx=1 / 32, material=Sand(friction_angle=30, viscosity=0.1))
    robot = shapes.box([0.3, 0.3], [0.1, 0.1], dx=1 / 32)
    sim = torchmpm.Simulator.from_robot(robot, grid=torchmpm.Grid(1 / 32, 32), dt=1e-4, dtype=f64,
                                        material=VonMises(yield_stress=20.0, viscosity=0.1))
    assert sim.materials == ("von_mises",) and bool((sim.viscosity_kwargs()["viscosity"] > 0.09).all())
