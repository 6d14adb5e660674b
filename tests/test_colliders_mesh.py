"""Mesh obstacles (MeshSDF) from scans: a surface with holes gets the inside test of
Robot.from_mesh (generalised winding number, OpenMeshWarning, strict=), and fit= places it in a
box of the world."""
import warnings

import numpy as np
import pytest
import torch

import torchmpm
from torchmpm import colliders as C
from torchmpm.viz.export import collider_mesh
from torchmpm.geometry.solid import OpenMeshWarning
from torchmpm.reference.colliders import contact_geometry

from helpers import random_inputs, step_kwargs

trimesh = pytest.importorskip("trimesh")
D64 = torch.float64
RADIUS = 0.12


def scan_sphere():
    """An icosphere and the same surface with four patches of faces around vertices removed (a scan)."""
    closed = trimesh.creation.icosphere(subdivisions=3, radius=RADIUS)
    drop = np.zeros(len(closed.faces), bool)
    for d in ((1, 0.2, 0.1), (-0.3, 1, 0.2), (0.1, -0.4, -1), (-1, -0.5, 0.3)):
        vertex = np.argmax(closed.vertices @ (np.array(d) / np.linalg.norm(d)))
        drop |= np.isin(closed.faces, [vertex]).any(1)
    return closed, trimesh.Trimesh(closed.vertices, closed.faces[~drop], process=False)


def _scan_sdf(**kw):
    with pytest.warns(OpenMeshWarning, match=r"not watertight: .* open edges around 4 holes"):
        return C.MeshSDF(scan_sphere()[1], **kw)


def test_scan_obstacle_warns_and_has_the_closed_surface_sign():
    closed, holey = scan_sphere()
    assert not holey.is_watertight
    scan = _scan_sdf(resolution=20)
    full = C.MeshSDF(closed, resolution=20)
    assert scan.values.shape == full.values.shape and scan.origin == full.origin
    v = scan.values.numpy()
    centre = tuple(s // 2 for s in v.shape)
    assert v[centre] < -0.8 * RADIUS  # deep inside at the centre
    assert (v[0, 0, 0] > 0) and (v[-1, -1, -1] > 0) and (v[0, -1, 0] > 0)  # corners outside
    # The sign is the closed sphere's except next to the holes (where the distance is to the rim).
    agree = np.sign(v) == np.sign(full.values.numpy())
    assert agree.mean() > 0.99
    centres = np.stack(np.nonzero(~agree), 1) * scan.spacing[0] + np.array(scan.origin)
    assert (np.linalg.norm(centres, axis=1) > 0.8 * RADIUS).all()  # disagreements only near the surface


def test_scan_obstacle_strict_refuses():
    with pytest.raises(ValueError, match=r"not watertight: .* open edges around 4 holes .*strict=True"):
        C.MeshSDF(scan_sphere()[1], strict=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        C.MeshSDF(scan_sphere()[0], strict=True, resolution=10)  # closed: no warning, no error


def test_scan_obstacle_from_a_file_names_it(tmp_path):
    path = tmp_path / "scan.obj"
    scan_sphere()[1].export(path)
    with pytest.warns(OpenMeshWarning, match=r"MeshSDF mesh '.*scan.obj' is not watertight"):
        m = C.MeshSDF(str(path), resolution=12)
    assert m.values.min() < 0 < m.values.max()


def test_fit_places_the_scan_in_the_world_box():
    lower, upper = np.array([0.2, 0.1, 0.3]), np.array([0.5, 0.6, 0.5])
    m = _scan_sdf(resolution=16, fit=(lower, upper), friction=0.5)
    v, _ = collider_mesh(m)
    lo, hi = v.min(0), v.max(0)
    assert np.allclose(lo, lower, atol=1e-9)
    assert (hi <= upper + 1e-9).all() and np.isclose(hi - lo, upper - lower).any()  # the largest that fits
    assert np.allclose(m.t.numpy(), 0.5 * (lo + hi))  # the frame is centred on the fitted mesh
    # the sampled distance went with it: negative at the box's centre of the mesh, positive outside
    phi = contact_geometry(m, torch.tensor(np.array([0.5 * (lo + hi), upper + 0.05]), dtype=D64))[0][0]
    assert phi[0] < -0.5 * (hi - lo).min() / 2 and phi[1] > 0
    with pytest.raises(ValueError, match="fit places the mesh .* give either fit or position"):
        C.MeshSDF(scan_sphere()[0], fit=(lower, upper), position=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="upper > lower"):
        C.MeshSDF(scan_sphere()[0], fit=(upper, lower))


def test_scan_obstacle_collides_in_a_step():
    """Particles falling onto the scan are stopped by it, the kernels agreeing with the reference."""
    m = _scan_sdf(resolution=16, position=[0.45, 0.4, 0.45], friction=0.5)
    inp = random_inputs(3, B=1, N=80, lo=0.35, hi=0.55, seed=3)
    v0 = torch.zeros_like(inp["v"])
    v0[..., 1] = -1.0
    kw = step_kwargs(3, grid=12, bound=2)
    args = (inp["x"], v0, inp["C"], inp["F"])
    params = dict(mass=inp["mass"], volume=inp["volume"], mu=inp["mu"], lam=inp["lam"])
    free = torchmpm.reference.mpm_step(*args, **params, **kw)[1]
    want = torchmpm.reference.mpm_step(*args, **params, colliders=m, **kw)[1]
    assert float(want[..., 1].mean()) > float(free[..., 1].mean()) + 0.1  # the obstacle holds them up
    if torchmpm.available():
        got = torchmpm.mpm_step(*args, **params, colliders=m, **kw)[1]
        assert torch.allclose(got, want, atol=1e-12, rtol=0)
