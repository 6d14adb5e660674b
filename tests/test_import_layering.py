"""The import layering of the package, read from the source: every import statement, at module
level or inside a function, with relative imports resolved.

Importing ``torchmpm.a.b`` runs ``torchmpm/a/__init__.py`` first, so an import of a
module in a subpackage also depends on that subpackage's ``__init__`` (the root
``torchmpm``, which imports the whole API, and the importer's own packages are left out).
A function-level import is a dependency like any other: it only moves the cost to
the first call. The graph has no cycles.

Layers, bottom up:

- the shared facts (``physics``, ``actuation``, ``domain``, and the small helpers
  ``observations``, ``progress``) import no other torchmpm module;
- the reference formulas the op wrappers fall back to (``reference.actuation``) import
  no torchmpm module either;
- the op wiring is one package, ``torchmpm.ops``, in two layers: its argument checks
  (``ops.validate``, ``ops.viscosity_arg``, ``ops.field_args``) and build config import only the material
  table, and the reference uses them; its extension loader and op modules
  (``ops.extension``, ``ops.step_op``, ``ops.actuation_op``, ``ops.body_op``) import the reference, never
  the reverse. The whole package imports only what sits below it (the material table,
  the shared facts, ``geometry``, the collider shapes whose kernel layout the loader
  checks, the reference), never the public step, the simulator, robots or pictures;
- the ``Robot`` data class imports only the shared facts and the material table; the
  importers (``robot.mesh``, ``robot.image``, ...) build robots on top of it; the
  simulator takes a robot by duck typing and never imports ``torchmpm.robot``;
- ``torchmpm.viz`` draws states: its colours (``viz.colors``) sit at its bottom and
  import only the material table; nothing below the pictures (the step, the reference,
  the simulator, colliders, materials) imports ``viz``, and no torchmpm module imports
  the deprecated shims ``torchmpm.render`` / ``torchmpm.export``.

``Robot.from_mesh`` / ``from_image`` are not imports but lookups on first use
(``importlib`` in ``robot/robot.py``): the builder modules import ``robot.robot``, which
finds them by name only when called.
"""
import ast
import os

import pytest

ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "torchmpm")


def _modules() -> dict:
    out = {}
    for dirpath, _, files in os.walk(ROOT):
        for f in files:
            if f.endswith(".py"):
                path = os.path.join(dirpath, f)
                name = "torchmpm" + path[len(ROOT):-3].replace(os.sep, ".")
                out[name[:-len(".__init__")] if name.endswith(".__init__") else name] = path
    return out


MODULES = _modules()

# Imports that close a cycle today, each to be removed by restructuring (and then from this list;
# test_known_cycles_are_still_there fails once one no longer closes a cycle):
# Import edges left out of the cycle check; none (every cycle was removed).
KNOWN_CYCLE_IMPORTS: set = set()


def _resolve(node: ast.ImportFrom, package: str) -> str:
    if not node.level:
        return node.module
    base = package
    for _ in range(node.level - 1):
        base = base.rsplit(".", 1)[0]
    return base + ("." + node.module if node.module else "")


def _imported_modules(name: str) -> set:
    """torchmpm modules named by the import statements of ``name`` (anywhere in it), itself and its parents left out."""
    path = MODULES[name]
    package = name if path.endswith("__init__.py") else name.rsplit(".", 1)[0]
    found = set()
    with open(path) as f:
        tree = ast.parse(f.read())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            target = _resolve(node, package)
            subs = {target + "." + a.name for a in node.names if target + "." + a.name in MODULES}
            # `from pkg import name` of a name defined in pkg/__init__ depends on pkg itself.
            found |= subs if len(subs) == len(node.names) else subs | ({target} & set(MODULES))
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name in MODULES}
    return {m for m in found if m != name and not name.startswith(m + ".")}


def _with_packages(name: str, imported: set) -> set:
    """``imported`` and the subpackages an import of each runs first (not the root, not ``name``'s own)."""
    out = set()
    for target in imported:
        parts = target.split(".")
        for k in range(2, len(parts) + 1):
            m = ".".join(parts[:k])
            if m in MODULES and m != name and not name.startswith(m + "."):
                out.add(m)
    return out


