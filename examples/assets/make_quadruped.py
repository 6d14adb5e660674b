"""Write a small multi-part quadruped mesh (GLB): a body box and four leg boxes named ``leg_*``.

Built with trimesh from boxes (nothing is downloaded). Each part is its own
named scene node, so ``Robot.from_mesh(path, groups=re.compile("^leg_"))``
makes the four legs actuator groups and leaves the body passive.

Coordinates are world units with y up (the simulator's vertical axis): the
legs stand on ``y = 0``, the body sits on them.

Run: ``python examples/assets/make_quadruped.py [OUT.glb]`` (default
``quadruped.glb`` next to this script).
"""
from __future__ import annotations

import os
import sys

import numpy as np
import trimesh

BODY = (0.30, 0.08, 0.16)  # x (forward), y (up), z (sideways) extents
LEG = (0.06, 0.08, 0.06)
LEGS = {"leg_front_left": (1, 1), "leg_front_right": (1, -1), "leg_back_left": (-1, 1), "leg_back_right": (-1, -1)}


def quadruped_scene() -> trimesh.Scene:
    """The body box over four leg boxes, as a trimesh Scene of five named nodes."""
    scene = trimesh.Scene()
    lx, ly, lz = LEG
    bx, by, bz = BODY
    body = trimesh.creation.box(extents=BODY)
    body.apply_translation((0.0, ly + by / 2, 0.0))
    scene.add_geometry(body, node_name="body", geom_name="body")
    for name, (sx, sz) in LEGS.items():
        leg = trimesh.creation.box(extents=LEG)
        leg.apply_translation((sx * (bx - lx) / 2, ly / 2, sz * (bz - lz) / 2))
        scene.add_geometry(leg, node_name=name, geom_name=name)
    return scene


def write(path: str) -> str:
    """Export the quadruped to ``path`` (the format follows the extension: .glb, .obj, .ply...)."""
    parent = os.path.dirname(os.path.abspath(path))
    os.makedirs(parent, exist_ok=True)
    quadruped_scene().export(path)
    return path


if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                             "quadruped.glb")
    write(out)
    scene = trimesh.load(out)
    print(f"wrote {out}: parts {sorted(scene.graph.nodes_geometry)}, "
          f"bounds {np.round(scene.bounds, 3).tolist()}")
