"""The wall friction projection (docs/physics.md step 6, supplement eqs 102-116) in each
branch, against hand-computed values.

Reference: ``torchmpm.reference.friction_project`` / ``apply_boundary``. Kernel:
``friction_project`` / ``friction_project_vjp`` / ``apply_boundary`` in
``csrc/include/torchmpm/boundary.h``, through the op: a particle at rest
relative to the grid whose whole stencil lies in the wall layer comes out with
the projected velocity (single_particle.py), and d v' / d v is the projection's
Jacobian.
"""
import math

import pytest
import torch

import torchmpm
from single_particle import GRID, MID, STEPS, position, step_one

INF = float("inf")
BOUND = 4  # the stencil of a particle at node 2 (nodes 1-3) or 13 (12-14) lies in the wall

# (name, v, wall axis, wall side (+1: lower wall, normal +e_axis), c, projected v, d v* / d v or None).
# Lower floor n = +e_1 unless noted; v_t is v without its axis component.
CASES = [
    # l_n = 0.5 > 0: moving away, left alone whatever c
    ("separating", (0.3, 0.5), 1, +1, 0.5, (0.3, 0.5), ((1, 0), (0, 1))),
    ("separating_sticky", (0.3, 0.5), 1, +1, INF, (0.3, 0.5), ((1, 0), (0, 1))),
    # l_n = -0.5, c = 0: only the normal component is removed
    ("frictionless", (0.3, -0.5), 1, +1, 0.0, (0.3, 0.0), ((1, 0), (0, 0))),
    # l_n = -1, |v_t| = 2 > c |l_n| = 0.5: kinetic, l_t* = 2 - 0.5 (v*_x = v_x + c v_y for v_x > 0)
    ("kinetic", (2.0, -1.0), 1, +1, 0.5, (1.5, 0.0), ((1, 0.5), (0, 0))),
    # |v_t| = 0.2 < c |l_n| = 0.5: static friction, tangential zeroed
    ("static", (0.2, -1.0), 1, +1, 0.5, (0.0, 0.0), ((0, 0), (0, 0))),
    # sticky and moving in: everything zeroed
    ("sticky", (2.0, -1.0), 1, +1, INF, (0.0, 0.0), ((0, 0), (0, 0))),
    # upper wall of axis 0, n = -e_0: l_n = -1, |v_t| = 2, kinetic (v*_y = v_y - c v_x for v_y > 0)
    ("kinetic_upper_wall", (1.0, 2.0), 0, -1, 0.5, (0.0, 1.5), ((0, 0), (-0.5, 1))),
    # 3D, floor: l_n = -1, v_t = (3, 0, 4), |v_t| = 5, l_t* = 4.5: v_t scaled by 0.9
    ("kinetic_3d", (3.0, -1.0, 4.0), 1, +1, 0.5, (2.7, 0.0, 3.6), None),
    ("static_3d", (0.3, -1.0, 0.4), 1, +1, 0.6, (0.0, 0.0, 0.0), None),
    ("frictionless_3d", (0.3, -1.0, 0.4), 1, +1, 0.0, (0.3, 0.0, 0.4), None),
]
IDS = [c[0] for c in CASES]


def _normal(dim, axis, side):
    n = torch.zeros(dim, dtype=torch.float64)
    n[axis] = side
    return n


@pytest.mark.parametrize("name,v,axis,side,c,want,jac", CASES, ids=IDS)
def test_reference_projection(name, v, axis, side, c, want, jac):
    vt = torch.tensor(v, dtype=torch.float64, requires_grad=True)
    out = torchmpm.reference.friction_project(vt, _normal(len(v), axis, side), c)
    torch.testing.assert_close(out, torch.tensor(want, dtype=torch.float64), rtol=0, atol=1e-15)
    if jac is not None:
        J = torch.autograd.functional.jacobian(
            lambda u: torchmpm.reference.friction_project(u, _normal(len(v), axis, side), c), vt.detach())
        torch.testing.assert_close(J, torch.tensor(jac, dtype=torch.float64), rtol=0, atol=1e-15)


def _in_wall(dim, axis, side):
    cells = [MID] * dim
    cells[axis] = 2.0 if side > 0 else GRID - 3.0
    return position(cells)


