"""Bad material arguments get a clear error naming the argument."""
import pytest
import torch

import torchmpm

STEPS = [torchmpm.mpm_step, torchmpm.reference.mpm_step]


def _call(step, material, N=6, **extra):
    g = torch.Generator().manual_seed(0)
    x = 0.4 + 0.2 * torch.rand(2, N, 2, generator=g, dtype=torch.float64)
    z = torch.zeros(2, N, 2, dtype=torch.float64)
    F = torch.eye(2, dtype=torch.float64).expand(2, N, 2, 2).clone()
    return step(x, z, torch.zeros_like(F), F, mass=1.0, volume=1.0, mu=1.0, lam=1.0, dx=1 / 16, dt=1e-3,
                grid_res=16, gravity=(0.0, -9.8), material=material, **extra)


@pytest.mark.parametrize("step", STEPS)
def test_unknown_material_name(step):
    with pytest.raises(ValueError, match=r"material must be one of \('neo_hookean', .*'von_mises'\).*'clay'"):
        _call(step, "clay")


@pytest.mark.parametrize("step", STEPS)
def test_unknown_material_ids(step):
    with pytest.raises(ValueError, match=r"material has 2 unknown material id\(s\) \(first: 7 at particle 3\)"):
        _call(step, torch.tensor([0, 1, 2, 7, 3, -1]))
    with pytest.raises(ValueError, match=r"material id must be in 0\.\.6"):
        _call(step, 9)
    with pytest.raises(TypeError, match=r"material ids must be an integer tensor, got dtype torch.float32"):
        _call(step, torch.zeros(6))
    with pytest.raises(ValueError, match=r"material ids must have shape \[6\] or \[2, 6\], got \[5\]"):
        _call(step, torch.zeros(5, dtype=torch.long))


@pytest.mark.parametrize("step", STEPS)
def test_snow_needs_Jp(step):
    with pytest.raises(ValueError, match=r"Jp is required where material is 'snow'"):
        _call(step, "snow")
    with pytest.raises(ValueError, match=r"Jp is required where material is 'snow'"):
        _call(step, torch.tensor([0, 0, 4, 0, 0, 0]))
    with pytest.raises(ValueError, match=r"Jp must have shape \[6\] or \[2, 6\]"):
        _call(step, "snow", Jp=torch.ones(5, dtype=torch.float64))


@pytest.mark.parametrize("step", STEPS)
def test_yield_stress(step):
    with pytest.raises(ValueError, match=r"yield_stress is required where material is 'von_mises'"):
        _call(step, "von_mises")
    with pytest.raises(ValueError, match=r"yield_stress must be finite and > 0 for von_mises particles, got 0.0"):
        _call(step, "von_mises", yield_stress=0.0)
    bad = torch.tensor([1.0, 1.0, -2.0, 1.0, 0.0, 1.0], dtype=torch.float64)
    with pytest.raises(ValueError, match=r"yield_stress must be finite and > 0 for von_mises particles; 2 particle\(s\) "
                                         r"are not \(first: -2.0 at particle 2\)"):
        _call(step, "von_mises", yield_stress=bad)
    # only von Mises particles read it
    _call(step, torch.tensor([0, 0, 6, 0, 0, 6]), yield_stress=torch.tensor([0.0, 0, 1, 0, 0, 1], dtype=torch.float64))


@pytest.mark.parametrize("step", STEPS)
@pytest.mark.parametrize("angle", [0.0, 90.0, -10.0, 120.0, float("nan")])
def test_friction_angle_range(step, angle):
    with pytest.raises(ValueError, match=r"friction_angle must be in \(0, 90\) degrees for sand particles"):
        _call(step, "sand", friction_angle=angle)
    with pytest.raises(ValueError, match=r"friction_angle must be in \(0, 90\) degrees for sand particles; 1 particle\(s\) "
                                         r"are not"):
        _call(step, torch.tensor([5, 5, 5, 5, 5, 0]),
              friction_angle=torch.tensor([30.0, 30, 30, 30, angle, 30], dtype=torch.float64))


