"""Robots from triangle meshes (trimesh): fill the inside with lattice particles.

The inside of every part is found on the particle lattice (:mod:`torchmpm.geometry.inside`):
exactly for a closed part (the union of its shells where several overlap), by
generalised winding number for one with holes (with an :class:`OpenMeshWarning`,
or refused with ``strict=True``). Particle volumes are scaled per part so that
they sum to the part's volume. Actuator groups come from the file's named parts,
its face colours, a function of position, or k-means (see :func:`from_mesh`).
"""
from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass
from typing import Callable, List, Optional, Sequence, Tuple, Union

import numpy as np
import trimesh

from ..geometry import inside as _inside
from ..geometry.solid import OpenMeshWarning, solid  # noqa: F401 (torchmpm.robot.mesh.OpenMeshWarning)
from ..geometry.surface import surface_samples  # noqa: F401 (torchmpm.robot.mesh.surface_samples)
from . import _groups
from ._sampling import centred_axis, check_max_particles, fit_into, jitter_points, vector
from ..materials import MaterialLike
from .robot import Robot

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".gif", ".tif", ".tiff", ".webp")

MeshSource = Union[str, os.PathLike, trimesh.Trimesh, trimesh.Scene]


@dataclass
class Part:
    """One named closed part of a mesh file, in world units.

    ``name`` is the scene node name (what GLB and OBJ ``o``/``g`` names become),
    ``geometry`` the name of the geometry it instances.
    """

    name: str
    geometry: str
    mesh: trimesh.Trimesh


def mesh_formats() -> List[str]:
    """File suffixes (without the dot) trimesh can load here."""
    return sorted(trimesh.available_formats())


def _load(path: str) -> trimesh.Scene:
    if not os.path.exists(path):
        raise FileNotFoundError(f"mesh file not found: {path!r}")
    lower = path.lower()
    suffix = os.path.splitext(lower)[1]
    if suffix in IMAGE_SUFFIXES:
        raise ValueError(f"{path!r} is an image, not a mesh; use Robot.from_image for 2D robots from pictures")
    formats = mesh_formats()
    if suffix.lstrip(".") not in formats and not any(lower.endswith("." + f) for f in formats):
        raise ValueError(f"unsupported mesh format {suffix or '(no suffix)'!r} for {path!r}; "
                         f"trimesh reads: {', '.join(formats)}")
    # OBJ objects ('o') and groups ('g') are the parts; trimesh merges them unless asked.
    kwargs = {"split_objects": True, "split_groups": True} if suffix == ".obj" else {}
    try:
        return trimesh.load(path, force="scene", **kwargs)
    except Exception as exc:
        raise ValueError(f"trimesh could not read {path!r}: {type(exc).__name__}: {exc}") from exc


def load_parts(source: MeshSource, scale: float = 1.0) -> List[Part]:
    """The triangle-mesh parts of a file, Trimesh or Scene, transformed to world units.

    Scene nodes become parts (with their transforms applied); non-mesh
    geometry (points, paths) is skipped. Parts are sorted by name so that
    group numbering is reproducible.
    """
    if not isinstance(scale, (int, float)) or not np.isfinite(scale) or scale <= 0:
        raise ValueError(f"scale must be a finite number > 0, got {scale!r}")
    if isinstance(source, trimesh.Trimesh):
        name = str(source.metadata.get("name") or "mesh")
        parts = [Part(name, name, source.copy())]
    else:
        scene = source if isinstance(source, trimesh.Scene) else _load(os.fspath(source))
        if not isinstance(scene, trimesh.Scene):
            raise TypeError(f"source must be a path, trimesh.Trimesh or trimesh.Scene, got {type(source).__name__}")
        parts = []
        for node in scene.graph.nodes_geometry:
            transform, geom_name = scene.graph[node]
            geom = scene.geometry[geom_name]
            if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
                continue
            mesh = geom.copy()
            mesh.apply_transform(transform)
            parts.append(Part(str(node), str(geom_name), mesh))
    label = source if isinstance(source, (str, os.PathLike)) else type(source).__name__
    if not parts:
        raise ValueError(f"{label!s} holds no triangle mesh (no faces)")
    for p in parts:
        if scale != 1.0:
            p.mesh.apply_scale(scale)
    parts.sort(key=lambda p: p.name)
    return parts


