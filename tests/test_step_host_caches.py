"""What the step keeps between calls to save host time is never stale: a static collider's packed row is
made once and a new pose gets its own; a plastic parameter given as a number is checked and broadcast
once per value and size, a bad number is refused at every call, and other values and sizes get their own
tensors."""
from __future__ import annotations

import pytest
import torch

from torchmpm.colliders import HalfSpace, Sphere
from torchmpm.colliders.packing import pack_colliders
from torchmpm.materials.step_args import normalize_materials
from torchmpm.ops.validate import per_particle


def test_static_collider_row_is_made_once_and_a_new_pose_gets_its_own():
    x = torch.rand(1, 5, 2, dtype=torch.float64)
    ball = Sphere(0.1, position=[0.5, 0.5])
    a, _ = pack_colliders([ball], x)
    b, _ = pack_colliders([ball], x)
    assert torch.equal(a, b)
    moved = ball.with_pose(position=[0.25, 0.75])
    c, _ = pack_colliders([moved], x)
    assert not torch.equal(a, c)
    fresh, _ = pack_colliders([Sphere(0.1, position=[0.25, 0.75])], x)
    assert torch.equal(c, fresh)
    assert torch.equal(pack_colliders([ball], x)[0], a)  # the original keeps its own row
    # Another dtype: its own row, of that dtype.
    assert pack_colliders([ball], x.float())[0].dtype == torch.float32


def test_a_collider_with_a_tensor_pose_is_packed_from_its_current_values():
    x = torch.rand(1, 5, 2, dtype=torch.float64)
    pos = torch.tensor([0.5, 0.5], dtype=torch.float64, requires_grad=True)
    ball = Sphere(0.1, position=pos)
    rows, _ = pack_colliders([ball], x)
    grad, = torch.autograd.grad(rows.sum(), pos)
    assert torch.equal(grad, torch.ones(2, dtype=torch.float64))  # t enters the row once per component
    with torch.no_grad():
        pos += 0.1
    again, _ = pack_colliders([ball], x)
    assert not torch.equal(rows.detach(), again.detach())


def test_number_plastic_parameters_are_checked_at_every_call_and_sized_per_call():
    x = torch.rand(2, 7, 2, dtype=torch.float64)
    args = normalize_materials("von_mises", x, per_particle, yield_stress=3.0)
    assert args.yield_stress.shape == (2, 7) and bool((args.yield_stress == 3.0).all())
    assert normalize_materials("von_mises", x, per_particle, yield_stress=4.0).yield_stress[0, 0] == 4.0
    for _ in range(2):
        with pytest.raises(ValueError, match="yield_stress must be"):
            normalize_materials("von_mises", x, per_particle, yield_stress=-1.0)
    y = torch.rand(3, 11, 2, dtype=torch.float32)
    other = normalize_materials("von_mises", y, per_particle, yield_stress=3.0).yield_stress
    assert other.shape == (3, 11) and other.dtype == torch.float32


def test_half_space_walls_in_a_loop_give_the_step_of_fresh_colliders():
    import torchmpm

    x = torch.rand(1, 40, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 0.1 + 0.42
    v = torch.zeros_like(x)
    v[..., 1] = -1.0
    C = torch.zeros(1, 40, 2, 2, dtype=torch.float64)
    F = torch.eye(2, dtype=torch.float64).expand(1, 40, 2, 2).contiguous()
    kw = dict(mass=1e-3, volume=1e-3, mu=10.0, lam=10.0, dx=1 / 32, dt=1e-3, grid_res=32, gravity=(0.0, -9.8))
    floor = HalfSpace((0.0, 1.0), position=(0.0, 0.4), friction=0.5)
    kept, fresh, free = (x, v, C, F), (x, v, C, F), (x, v, C, F)
    for _ in range(80):
        kept = torchmpm.mpm_step(*kept, **kw, colliders=[floor])
        fresh = torchmpm.mpm_step(*fresh, **kw, colliders=[HalfSpace((0.0, 1.0), position=(0.0, 0.4), friction=0.5)])
        free = torchmpm.mpm_step(*free, **kw)
    assert all(torch.equal(a, b) for a, b in zip(kept, fresh))
    assert float(free[0][0, :, 1].min()) < 0.36 < 0.39 < float(kept[0][0, :, 1].min())  # the floor acted


def test_plastic_stack_is_kept_while_its_parameters_are_unchanged_and_remade_after_a_change():
    x = torch.rand(1, 9, 3, dtype=torch.float64)
    angle = torch.full((9,), 30.0, dtype=torch.float64)
    first = normalize_materials("sand", x, per_particle, friction_angle=angle).plastic(x)
    again = normalize_materials("sand", x, per_particle, friction_angle=angle).plastic(x)
    assert again is first
    with torch.no_grad():
        angle[3] = 35.0  # in place: a new version, so a new stack
    changed = normalize_materials("sand", x, per_particle, friction_angle=angle).plastic(x)
    assert changed is not first and float(changed[0, 3].max()) == 35.0
    learnable = angle.clone().requires_grad_()
    stacked = normalize_materials("sand", x, per_particle, friction_angle=learnable).plastic(x)
    grad, = torch.autograd.grad(stacked.sum(), learnable)  # made anew, in this call's graph
    assert torch.equal(grad, torch.ones(9, dtype=torch.float64))