@pytest.mark.parametrize("step", STEPS)
def test_friction_angle_required(step):
    with pytest.raises(ValueError, match=r"friction_angle is required where material is 'sand': sand's friction "
                                         r"angle phi in degrees, in \(0, 90\) degrees.*Sand\(friction_angle=...\)"):
        _call(step, "sand")


@pytest.mark.parametrize("step", STEPS)
@pytest.mark.parametrize("name,value,match", [("theta_c", 1.0, r"theta_c must be in \[0, 1\)"),
                                              ("theta_s", -0.1, r"theta_s must be finite and >= 0"),
                                              ("xi", float("inf"), r"xi must be finite and >= 0")])
def test_snow_parameters(step, name, value, match):
    with pytest.raises(ValueError, match=match):
        _call(step, "snow", Jp=torch.ones(6, dtype=torch.float64), **{name: value})


@pytest.mark.parametrize("material,extra", [("sand", dict(friction_angle=30.0)),
                                            ("von_mises", dict(yield_stress=1.0)),
                                            ("fluid", {}), ("snow", dict(Jp=torch.ones(6, dtype=torch.float64)))])
def test_finite_check_names_an_inverted_particle(material, extra):
    # Particle 3 is inverted and far from the others (no shared grid node): the
    # step itself does not fail, the opt-in check names it and its model.
    g = torch.Generator().manual_seed(1)
    x = 0.2 + 0.05 * torch.rand(1, 6, 2, generator=g, dtype=torch.float64)
    x[0, 3] = torch.tensor([0.7, 0.7], dtype=torch.float64)
    F = torch.eye(2, dtype=torch.float64).expand(1, 6, 2, 2).clone()
    F[0, 3] = torch.tensor([[1.0, 0.0], [0.0, -0.9]], dtype=torch.float64)
    z = torch.zeros(1, 6, 2, dtype=torch.float64)
    args = (x, z, torch.zeros_like(F), F)
    kw = dict(mass=1.0, volume=1.0, mu=1.0, lam=1.0, dx=1 / 16, dt=1e-3, grid_res=16, gravity=(0.0, -9.8),
              material=material, **extra)
    torchmpm.mpm_step(*args, **kw)  # no check: no error
    torchmpm.set_check_finite(True)
    try:
        with pytest.raises(FloatingPointError, match=rf"1 particle\(s\) have non-finite state or det F <= 0 .*"
                                                     rf"\(first: particle 3 of batch 0, material '{material}'\)"):
            torchmpm.mpm_step(*args, **kw)
        ids = torch.tensor([0, 0, 0, torchmpm.materials.MATERIALS.index(material), 2, 2])
        with pytest.raises(FloatingPointError, match=rf"material '{material}'"):
            torchmpm.mpm_step(*args, **{**kw, "material": ids})
        # an inverted particle is fine where the model allows it (fixed corotated)
        torchmpm.mpm_step(*args, **{**kw, "material": torch.tensor([0, 0, 0, 1, 2, 2])})
    finally:
        torchmpm.set_check_finite(False)


def test_op_refuses_missing_material_inputs():
    x = torch.full((1, 2, 2), 0.5, dtype=torch.float64)
    F = torch.eye(2, dtype=torch.float64).expand(1, 2, 2, 2).contiguous()
    one = torch.ones(1, 2, dtype=torch.float64)
    base = [x, torch.zeros_like(x), torch.zeros_like(F), F, one, one, one, one, None, 1 / 16, 1e-3, [16, 16],
            [0.0, 0.0], 2, 0.0]
    op = torch.ops.torchmpm.mpm_step_forward
    with pytest.raises(RuntimeError, match="material -1 \\(one per particle\\) needs material_id"):
        op(*base, -1)
    with pytest.raises(RuntimeError, match="material 5 needs the plastic parameters"):
        op(*base, 5)
    with pytest.raises(RuntimeError, match="snow \\(material 4\\) needs Jp"):
        op(*base, 4, plastic=torch.zeros(1, 2, 5, dtype=torch.float64))
    with pytest.raises(RuntimeError, match="unknown material id 7"):
        op(*base, 7)
    with pytest.raises(RuntimeError, match="material_id must be an int32 tensor"):
        op(*base, -1, material_id=torch.zeros(1, 2, dtype=torch.int64), plastic=torch.zeros(1, 2, 5, dtype=torch.float64))
