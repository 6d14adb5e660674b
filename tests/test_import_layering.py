"""The import layering of the package, read from the source (module-level imports).

Layers, bottom up: the shared facts (``physics``, ``actuation``, ``domain``, and the
small helpers ``observations``, ``progress``) import no other torchmpm module; the
``Robot`` data class imports only those; the importers (``robot.mesh``,
``robot.image``, ...) build robots on top of it; the simulator takes a robot by
duck typing and never imports ``torchmpm.robot``. ``Robot.from_mesh`` /
``from_image`` reach their importers by a lookup on first use, not by an import
at module level, so no module imports one that imports it back.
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


def _module_level_imports(name: str) -> set:
    """torchmpm modules that ``name`` imports at module level (parents, always imported first, left out)."""
    path = MODULES[name]
    package = name if path.endswith("__init__.py") else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.parse(open(path).read()).body:
        if isinstance(node, ast.ImportFrom):
            base = package
            for _ in range(node.level - 1):
                base = base.rsplit(".", 1)[0]
            target = (base + ("." + node.module if node.module else "")) if node.level else node.module
            subs = {target + "." + a.name for a in node.names if target + "." + a.name in MODULES}
            found |= subs if len(subs) == len(node.names) else subs | ({target} & set(MODULES))
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name in MODULES}
    return {m for m in found if m != name and not name.startswith(m + ".")}


GRAPH = {name: _module_level_imports(name) for name in MODULES}


def test_no_module_imports_one_that_imports_it_back():
    def visit(node, stack):
        for nxt in GRAPH[node]:
            assert nxt not in stack, "import cycle: " + " -> ".join(stack[stack.index(nxt):] + [nxt])
            if nxt not in done:
                visit(nxt, stack + [nxt])
        done.add(node)

    done = set()
    for name in GRAPH:
        visit(name, [name])


@pytest.mark.parametrize("name", ["torchmpm.physics", "torchmpm.actuation", "torchmpm.domain",
                                  "torchmpm.observations", "torchmpm.progress"])
def test_shared_facts_are_the_bottom_layer(name):
    assert GRAPH[name] == set(), GRAPH[name]


def test_robot_data_class_sits_below_its_importers():
    allowed = {"torchmpm.physics", "torchmpm.actuation", "torchmpm.domain", "torchmpm.materials",
               "torchmpm.reference.materials",  # the material table (moving to torchmpm.materials)
               "torchmpm.particle_materials"}  # a material per particle and its plastic parameters
    assert GRAPH["torchmpm.robot.robot"] <= allowed, GRAPH["torchmpm.robot.robot"]


def test_simulator_does_not_import_the_robot_package():
    for name, deps in GRAPH.items():
        if name.startswith("torchmpm.simulator"):
            assert not any(d.startswith("torchmpm.robot") for d in deps), (name, deps)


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