@pytest.mark.parametrize("name,v,axis,side,c,want,jac", CASES, ids=IDS)
def test_kernel_projection(name, v, axis, side, c, want, jac):
    dim = len(v)
    x = _in_wall(dim, axis, side)
    v0 = torch.tensor(v, dtype=torch.float64, requires_grad=True)
    _, v1, C1, _ = step_one(torchmpm.mpm_step, x, v0, bound=BOUND, friction=c)
    torch.testing.assert_close(v1, torch.tensor(want, dtype=torch.float64), rtol=0, atol=1e-15)
    # every stencil node got the same projected velocity: no affine part
    torch.testing.assert_close(C1, torch.zeros_like(C1), rtol=0, atol=1e-13)
    # d v' / d v through the kernel's VJP, row by row, against the hand Jacobian or
    # autograd through the reference formula
    if jac is None:
        jac = torch.autograd.functional.jacobian(
            lambda u: torchmpm.reference.friction_project(u, _normal(dim, axis, side), c), v0.detach())
    J = torch.stack([torch.autograd.grad(v1[a], v0, retain_graph=True)[0] for a in range(dim)])
    torch.testing.assert_close(J, torch.as_tensor(jac, dtype=torch.float64), rtol=0, atol=1e-13)


# A corner: the walls of axis 0 then of axis 1 (docs/physics.md: axes in order 0..dim-1).
# v = (-1, -2, 1), c = 0.4. Axis 0 (n = e_0): l_n = -1, v_t = (0, -2, 1), |v_t| = sqrt 5,
# v <- k (0, -2, 1) with k = 1 - 0.4 / sqrt 5. Axis 1 (n = e_1): l_n = -2k, v_t = (0, 0, k),
# v <- (0, 0, k - 0.4 * 2k) = (0, 0, 0.2 k). The other order would give
# (0, 0, 0.6 (1 - 0.8 / sqrt 2)).
CORNER_V = (-1.0, -2.0, 1.0)
CORNER_C = 0.4
CORNER_IN_ORDER = (0.0, 0.0, 0.2 * (1 - 0.4 / math.sqrt(5)))
CORNER_REVERSED = (0.0, 0.0, 0.6 * (1 - 0.8 / math.sqrt(2)))


def test_hand_corner_values_differ_by_order():
    assert abs(CORNER_IN_ORDER[2] - CORNER_REVERSED[2]) > 0.05


def test_reference_corner_walls_in_order():
    res = (6, 6, 6)
    v = torch.tensor(CORNER_V, dtype=torch.float64).expand(1, *res, 3).clone()
    out = torchmpm.reference.apply_boundary(v, res, 2, CORNER_C)
    want = torch.tensor(CORNER_IN_ORDER, dtype=torch.float64)
    for node in ((0, 0, 3), (1, 1, 2), (0, 1, 2)):  # inside the walls of axes 0 and 1, not of axis 2
        torch.testing.assert_close(out[(0, *node)], want, rtol=0, atol=1e-15)
    # a node in the axis-0 wall only: one projection, v = k (0, -2, 1)
    k = 1 - CORNER_C / math.sqrt(5)
    torch.testing.assert_close(out[0, 0, 3, 3], torch.tensor((0.0, -2 * k, k), dtype=torch.float64), rtol=0,
                               atol=1e-15)
    torch.testing.assert_close(out[0, 3, 3, 3], v[0, 3, 3, 3], rtol=0, atol=0)  # no wall


@pytest.mark.parametrize("step", ["kernel", "reference"])
def test_step_corner_walls_in_order(step):
    x = position((2.0, 2.0, MID))
    _, v1, _, _ = step_one(STEPS[step], x, torch.tensor(CORNER_V, dtype=torch.float64), bound=BOUND,
                           friction=CORNER_C)
    torch.testing.assert_close(v1, torch.tensor(CORNER_IN_ORDER, dtype=torch.float64), rtol=0, atol=1e-15)


@pytest.mark.parametrize("step", ["kernel", "reference"])
@pytest.mark.parametrize("dim", [2, 3])
def test_particle_into_frictionless_wall_loses_its_normal_velocity(step, dim):
    # At node 2 with bound 4 the whole stencil (nodes 1-3) lies in the floor layer.
    v = torch.tensor((0.7, -1.5, 0.25)[:dim], dtype=torch.float64)
    _, v1, _, _ = step_one(STEPS[step], _in_wall(dim, 1, +1), v, bound=BOUND, friction=0.0)
    assert v1[1] == 0.0  # exactly: v_t has no normal component and max(l_n, 0) = 0
    want = v.clone()
    want[1] = 0.0
    torch.testing.assert_close(v1, want, rtol=0, atol=1e-15)
