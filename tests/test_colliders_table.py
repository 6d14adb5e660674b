"""The shape table (torchmpm.colliders.SHAPES): every shape has a reference signed distance, an
export mesh lying on it, a test case, and a kernel kind whose packed layout the kernels share."""
import subprocess
import sys
import os

import numpy as np
import pytest
import torch

import torchmpm
from torchmpm import colliders as C
from torchmpm.colliders import base, packing
from torchmpm.viz.export import collider_mesh
from torchmpm.reference.colliders import contact_geometry

from collider_cases import BUILDERS, dims_of, make, pose

CASES = [(s, d) for s in C.SHAPES for d in dims_of(s)]
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_every_shape_has_a_case_and_the_cases_cover_only_the_table():
    assert set(BUILDERS) == set(C.SHAPES)
    assert set(C.SHAPES) == {"half_space", "sphere", "box", "capsule", "height_field", "sdf_grid", "mesh"}
    for name, cls in C.SHAPES.items():
        assert cls.name == name and issubclass(cls, C.Collider)
        assert cls.kind in C.KIND_IDS and C.KIND_IDS[cls.kind] == cls.kind_id


@pytest.mark.parametrize("shape,dim", CASES)
def test_reference_signed_distance_cuts_through_the_cloud(shape, dim):
    """phi changes sign over the particle cloud's box and the normal is unit where phi is finite."""
    c = make(shape, dim, 0.0, pose(dim, moving=False))
    axes = torch.linspace(0.3, 0.6, 9, dtype=torch.float64)
    x = torch.stack(torch.meshgrid(*(axes,) * dim, indexing="ij"), -1).reshape(-1, dim)
    phi, n, vc = contact_geometry(c, x)
    assert phi.shape == (1, x.shape[0]) and n.shape == (1, x.shape[0], dim) and vc.shape == n.shape
    finite = torch.isfinite(phi)
    assert bool((phi[finite] < 0).any()) and bool((phi[finite] > 0).any())
    assert torch.allclose(n[finite].norm(dim=-1), torch.ones(int(finite.sum()), dtype=torch.float64))


@pytest.mark.parametrize("shape,dim", CASES)
def test_export_mesh_lies_on_the_shape(shape, dim):
    """The export mesh, placed by the pose, is the shape's surface (3D) or area (2D) by the reference
    signed distance: |phi| ~ 0 at 3D vertices, phi <= 0 at 2D ones."""
    c = make(shape, dim, 0.0, pose(dim, moving=False))
    v, f = collider_mesh(c)
    assert v.shape[1] == 3 and f.ndim == 2 and f.shape[1] == 3 and len(f) > 0
    assert f.min() >= 0 and f.max() < len(v)
    pts = torch.as_tensor(v[:, :dim], dtype=torch.float64)
    phi = contact_geometry(c, pts)[0][0]
    # A sampled signed distance is exact at its samples only: allow a sample spacing.
    tol = max(c.spacing) if isinstance(c, C.SDFGrid) else 1e-7
    assert bool(torch.isfinite(phi).all())
    if dim == 3:
        assert float(phi.abs().max()) <= tol, float(phi.abs().max())
    else:
        assert float(phi.max()) <= tol, float(phi.max())
        assert bool((phi.abs() <= tol).any())  # the area reaches the boundary


def test_kernel_layout_equals_the_shape_classes():
    if not torchmpm.available():
        pytest.skip("compiled extension unavailable")
    assert list(torch.ops.torchmpm.collider_layout()) == packing.layout_lines()
    lines = packing.layout_lines()
    assert f"row shape {C.FIELD_SHAPE} {C.SHAPE_FIELDS}" in lines
    assert "field capsule radius 3 1" in lines and "field sdf_grid sample_offset 9 1" in lines
    assert C.PACKED_STRIDE == 32 and C.FIELD_SHAPE == 20


def test_a_layout_mismatch_fails_the_extension_load_naming_it(monkeypatch):
    if not torchmpm.available():
        pytest.skip("compiled extension unavailable")
    from torchmpm.ops import extension

    monkeypatch.setattr(C.Capsule, "fields", (("radius", 1), ("half_axis", 3)))
    with pytest.raises(torchmpm.ExtensionError, match=r"collider layout .*'field capsule radius 0 1'"):
        extension.check_collider_layout()
    monkeypatch.undo()
    extension.check_collider_layout()


