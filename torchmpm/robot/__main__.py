"""Command line: ``python -m torchmpm.robot {voxelize,design,info} ...``.

- ``voxelize FILE --dx DX``: a mesh (3D) or an image (2D) to particles.
- ``design NAME``: one of the ready-made robots (walker2d, crawler3d, ...).
- ``info FILE.npz``: summarise a saved robot.

Each prints the particle count and per-group counts and can write the robot
(``--out robot.npz``) and a PNG scatter (``--preview robot.png``).
"""
from __future__ import annotations

import argparse
import os
import sys
import warnings
from typing import List, Optional

from ._groups import group_rule
from .designs import DESIGNS
from .image import from_image
from .mesh import IMAGE_SUFFIXES, OpenMeshWarning, from_mesh
from .preview import save_preview
from ..materials import parse_material
from .robot import KINDS, MATERIALS, Robot


def _groups_arg(mode: str, is_image: bool):
    """``--groups``: the words of ``from_mesh(groups=...)`` (:func:`._groups.group_rule`), plus auto, none and K."""
    if mode == "none":
        return None
    if mode == "auto":
        return "colors" if is_image else "auto"
    if mode.isdigit():
        return int(mode)
    rule = group_rule(mode)
    if rule in ("parts", "colors") or not isinstance(rule, str):
        return rule
    raise ValueError(f"--groups must be auto, none, parts, colors, kmeans:K (or K) or regex:PATTERN, got {mode!r}")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m torchmpm.robot", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)

    def outputs(q):
        q.add_argument("--out", help="write the robot to this .npz file")
        q.add_argument("--preview", help="write a PNG scatter of the particles")
        q.add_argument("--preview-size", type=int, default=512, help="preview panel size in pixels")

    v = sub.add_parser("voxelize", help="fill a mesh (3D) or an image (2D) with particles")
    v.add_argument("file", help="mesh file (glb, obj, stl, ply, ...) or image (png, ...)")
    v.add_argument("--dx", type=float, required=True, help="grid spacing")
    v.add_argument("--ppc", type=int, default=2, help="particles per cell per axis (default 2)")
    v.add_argument("--jitter", type=float, default=0.0, help="random offset, fraction of the lattice spacing")
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--groups", default="auto",
                   help="auto (mesh: parts if several, else none; image: colors), none, parts, colors, "
                        "kmeans:K (or just K) or regex:PATTERN (parts whose name matches); the words of "
                        "Robot.from_mesh(groups=...)")
    v.add_argument("--kind", default="uniaxial", choices=KINDS, help="actuator kind of the groups")
    v.add_argument("--fiber", type=float, nargs="+", metavar="F",
                   help="fibre direction of the groups, 2 or 3 numbers (default: each group's principal axis)")
    v.add_argument("--scale", type=float, default=1.0, help="mesh units -> world units (0.001 for millimetres)")
    v.add_argument("--lower", type=float, nargs="+", metavar="X",
                   help="move the object's lower corner (its bounding box's, for an image its non-background "
                        "pixels') here")
    v.add_argument("--fit", type=float, nargs="+", metavar="X",
                   help="LOWER... UPPER... (4 numbers for an image, 6 for a mesh): scale the object, aspect "
                        "ratio kept, to the largest size that fits this box, lower corner at LOWER; replaces "
                        "--scale/--lower and an image's --pixel-size/--width")
    v.add_argument("--strict", action="store_true",
                   help="refuse a mesh that is not watertight instead of filling it by winding number")
    v.add_argument("--pixel-size", type=float, help="image: world size of one pixel")
    v.add_argument("--width", type=float, help="image: world width of the whole image")
    v.add_argument("--material", default=parse_material("neo_hookean"), type=_material_arg, metavar="NAME[:P=V,...]",
                   help=f"the model of every particle, one of {', '.join(MATERIALS)}, with its parameters "
                        f"after a colon, e.g. sand:friction_angle=30 or von_mises:yield_stress=50 "
                        f"(default neo_hookean)")
    v.add_argument("--E", type=float, default=1000.0, help="Young's modulus")
    v.add_argument("--nu", type=float, default=0.3, help="Poisson's ratio")
    v.add_argument("--density", type=float, default=1.0)
    v.add_argument("--max-particles", type=int, default=5_000_000)
    outputs(v)

    d = sub.add_parser("design", help="build a ready-made robot")
    d.add_argument("name", choices=sorted(DESIGNS))
    d.add_argument("--dx", type=float, help="grid spacing (default: the design's)")
    d.add_argument("--ppc", type=int, help="particles per cell per axis (default: the design's)")
    outputs(d)

    i = sub.add_parser("info", help="summarise a saved robot (.npz)")
    i.add_argument("file")
    outputs(i)
    return p


