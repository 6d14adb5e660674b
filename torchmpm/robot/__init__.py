"""Soft robots for torchmpm: particles, materials and actuator groups.

- :class:`Robot` / :class:`ActuatorGroup`: the data and what a step needs from it
  (:meth:`Robot.step_kwargs`, :meth:`Robot.initial_state`,
  :meth:`Robot.actuation_stress`).
- :mod:`.shapes`: :func:`box`, :func:`sphere`, :func:`cylinder` on a particle lattice.
- :mod:`.beds`: passive parts of one material for scenes: :func:`sand_bed`, :func:`fluid_block`,
  :func:`column`, :func:`material_block`; :meth:`Robot.combine` puts a robot on or in them.
- :mod:`.designs`: ready-made :func:`walker2d`, :func:`finger2d`, :func:`crawler3d`,
  :func:`arm2d`, :func:`arm3d`.
- :mod:`.mesh` / :mod:`.image`: :func:`from_mesh` (trimesh; open scans by winding number, with an
  :class:`OpenMeshWarning`) and :func:`from_image` (PNG).
- :mod:`.preview`: a quick PNG scatter of a robot; ``python -m torchmpm.robot`` is the CLI.
"""
import importlib
from typing import Any, List

from .beds import column, fluid_block, material_block, sand_bed
from .designs import DESIGNS, arm2d, arm3d, crawler3d, finger2d, walker2d
from .image import from_image
from .preview import preview_image, save_preview
from .robot import KINDS, ActuatorGroup, Robot, make_group
from .shapes import box, cylinder, sphere

__all__ = ["Robot", "ActuatorGroup", "make_group", "KINDS", "box", "sphere", "cylinder", "walker2d", "finger2d",
           "crawler3d", "arm2d", "arm3d", "DESIGNS", "from_mesh", "from_image", "OpenMeshWarning", "preview_image", "save_preview",
           "sand_bed", "fluid_block", "column", "material_block"]


# The mesh import needs trimesh, and importing trimesh (with SciPy) takes
# about 0.8 s, a third of `import torchmpm`, and starts SciPy's BLAS threads in
# every process, also in those that never load a mesh: the module loads on
# first use of its names.
_FROM_MESH_MODULE = ("from_mesh", "OpenMeshWarning")


def __getattr__(name: str) -> Any:
    if name == "mesh":  # torchmpm.robot.mesh.from_mesh, as when the package imported it
        return importlib.import_module(".mesh", __name__)
    if name in _FROM_MESH_MODULE:
        return getattr(importlib.import_module(".mesh", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> List[str]:
    return sorted(set(globals()) | set(_FROM_MESH_MODULE) | {"mesh"})