def test_packed_row_follows_the_class_fields():
    """Each field lands at its offset in the row, zero-padded (a 2D capsule: half_axis [2] + 0, radius)."""
    x = torch.zeros(1, 1, 2, dtype=torch.float64)
    params, _ = C.pack_colliders([C.Capsule([0.1, 0.2], 0.05, position=[0.5, 0.5])], x)
    row = params[0, 0]
    assert row[C.FIELD_KIND] == C.KIND_IDS["capsule"]
    shape = row[C.FIELD_SHAPE:].tolist()
    assert shape == [0.1, 0.2, 0.0, 0.05] + [0.0] * (C.SHAPE_FIELDS - 4)


def test_shapes_of_one_kind_must_agree_and_names_are_unique(monkeypatch):
    monkeypatch.setattr(C.MeshSDF, "fields", (("origin", 3),))
    with pytest.raises(TypeError, match="kind 'sdf_grid'"):
        packing.kernel_kinds()
    monkeypatch.undo()
    with pytest.raises(TypeError, match="shape name 'sphere' of Ball is taken by Sphere"):
        type("Ball", (C.Sphere,), {"name": "sphere"})
    with pytest.raises(TypeError, match="must define kind, kind_id and fields"):
        type("Blob", (C.Collider,), {"name": "blob"})
    assert "blob" not in C.SHAPES


def test_a_new_shape_class_joins_the_table():
    cls = type("Ball2", (C.Sphere,), {"name": "ball2"})
    try:
        assert C.SHAPES["ball2"] is cls and packing.kernel_kinds()["sphere"][0] == 1
    finally:
        base._SHAPE_CLASSES.pop("ball2")
    assert "ball2" not in C.SHAPES


def test_sdf_grid_exports_its_samples_zero_set():
    """2D: the area phi <= 0 of a disc's samples; 3D: a closed surface around the inside."""
    ax = np.linspace(-1.0, 1.0, 21)
    disc = np.linalg.norm(np.stack(np.meshgrid(ax, ax, indexing="ij")), axis=0) - 0.6
    v, f = C.SDFGrid(disc, 0.1, origin=[-1.0, -1.0]).local_mesh()
    t = v[f]
    area = 0.5 * np.abs((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
                        - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0])).sum()
    assert area == pytest.approx(np.pi * 0.36, rel=0.01)
    assert np.linalg.norm(v, axis=1).max() <= 0.6 + 1e-9


@pytest.mark.parametrize("old,new", [("torchmpm.terrain", "torchmpm.colliders.terrain"),
                                     ("torchmpm.collider_motion", "torchmpm.colliders.motion")])
def test_old_modules_are_deprecated_aliases_not_imported_by_torchmpm(old, new):
    code = (f"import warnings, sys\nwarnings.simplefilter('error', DeprecationWarning)\nimport torchmpm\n"
            f"assert {old!r} not in sys.modules\nimport {new} as new\n"
            f"warnings.simplefilter('always')\n"
            f"with warnings.catch_warnings(record=True) as w:\n    import {old} as old\n"
            f"assert any(issubclass(x.category, DeprecationWarning) and {new!r} in str(x.message) for x in w), w\n"
            f"assert all(getattr(old, n) is getattr(new, n) for n in new.__all__)\nprint('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def _imports_anywhere(path: str, package: str) -> set:
    """torchmpm modules a file imports, at module level or inside functions."""
    import ast

    found = set()
    for node in ast.walk(ast.parse(open(path).read())):
        if isinstance(node, ast.ImportFrom):
            base = package
            for _ in range(node.level - 1):
                base = base.rsplit(".", 1)[0]
            target = (base + ("." + node.module if node.module else "")) if node.level else node.module
            found |= {target} | {f"{target}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
    return {m for m in found if m and m.startswith("torchmpm")}


@pytest.mark.parametrize("package", ["colliders", "geometry"])
def test_colliders_and_geometry_never_import_the_robot_package(package):
    root = os.path.join(ROOT, "torchmpm", package)
    for f in sorted(os.listdir(root)):
        if f.endswith(".py"):
            deps = _imports_anywhere(os.path.join(root, f), f"torchmpm.{package}")
            assert not any(d.startswith("torchmpm.robot") for d in deps), (f, deps)
            if package == "geometry":
                assert all(d.startswith("torchmpm.geometry") for d in deps), (f, deps)