IMPORTS = {name: _imported_modules(name) for name in MODULES}
GRAPH = {name: _with_packages(name, {m for m in deps if (name, m) not in KNOWN_CYCLE_IMPORTS})
         for name, deps in IMPORTS.items()}


def _path(graph: dict, start: str, goal: str):
    """A list of modules from ``start`` to ``goal`` along ``graph``'s edges, or None."""
    seen, stack = {start}, [[start]]
    while stack:
        route = stack.pop()
        if route[-1] == goal:
            return route
        for nxt in sorted(graph[route[-1]] - seen):
            seen.add(nxt)
            stack.append(route + [nxt])
    return None


def _find_cycle(graph: dict):
    """One import cycle ``[a, b, ..., a]`` of ``graph``, or None."""
    done, on_stack = set(), []

    def visit(node):
        on_stack.append(node)
        for nxt in sorted(graph[node]):
            if nxt in on_stack:
                return on_stack[on_stack.index(nxt):] + [nxt]
            if nxt not in done:
                cycle = visit(nxt)
                if cycle:
                    return cycle
        on_stack.pop()
        done.add(node)
        return None

    for name in sorted(graph):
        if name not in done:
            cycle = visit(name)
            if cycle:
                return cycle
    return None


def test_the_graph_reads_function_level_and_relative_imports():
    # Seams of the reader itself: a function-level relative import (viz.colliders imports
    # geometry.surface inside surface_points_3d) and a parent package an import runs first.
    assert "torchmpm.geometry.surface" in IMPORTS["torchmpm.viz.colliders"]
    assert "torchmpm.simulator.open_loop" in IMPORTS["torchmpm.simulator.simulator"]
    assert {"torchmpm.reference", "torchmpm.reference.actuation"} <= GRAPH["torchmpm.ops.actuation_op"]
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_module_imports_one_that_imports_it_back():
    cycle = _find_cycle(GRAPH)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


@pytest.mark.parametrize("importer, imported", sorted(KNOWN_CYCLE_IMPORTS))
def test_known_cycles_are_still_there(importer, imported):
    # An allow-listed import that is gone, or no longer closes a cycle, must leave the list.
    assert imported in IMPORTS[importer], f"{importer} no longer imports {imported}: remove it from KNOWN_CYCLE_IMPORTS"
    full = {name: _with_packages(name, deps) for name, deps in IMPORTS.items()}
    back = [_path(full, m, importer) for m in sorted(_with_packages(importer, {imported}))]  # it or its package
    assert any(back), f"{importer} -> {imported} closes no cycle now: remove it from KNOWN_CYCLE_IMPORTS"


@pytest.mark.parametrize("name", ["torchmpm.physics", "torchmpm.actuation", "torchmpm.domain",
                                  "torchmpm.observations", "torchmpm.progress", "torchmpm.reference.actuation"])
def test_shared_facts_are_the_bottom_layer(name):
    assert GRAPH[name] == set(), GRAPH[name]


#: The op wiring's layers (torchmpm/ops/): the argument checks and the build config sit below the
#: reference, which uses the checks; the extension loader and the op modules sit above it.
OP_ARGUMENT_CHECKS = {"torchmpm.ops.validate", "torchmpm.ops.viscosity_arg", "torchmpm.ops.field_args",
                      "torchmpm.ops.build_config"}
OP_MODULES = {"torchmpm.ops.extension", "torchmpm.ops.step_op", "torchmpm.ops.actuation_op",
              "torchmpm.ops.open_loop_op", "torchmpm.ops.body_op"}
#: What the op wiring may import: the layers below it (and its own modules).
BELOW_THE_OP_WIRING = ("torchmpm.materials", "torchmpm.physics", "torchmpm.domain", "torchmpm.actuation",
                       "torchmpm.geometry", "torchmpm.colliders", "torchmpm.reference", "torchmpm.ops")