class MeshImportWarning(UserWarning):
    """An import that is probably not what was meant.

    The robot lies (partly) where no simulation grid reaches (below ``dx / 2`` on
    some axis) or is only a few cells across, or a ``"parts"`` / ``"colors"``
    groups rule made a single group of every particle.
    """


@dataclass
class Shells:
    """How a closed part is filled and how much it holds.

    ``triangles`` ``[T, 3, 3]``: the part's faces, each shell wound consistently
    and outwards (a cavity's shell inwards); ``nonzero``: fill by nonzero winding
    number (several shells: their union), else by parity (one shell);
    ``signed_volume``: ``sum det / 6`` of ``triangles``, the integral of the
    winding number (the part's volume where no shells overlap).
    """

    triangles: np.ndarray
    nonzero: bool
    signed_volume: float


def _face_components(mesh: trimesh.Trimesh) -> np.ndarray:
    """``[F]`` shell label of every face: faces that share an edge (any number of them) are one shell."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    edge_of = np.asarray(mesh.edges_unique_inverse, dtype=np.int64).reshape(-1, 3)
    nf, ne = edge_of.shape[0], len(mesh.edges_unique)
    faces = np.repeat(np.arange(nf), 3)
    graph = coo_matrix((np.ones(faces.size), (faces, nf + edge_of.reshape(-1))), shape=(nf + ne, nf + ne))
    return np.unique(connected_components(graph, directed=False)[1][:nf], return_inverse=True)[1].reshape(-1)


def _oriented(mesh: trimesh.Trimesh) -> bool:
    """Whether the faces' directed edges cancel (each edge used as often ``u -> v`` as ``v -> u``).

    Then the winding number is an integer everywhere and the signed volume its
    integral, also where more than two faces meet at an edge (two boxes sharing
    a face), which trimesh's ``is_winding_consistent`` does not accept.
    """
    return _inside.boundary_caps(mesh.vertices, mesh.faces)[1].open_edges == 0


def closed_shells(mesh: trimesh.Trimesh, label: str) -> Shells:
    """Orient the shells of a closed part for the nonzero rule.

    A CAD multi-body export is one mesh of several closed shells that may
    overlap; parity would count their overlap as outside. Shells are the sets
    of faces connected through shared edges. Each shell's faces are wound
    consistently (``trimesh.repair.fix_winding`` when needed); a shell
    that encloses negative volume is a cavity when its vertices lie inside the
    other shells (winding number above 1/2), else an inside-out body, which is
    turned outwards. A single shell keeps the parity rule, which does not depend
    on its faces' winding.

    Raises:
        ValueError: a shell of a multi-shell part whose faces cannot be wound
            consistently (so neither its volume nor the union is defined).
    """
    comp = _face_components(mesh)
    n = int(comp.max()) + 1 if comp.size else 0
    shells = []
    for k in range(n):
        sub = trimesh.Trimesh(mesh.vertices, mesh.faces[comp == k], process=False)
        if not _oriented(sub):
            try:
                trimesh.repair.fix_winding(sub)
            except ImportError:  # trimesh's traversal needs networkx
                pass
        if not _oriented(sub):
            if n == 1:
                # Parity fills a single shell whatever its winding; only the volume needs it.
                return Shells(np.asarray(mesh.triangles, np.float64), False, float("nan"))
            raise ValueError(f"{label}: shell {k} of its {n} shells ({int((comp == k).sum())} faces) cannot be "
                             f"wound consistently (trimesh.repair.fix_winding, which needs networkx, did not "
                             f"fix it), so the union of the shells is not defined; repair the mesh or split the "
                             f"shells into separate parts")
        shells.append(np.asarray(sub.triangles, np.float64))
    volumes = [_inside.enclosed_volume(t) for t in shells]
    if n == 1:
        return Shells(shells[0], False, volumes[0])
    if sum(volumes) < 0:  # the whole file is inside out: its cavities enclose positive volume
        shells, volumes = [t[:, ::-1] for t in shells], [-v for v in volumes]
    for k in range(n):
        if volumes[k] >= 0:
            continue
        others = np.concatenate([t for j, t in enumerate(shells) if j != k])
        probe = shells[k][:: max(1, shells[k].shape[0] // 8), 0]
        if np.median(_inside.winding_numbers(others, probe)) <= 0.5:
            shells[k] = shells[k][:, ::-1]  # an inside-out body, not a cavity
            volumes[k] = -volumes[k]
    tri = np.concatenate(shells)
    return Shells(tri, True, float(sum(volumes)))


def _face_colors(mesh: trimesh.Trimesh) -> np.ndarray:
    visual = mesh.visual
    if visual.kind == "texture":
        visual = visual.to_color()
    return np.asarray(visual.face_colors)[:, :3].astype(np.int64)


def nearest_face_labels(triangles: np.ndarray, face_label: np.ndarray, points: np.ndarray, h: float,
                        seed: int = 0, max_voxels: int = 1 << 25) -> np.ndarray:
    """The label (e.g. colour index) of the face nearest to each point, to about one lattice spacing.

    Args:
        triangles: ``[T, 3, 3]``; face_label: ``[T]`` ints; points: ``[M, 3]``;
        h: lattice spacing, the resolution of the answer.
    Returns:
        ``[M]`` labels.

    The surface is rasterised onto a voxel grid of pitch ``h`` (coarser if the
    grid would exceed ``max_voxels``) and a Euclidean distance transform
    (``scipy.ndimage``) finds each voxel's nearest surface voxel. A KD-tree
    nearest-sample search is hopeless here: from deep inside a closed surface
    thousands of samples are nearly equidistant. (trimesh's own proximity
    queries need the optional rtree package.)
    """
    from scipy.ndimage import distance_transform_edt

    tri = np.asarray(triangles, dtype=np.float64)
    lo = np.minimum(points.min(0), tri.reshape(-1, 3).min(0))
    hi = np.maximum(points.max(0), tri.reshape(-1, 3).max(0))
    pitch = float(h)
    while np.prod(np.ceil((hi - lo) / pitch) + 3) > max_voxels:
        pitch *= 2.0
    lo = lo - pitch
    shape = tuple(int(v) for v in np.ceil((hi - lo) / pitch) + 2)
    samples, sface = surface_samples(tri, 0.5 * pitch, seed)
    vox = np.clip(np.round((samples - lo) / pitch).astype(np.int64), 0, np.array(shape) - 1)
    surface = np.zeros(shape, dtype=bool)
    surface[vox[:, 0], vox[:, 1], vox[:, 2]] = True
    label = np.zeros(shape, dtype=np.int64)
    label[vox[:, 0], vox[:, 1], vox[:, 2]] = np.asarray(face_label, dtype=np.int64)[sface]
    near = distance_transform_edt(~surface, return_distances=False, return_indices=True)
    pv = np.clip(np.round((points - lo) / pitch).astype(np.int64), 0, np.array(shape) - 1)
    ni = near[:, pv[:, 0], pv[:, 1], pv[:, 2]]
    return label[ni[0], ni[1], ni[2]]


def _find_part(parts: List[Part], key: str) -> Optional[int]:
    for i, p in enumerate(parts):
        if p.name == key:
            return i
    # A geometry name is accepted when it names a single part.
    idx = [i for i, p in enumerate(parts) if p.geometry == key]
    return idx[0] if len(idx) == 1 else None


def _part_keys(parts: List[Part], part_of: np.ndarray, groups, kind: str, fiber, dim: int):
    """Per-particle keys and per-key specs for the part-based group modes."""
    names = [p.name for p in parts]
    if isinstance(groups, str):  # "parts"
        return part_of, [(n, kind, fiber) for n in names]
    if isinstance(groups, re.Pattern):
        specs = [(n, kind, fiber) if groups.search(n) else None for n in names]
        if not any(specs):
            raise ValueError(f"no part name matches {groups.pattern!r}; the mesh has parts {names}")
        return part_of, specs
    found = {key: _find_part(parts, key) for key in groups}
    unknown = [key for key, i in found.items() if i is None]
    if unknown:
        raise ValueError(f"unknown part name(s) {unknown} in groups; the mesh has parts {names}")
    # Keys are renumbered in mapping order, so the user's listing order is the channel order.
    order: List[int] = []
    specs = []
    for key, value in groups.items():
        i = found[key]
        if i in order:
            raise ValueError(f"groups names part {names[i]!r} twice")
        order.append(i)
        specs.append(_groups.parse_spec(value, f"groups[{key!r}]", key, kind, fiber, dim))
    key_of_part = np.full(len(parts), -1, dtype=np.int64)
    key_of_part[np.array(order, dtype=np.int64)] = np.arange(len(order))
    return key_of_part[part_of], specs


def from_mesh(source: MeshSource, dx: float, *, particles_per_cell: int = 2, jitter: float = 0.0,
              seed: int = 0,
              groups: Union[None, str, int, dict, "re.Pattern", Callable[[np.ndarray], np.ndarray]] = None,
              kind: str = "uniaxial", fiber: Optional[Sequence[float]] = None, scale: float = 1.0,
              lower: Optional[Sequence[float]] = None,
              fit: Optional[Tuple[Sequence[float], Sequence[float]]] = None, strict: bool = False,
              color_tolerance: int = 0, material: MaterialLike = "neo_hookean", E: float = 1000.0, nu: float = 0.3,
              density: float = 1.0, max_particles: int = 5_000_000) -> Robot:
    """A 3D robot filling a mesh with lattice particles.

    Particles sit on the lattice of spacing ``h = dx / particles_per_cell``
    (centred on the mesh's bounding box) wherever the point is inside the mesh,
    so the count is about ``mesh volume / h^3``. A point inside several parts
    belongs to the first by name. A part made of several closed shells (a CAD
    multi-body export) is filled where its winding number is not zero: the
    union of the shells, their overlaps included (a shell oriented inwards
    inside another is a cavity). A part that is not watertight (a scan with
    holes) is filled where its generalised winding number exceeds 1/2, with an
    :class:`OpenMeshWarning` that says how open it is; ``strict=True`` refuses
    it instead.

    Mass: the lattice points inside hold more or less than the mesh (up to
    ``h / 2`` beyond every face: several percent for a part a few dozen points
    across), so every part's particles share its volume equally: they sum
    to the part's mesh volume (trimesh's ``mesh.volume`` of a closed part, less
    the overlaps of its shells) and ``robot.mass.sum()`` is ``density`` times the
    mesh volume. An open part has no volume of its own: there the volume its
    winding-number fill takes on the lattice is the estimate, and its particles
    keep ``h^3`` each (:func:`part_fill`).

    Args:
        source: a mesh file (anything trimesh loads: GLB/GLTF, OBJ, STL, PLY, OFF...),
            a ``trimesh.Trimesh`` or a ``trimesh.Scene``.
        dx: grid spacing; particles_per_cell: lattice points per cell per axis.
        jitter, seed: seeded random offsets (fraction of ``h``) applied after the
            inside test.
        groups: how particles become actuators --
            ``None``: all passive;
            ``"parts"``: every named part (scene node, OBJ ``o``/``g``) is a group;
            ``re.compile(pattern)`` or ``"regex:PATTERN"``: parts whose name matches
            (``re.search``) are groups;
            ``{part_name: spec}``: the listed parts, in that order (others passive);
            a spec is ``"passive"``, a group name, an :class:`ActuatorGroup` or
            ``{"name":.., "kind":.., "fiber":..}`` (parts sharing a name merge);
            ``"colors"``: each distinct face colour is a group ``color_rrggbb``;
            ``{(r, g, b) or '#rrggbb': spec}``: the listed face colours (others passive);
            a particle takes the colour of its nearest face (to within about ``h``);
            a callable ``f(points [M, 3] ndarray) -> int ndarray [M]``: group ids
            (``-1`` passive), groups ``group_0..group_max``; ``points`` are the
            robot's particle positions in world coordinates (after ``scale``,
            ``fit`` or ``lower`` and ``jitter``: exactly ``robot.positions``), so a
            rule like ``x < 0.5`` refers to the domain a ``fit`` box lives in;
            an int ``K`` or ``"kmeans:K"``: seeded k-means of the positions into
            ``cluster_0..K-1``.
            The command line's ``--groups`` takes the same words.
        kind: kind of groups the spec doesn't give; fiber: their fibre (default:
            the group's principal axis, its particles' largest-variance direction).
            A ``"pneumatic"`` group (a PneuNet chamber) has stress ``s a I``, and a
            positive activation contracts like a tensed fibre: inflating a
            chamber is a negative activation ``a < 0``.
        scale: multiply mesh coordinates by this first (mesh units -> world units,
            e.g. 0.001 for a file in millimetres).
        lower: if given, move the result so that the mesh's bounding-box lower
            corner lands there.
        fit: ``(lower, upper)``, a box of the domain: scale the mesh uniformly
            (aspect ratio kept) to the largest size that fits in the box, with its
            bounding-box lower corner at the box's ``lower``. Replaces ``scale``
            and ``lower``.
        strict: refuse a part that is not watertight after repair instead of
            filling it by winding number.
        color_tolerance: a face colour within this max channel difference of a
            mapping key counts as that key.
        material: one model for all particles: a material value (``Sand(friction_angle=30)``), a
            model name (``"sand:friction_angle=30"``) or id (:mod:`torchmpm.materials`).
        E, nu, density: elasticity and density of all particles.
        max_particles: refuse (before sampling) when the estimate exceeds it.
    Returns:
        A 3D :class:`Robot`.
    Raises:
        FileNotFoundError: missing file. ValueError: unsupported format, a part
        that is not watertight after repair with ``strict``, ``dx`` larger than
        the object, no particle inside, too many particles, fewer particles than
        k-means groups, unknown part names or colours.
    Warns:
        OpenMeshWarning: a part is not watertight (and ``strict`` is false).
        MeshImportWarning: the robot lies partly below ``dx / 2`` on some axis
            (outside every grid: a mesh centred on the origin, or in millimetres)
            or spans fewer than 4 cells (``scale`` too small); ``groups="parts"``
            or ``"colors"`` made one group of everything (one part, one colour).

    The robot's out-of-domain errors (:meth:`Robot.check_inside`,
    ``Simulator.from_robot``) suggest ``fit=`` for it.
    """
    h, fiber = _groups.check_import_args(dx, particles_per_cell, jitter, max_particles, kind, fiber, 3)
    groups = _groups.group_rule(groups)
    label = f"{os.fspath(source)!r}" if isinstance(source, (str, os.PathLike)) else "the mesh"
    if fit is not None and (scale != 1.0 or lower is not None):
        raise ValueError(f"fit replaces scale and lower; give either fit or scale/lower, got fit={fit!r}, "
                         f"scale={scale!r}, lower={lower!r}")
    parts = load_parts(source, scale)
    if fit is not None:
        factor, lower = fit_into(np.min([p.mesh.bounds[0] for p in parts], 0),
                                 np.max([p.mesh.bounds[1] for p in parts], 0), fit, 3)
        for p in parts:
            p.mesh.apply_scale(factor)
    solids = []
    for p in parts:  # a loop, not a comprehension, so the open-mesh warning points at the caller
        solids.append(solid(p.mesh, f"part {p.name!r} of {label}", strict))

    lo = np.min([m.bounds[0] for m, _, _ in solids], 0)
    hi = np.max([m.bounds[1] for m, _, _ in solids], 0)
    extent = hi - lo
    if dx > extent.max():
        raise ValueError(f"dx={dx} is larger than the object (extents {np.round(extent, 6).tolist()}); "
                         f"use dx well below {extent.max():.4g}, or enlarge the object (scale=, fit=)")
    volume = float(sum(abs(_inside.enclosed_volume(m.triangles, caps)) for m, caps, _ in solids))
    check_max_particles(volume / h ** 3, max_particles,
                        f"{label} (extents {_round_list(extent)}, volume {volume:.4g})", h,
                        "scale=0.001 for millimetres")

    axes = [centred_axis(lo[d], hi[d], h) for d in range(3)]
    counts = [a.size for a in axes]
    origin = np.array([a[0] for a in axes])
    flat, owner, volume_per_particle = [], [], np.zeros(len(solids))
    for i, (m, caps, _) in enumerate(solids):
        idx, part_volume = part_fill(m, caps, origin, h, counts, f"part {parts[i].name!r} of {label}")
        flat.append(idx)
        owner.append(np.full(idx.size, i, dtype=np.int64))
        if idx.size:
            volume_per_particle[i] = part_volume / idx.size
    flat_all = np.concatenate(flat)
    owner_all = np.concatenate(owner)
    if flat_all.size == 0:
        raise ValueError(f"no particle lies inside {label} (extents {np.round(extent, 6).tolist()}) at lattice "
                         f"spacing {h:.4g} (dx={dx}, particles_per_cell={particles_per_cell}); "
                         f"use a smaller dx")
    # np.unique returns the first occurrence, i.e. the part listed first.
    flat_u, first = np.unique(flat_all, return_index=True)
    part_of = owner_all[first]
    ijk = np.stack(np.unravel_index(flat_u, counts), 1)
    points = origin + ijk * h

    # The robot's positions: the groups function sees them, in the world frame.
    offset = vector("lower", lower, 3) - lo if lower is not None else np.zeros(3)
    world = jitter_points(points, h, jitter, seed) + offset
    if groups is None:
        group, grps = np.full(points.shape[0], -1, dtype=np.int64), []
    elif (isinstance(groups, str) and groups == "parts") or isinstance(groups, re.Pattern) or (
            isinstance(groups, dict) and all(isinstance(k, str) and not k.startswith("#") for k in groups)):
        keys, specs = _part_keys(parts, part_of, groups, kind, fiber, 3)
        group, grps = _groups.assign(points, keys, specs)
        if isinstance(groups, str) and len(grps) == 1:
            _warn_one_group(groups, group, f"{label} has one part ({parts[0].name!r}); a single-part mesh is "
                                           f"split by groups='kmeans:K' or a function of position")
    elif (isinstance(groups, str) and groups == "colors") or isinstance(groups, dict):
        tri = np.concatenate([p.mesh.triangles for p in parts])
        colors = np.concatenate([_face_colors(p.mesh) for p in parts])
        face_colors, face_idx = np.unique(colors, axis=0, return_inverse=True)
        nearest = nearest_face_labels(tri, face_idx.reshape(-1), points, h, seed)
        used, color_idx = np.unique(nearest, return_inverse=True)
        present = face_colors[used]
        color_idx = color_idx.reshape(-1)
        if isinstance(groups, str):
            specs = [(_groups.color_name(c), kind, fiber) for c in present]
            group, grps = _groups.assign(points, color_idx, specs)
            if len(grps) == 1:
                why = (f"{label} has one face colour (#{_groups.color_name(present[0])[6:]})"
                       if len(face_colors) == 1 else
                       f"every particle's nearest face has colour #{_groups.color_name(present[0])[6:]} "
                       f"(of the mesh's {len(face_colors)} face colours, the others colour faces too small or "
                       f"too close to others to own a particle at lattice spacing {h:.4g})")
                _warn_one_group(groups, group, f"{why}; a mesh without colour regions is split by "
                                               f"groups='kmeans:K' or a function of position")
        else:
            key_of, keys, values = _groups.match_colors(present, groups, color_tolerance, "groups")
            specs = [_groups.parse_spec(v, f"groups[{k}]", _groups.color_name(k), kind, fiber, 3)
                     for k, v in zip(keys, values)]
            group, grps = _groups.assign(points, key_of[color_idx], specs)
    elif callable(groups):
        ids = np.asarray(groups(world.copy()))
        if ids.shape != (points.shape[0],):
            raise ValueError(f"the groups function must return one id per point, shape [{points.shape[0]}], "
                             f"got shape {list(ids.shape)}")
        if ids.dtype.kind not in "iu" and not (ids.dtype.kind == "f" and np.all(ids == np.round(ids))):
            raise TypeError(f"the groups function must return integer ids, got dtype {ids.dtype}")
        ids = ids.astype(np.int64)
        if (ids < -1).any():
            raise ValueError(f"the groups function returned id {int(ids.min())}; ids must be >= -1 (-1 = passive)")
        n = int(ids.max()) + 1 if ids.size else 0
        group, grps = _groups.assign(points, ids, [(f"group_{k}", kind, fiber) for k in range(n)])
    elif isinstance(groups, int) and not isinstance(groups, bool):
        group, grps = _groups.kmeans_groups(points, groups, seed, kind, fiber, label, dx, particles_per_cell,
                                            volume)
    else:
        raise TypeError(f"groups must be None, 'parts', 'colors', a dict, a compiled regex or 'regex:PATTERN', "
                        f"a function of position, or an int or 'kmeans:K' (k-means), got {groups!r}")

    _warn_placement(world, lo + offset, hi + offset, dx, label, scale, fit)
    robot = Robot(world, particle_volume=volume_per_particle[part_of], E=E, nu=nu, density=density, group=group,
                  groups=grps, material=material)
    robot.placement_hint = (f"it was imported from {label}: Robot.from_mesh(..., fit=(lower, upper)) scales it "
                            f"(aspect ratio kept) into a box of the domain and puts it there")
    return robot


def part_fill(mesh: trimesh.Trimesh, caps: Optional[np.ndarray], origin: np.ndarray, h: float, counts,
              label: str) -> Tuple[np.ndarray, float]:
    """The lattice points inside one part (``[M]`` flat indices, :func:`._inside.inside_indices`) and its volume.

    A closed part's volume is its mesh volume (trimesh's ``mesh.volume``, the
    signed volume of its outward shells) less the overlaps of its shells
    (counted on the lattice: where the winding number is ``k > 1`` the mesh
    volume holds the point ``k`` times, the union once). An open part has no
    volume of its own; the volume its winding-number fill takes on the lattice
    (``M h^3``) is the estimate, so its particles keep ``h^3``. The caps' cone
    volume is not used: the fill closes a hole by ``|w| > 1/2``, not by the cone.

    Raises:
        ValueError: a closed part that encloses no volume while particles lie inside it.
    """
    if caps is not None:
        idx = _inside.inside_indices(mesh.triangles, origin, h, counts, caps)
        return idx, idx.size * h ** 3
    shells = closed_shells(mesh, label)
    idx, winding = _inside.inside_indices(shells.triangles, origin, h, counts, nonzero=shells.nonzero,
                                          with_winding=True)
    if not np.isfinite(shells.signed_volume):
        warnings.warn(f"{label}: its faces cannot be wound consistently (trimesh.repair.fix_winding, which needs "
                      f"networkx, did not fix them), so its volume is unknown; its {idx.size} particles keep the "
                      f"lattice volume h^3 = {h ** 3:.4g} each", MeshImportWarning, stacklevel=3)
        return idx, idx.size * h ** 3
    volume = abs(shells.signed_volume) - float(np.maximum(winding - 1.0, 0.0).sum()) * h ** 3
    if idx.size and not volume > 0:
        raise ValueError(f"{label} encloses volume {volume:.4g} (its shells' signed volume "
                         f"{shells.signed_volume:.4g}) but {idx.size} lattice points lie inside it; its faces are "
                         f"probably oriented inconsistently between shells: repair the mesh")
    return idx, volume


def _warn_one_group(rule: str, group: np.ndarray, why: str) -> None:
    """Warn that ``groups=rule`` made one group of everything, saying ``why``."""
    if bool((group == 0).all()):
        warnings.warn(f"groups={rule!r} made one actuator group of all {group.size} particles: {why}",
                      MeshImportWarning, stacklevel=3)


# A robot fewer cells across than this is barely resolved by the grid.
_FEW_CELLS = 4


def _warn_placement(points: np.ndarray, lo: np.ndarray, hi: np.ndarray, dx: float, label: str, scale: float,
                    fit) -> None:
    """Warn when the particles ``[N, 3]`` lie where no grid of spacing ``dx`` reaches, or the mesh's
    world bounding box ``[lo, hi]`` spans only a few cells.

    Every simulation grid starts at the origin and holds particles at
    ``x >= dx / 2`` (:func:`torchmpm.domain.particle_box`); a mesh centred on the
    origin or left in millimetres lands elsewhere, and the simulator's refusal
    comes much later.
    """
    span = hi - lo
    where = (f"{label} (scale={scale:g}{'' if fit is None else f', fit={fit!r}'}) gives a robot spanning "
             f"{_round_list(lo)} .. {_round_list(hi)} (extents {_round_list(span)}, {float(span.max()) / dx:.3g} "
             f"cells of dx={dx:g} across)")
    advice = "fit=(lower, upper) scales it (aspect ratio kept) into a box of the domain and puts it there"
    below = [d for d in range(3) if points[:, d].min() < 0.5 * dx]
    if below:
        warnings.warn(f"{where}: it lies below dx/2 = {0.5 * dx:.4g} on axis {', '.join(map(str, below))}, "
                      f"outside every simulation grid (grids start at 0); {advice}", MeshImportWarning,
                      stacklevel=3)
    if float(span.max()) < _FEW_CELLS * dx:
        warnings.warn(f"{where}: fewer than {_FEW_CELLS} cells across, too few for the grid to resolve its "
                      f"deformation (a part tens of millimetres long given scale=0.001 is this small in a domain "
                      f"about 1 wide); {advice}", MeshImportWarning,
                      stacklevel=3)


def _round_list(v: np.ndarray) -> list:
    return [float(f"{x:.4g}") for x in v]