def _material_arg(text: str):
    try:
        return parse_material(text)
    except (ValueError, TypeError) as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _fit_arg(values: Optional[List[float]], dim: int):
    if values is None:
        return None
    if len(values) != 2 * dim:
        raise ValueError(f"--fit takes {2 * dim} numbers for a {dim}D object (lower corner, then upper corner), "
                         f"got {len(values)}: {values}")
    return values[:dim], values[dim:]


def _voxelize(a: argparse.Namespace) -> Robot:
    is_image = os.path.splitext(a.file.lower())[1] in IMAGE_SUFFIXES
    groups = _groups_arg(a.groups, is_image)
    common = dict(particles_per_cell=a.ppc, jitter=a.jitter, seed=a.seed, kind=a.kind, fiber=a.fiber,
                  material=a.material, E=a.E, nu=a.nu, density=a.density, max_particles=a.max_particles)
    if is_image:
        if groups not in (None, "colors"):
            raise ValueError(f"--groups {a.groups} is for meshes; images take colors or none")
        if a.scale != 1.0 or a.strict:
            raise ValueError("--scale and --strict are for meshes; size an image with --pixel-size, --width or --fit")
        if a.pixel_size is None and a.width is None and a.fit is None:
            raise ValueError("images need --pixel-size, --width (world size of a pixel or of the image) or --fit")
        return from_image(a.file, a.dx, pixel_size=a.pixel_size, width=a.width, lower=a.lower,
                          fit=_fit_arg(a.fit, 2), colors=None if groups == "colors" else "passive", **common)
    if a.pixel_size is not None or a.width is not None:
        raise ValueError("--pixel-size and --width are for images; size a mesh with --scale or --fit")
    if groups == "auto":
        from .mesh import load_parts
        groups = "parts" if len(load_parts(a.file, a.scale)) > 1 else None
    return from_mesh(a.file, a.dx, groups=groups, scale=a.scale, lower=a.lower, fit=_fit_arg(a.fit, 3),
                     strict=a.strict, **common)


def _placement_warnings(robot: Robot) -> List[str]:
    """What a robot written with the defaults would silently get wrong: outside the unit box, no actuators."""
    out = []
    lo, hi = robot.bounding_box()
    if bool((lo < 0).any()) or bool((hi > 1).any()):
        fmt = lambda t: "(" + ", ".join(f"{float(v):.4g}" for v in t) + ")"  # noqa: E731
        n = robot.dim
        corner = " ".join("XYZ"[:n])
        out.append(f"the robot's bounding box {fmt(lo)} .. {fmt(hi)} is not inside the unit box [0, 1]^{n}, the "
                   f"domain of a grid with dx * grid_res = 1 (the simulator refuses particles outside its grid); "
                   f"place it with --lower {corner} or --fit {corner.replace(' ', '0 ')}0 "
                   f"{corner.replace(' ', '1 ')}1")
    if robot.n_groups == 0:
        out.append(f"the robot has no actuator groups: all {robot.n_particles} particles are passive; "
                   f"--groups kmeans:K splits it into K actuators (or parts, colors, regex:PATTERN)")
    return out


def main(argv: Optional[List[str]] = None) -> int:
    """Run the CLI; returns the exit status (0 ok, 1 bad input)."""
    a = _parser().parse_args(argv)
    try:
        if a.command == "voxelize":
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", OpenMeshWarning)
                robot = _voxelize(a)
            for w in caught:
                print(f"warning: {w.message}", file=sys.stderr)
            for text in _placement_warnings(robot):
                print(f"warning: {text}", file=sys.stderr)
        elif a.command == "design":
            kw = {}
            if a.dx is not None:
                kw["dx"] = a.dx
            if a.ppc is not None:
                kw["particles_per_cell"] = a.ppc
            robot = DESIGNS[a.name](**kw)
        else:
            robot = Robot.load(a.file)
        print(robot.summary())
        if a.out:
            print(f"wrote {robot.save(a.out)}")
        if a.preview:
            print(f"wrote {save_preview(robot, a.preview, a.preview_size)}")
    except (ValueError, TypeError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