def _within(name: str, packages) -> bool:
    return any(name == p or name.startswith(p + ".") for p in packages)


def test_the_op_wiring_is_one_package_below_the_step_and_the_simulator():
    ops = {name for name in MODULES if name.startswith("torchmpm.ops.")}
    assert ops == OP_ARGUMENT_CHECKS | OP_MODULES, "a new module of torchmpm.ops: name its layer here"
    assert GRAPH["torchmpm.ops"] == set()  # importing one op module loads no other
    assert GRAPH["torchmpm.ops.build_config"] == set()  # setup.py loads it by path, before torchmpm imports
    for name in ops:
        above = {d for d in GRAPH[name] if not _within(d, BELOW_THE_OP_WIRING)}
        assert not above, (name, above)
    for name in OP_ARGUMENT_CHECKS:  # the reference uses these: they import neither it nor the op modules
        assert not {d for d in GRAPH[name] if _within(d, ("torchmpm.reference",)) or d in OP_MODULES}, name
    for name in ("torchmpm.step", "torchmpm.simulator.simulator"):  # the op wiring's users sit above it
        assert GRAPH[name] & OP_MODULES, name


def test_op_modules_import_the_reference_never_the_reverse():
    ops = OP_MODULES | {"torchmpm.step"}
    assert "torchmpm.reference.actuation" in GRAPH["torchmpm.ops.actuation_op"]
    assert "torchmpm.actuation" not in GRAPH["torchmpm.ops.actuation_op"]
    for name, deps in GRAPH.items():
        if name.startswith("torchmpm.reference"):
            assert not deps & ops, (name, deps & ops)
            assert {d for d in deps if d.startswith("torchmpm.ops.")} <= OP_ARGUMENT_CHECKS, name


def test_robot_data_class_sits_below_its_importers():
    allowed = {"torchmpm.physics", "torchmpm.actuation", "torchmpm.domain",
               "torchmpm.materials",  # the material table and values
               "torchmpm.materials.per_particle"}  # a material per particle and its plastic parameters
    assert GRAPH["torchmpm.robot.robot"] <= allowed, GRAPH["torchmpm.robot.robot"]


def test_simulator_does_not_import_the_robot_package():
    for name, deps in GRAPH.items():
        if name.startswith("torchmpm.simulator"):
            assert not any(d.startswith("torchmpm.robot") for d in deps), (name, deps)


def test_viz_colours_are_its_bottom_and_nothing_below_the_pictures_imports_viz():
    assert GRAPH["torchmpm.viz.colors"] <= {"torchmpm.materials", "torchmpm.viz._arrays"}, GRAPH["torchmpm.viz.colors"]
    below = ("torchmpm.physics", "torchmpm.step", "torchmpm.reference", "torchmpm.simulator", "torchmpm.colliders",
             "torchmpm.materials", "torchmpm.actuation", "torchmpm.ops", "torchmpm._")
    for name, deps in GRAPH.items():
        if name.startswith(below):
            assert not any(d == "torchmpm.viz" or d.startswith("torchmpm.viz.") for d in deps), (name, deps)


def test_no_module_imports_the_deprecated_shims():
    shims = {"torchmpm.render", "torchmpm.export"}
    for name, deps in IMPORTS.items():
        if name not in shims:
            assert not deps & shims, (name, deps & shims)


def test_import_torchmpm_loads_neither_trimesh_nor_scipy_until_a_mesh_is_read():
    # A fresh interpreter: this process has imported trimesh already.
    import subprocess
    import sys
    code = ("import sys, torchmpm, torchmpm.robot as r\n"
            "print(sorted(m for m in ('trimesh', 'scipy') if m in sys.modules))\n"
            "assert 'from_mesh' in dir(r) and r.from_mesh is torchmpm.Robot.from_mesh is r.mesh.from_mesh\n"
            "print(sorted(m for m in ('trimesh',) if m in sys.modules), r.OpenMeshWarning.__module__)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         cwd=os.path.dirname(ROOT))
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:2] == ["[]", "['trimesh'] torchmpm.geometry.solid"], out.stdout
