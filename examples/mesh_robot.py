"""Import a mesh file or a saved robot as a 3D soft robot and teach it to move forward.

Input (``--mesh``): any mesh file trimesh reads (GLB, OBJ, STL, PLY, ...: one
part or many, in any units) or a robot ``.npz`` (``Robot.save``, or
``python -m torchmpm.robot voxelize ... --out robot.npz``). Without it, the
example writes ``examples/assets/make_quadruped.py``'s GLB (a body and four
legs named ``leg_*``) into the output folder and imports that.

Placement (``--fit "x0,y0,z0:x1,y1,z1"``): the object is scaled, aspect ratio
kept, to the largest size that fits the box, its lower corner at the box's
lower corner (``Robot.from_mesh(fit=...)``; a ``.npz`` robot is scaled and moved
the same way). Default ``0.1,Y,0.42:0.4,0.5,0.58`` with ``Y = 3.2 dx`` just above
the floor: at most 0.3 long (x, the direction it should travel), 0.16 wide.

Actuators (``--groups``, the words of ``Robot.from_mesh(groups=...)``):
``parts`` (each named part), ``regex:PATTERN`` (the parts whose name matches),
``colors`` (each face colour), ``kmeans:K`` (K clusters of the particles), and
``legs:K``: K k-means clusters, of which those touching the floor region (the
lowest 15% of the robot's height) are legs, the rest passive (the lower half of
the clusters by mean height when every cluster touches it). Default: a mesh
with parts named ``leg_*`` uses ``regex:^leg_``, a ``.npz`` its own groups, and
anything else ``legs:4``. Every group's fibre is vertical. The script prints
what it chose: particles, groups and their sizes, the fit box, the mass.

Scene: grid 32^3 (dx 1/32, ``--grid``), 2 particles per cell per axis; each
particle's volume is its part's mesh volume over its particle count; dt 2e-3,
256 steps; Neo-Hookean with E = 100, nu = 0.25 (mu = lambda = 40: four times
DiffTaichi's walkers, so the long body does not sag onto the floor) and density
1 for every robot (a ``.npz`` robot's own material is replaced); gravity 10;
walls with friction 1.5; actuation strength 20. An open-loop 4-sine controller
(omega 20) is trained with Adam to maximise the mean x of the particles after
the last step.

A bed under the robot (``--bed``, a material as the command line writes it:
``sand:friction_angle=30``, ``fluid``, ``von_mises:yield_stress=20``): a block of
that material ``--bed-depth`` deep (default 0.05) across the floor under the
robot's path, with the robot's E, nu and density; the robot is fitted above it,
and the loss and distances count the robot's particles only. A mesh robot
trained on sand from the command line:
``python examples/mesh_robot.py --mesh spot.obj --groups legs:4 --bed sand:friction_angle=30``.

A robot that topples forward by itself also "travels": the script rolls the
robot out once more with zero actuation and reports that distance beside the
trained one; only the difference is locomotion.

Run: ``python examples/mesh_robot.py --out out/mesh_robot`` (measured on the
quadruped: 1,640 particles, loss -0.250 -> -0.370 in 30 iterations, 0.120
travelled against 0.0004 with zero actuation). Shortest run that shows it
crawl: ``--iters 10`` (loss -0.250 -> -0.342, 0.092 travelled). A file in
millimetres: ``--mesh finger.stl --groups legs:4`` (the default ``--fit`` sizes
it). ``--iters 1 --steps 20`` only checks that the script runs.
"""
import math
import os
import sys
from typing import List, Optional, Sequence, Tuple

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "assets"))
from _common import Run, final_rollout, frames_3d, parser, train_forward  # noqa: E402
import make_quadruped  # noqa: E402

from torchmpm.controllers import SinusoidController  # noqa: E402
from torchmpm.viz import Camera  # noqa: E402
from torchmpm.robot import ActuatorGroup, Robot  # noqa: E402
from torchmpm.robot.mesh import load_parts  # noqa: E402
from torchmpm.simulator import Grid, Simulator, Walls  # noqa: E402

Box = Tuple[Tuple[float, ...], Tuple[float, ...]]
VERTICAL = (0.0, 1.0, 0.0)
MATERIAL = dict(E=100.0, nu=0.25, density=1.0)
FLOOR_FRACTION = 0.15  # the floor region of legs:K, a fraction of the robot's height


def parse_fit(text: str) -> Box:
    """``"x0,y0,z0:x1,y1,z1"`` as ``((x0, y0, z0), (x1, y1, z1))``."""
    try:
        lo, hi = text.split(":")
        box = tuple(float(v) for v in lo.split(",")), tuple(float(v) for v in hi.split(","))
    except ValueError:
        box = ((), ())
    if len(box[0]) != 3 or len(box[1]) != 3 or not all(b > a for a, b in zip(*box)):
        sys.exit(f"mesh_robot: --fit must be 'x0,y0,z0:x1,y1,z1' with x1 > x0, y1 > y0, z1 > z0, got {text!r}")
    return box


def default_fit(dx: float, floor: Optional[float] = None) -> Box:
    """The box the robot goes into by default: 0.3 x 0.4 x 0.16, just above the floor (walls 3 cells) or ``floor``."""
    y0 = 3.2 * dx if floor is None else floor + 0.2 * dx
    return (0.1, y0, 0.42), (0.4, y0 + 0.5 - 3.2 * dx, 0.58)


def make_bed(material: str, depth: float, box: Box, dx: float) -> Robot:
    """A passive block of ``material`` (command-line form) ``depth`` deep on the floor, under the robot's path."""
    from torchmpm.materials import parse_material
    from torchmpm.robot import material_block

    floor = 3 * dx
    lower = (3.5 * dx, floor, max(3.5 * dx, box[0][2] - 0.05))
    upper = (1.0 - 3.5 * dx, floor + depth, min(1.0 - 3.5 * dx, box[1][2] + 0.05))
    return material_block(lower, upper, parse_material(material), dx=dx, **MATERIAL)


def fit_robot(robot: Robot, box: Box) -> Robot:
    """A saved robot scaled (aspect ratio kept) into ``box`` by its particles' bounding box, lower corner first."""
    lo, hi = (t.numpy() for t in robot.bounding_box())
    extent = np.maximum(hi - lo, 1e-12)
    factor = float(np.min((np.array(box[1]) - np.array(box[0])) / extent))
    return robot.scale(factor, about=lo).translate(np.array(box[0]) - lo)


def legs_from_clusters(robot: Robot, k: int, dx: float) -> Tuple[Robot, List[str]]:
    """``legs:K``: keep as legs the k-means clusters (groups ``cluster_*``) touching the floor region.

    Returns the robot with groups ``leg_0..`` (lowest mean height first) and
    the rest passive, and one line per cluster saying what became of it.
    """
    y = robot.positions[:, 1].numpy()
    floor = y.min() + max(FLOOR_FRACTION * (y.max() - y.min()), 0.5 * dx)
    group = robot.group.numpy()
    height = np.array([y[group == g].mean() for g in range(k)])
    touching = [g for g in range(k) if (y[group == g] <= floor).any()]
    if len(touching) == k:  # a flat blob: every cluster reaches the floor; the lower half steps
        touching = sorted(range(k), key=lambda g: height[g])[:max(1, k // 2)]
    legs = sorted(touching, key=lambda g: height[g])
    new_id = np.full(k + 1, -1, dtype=np.int64)
    new_id[np.array(legs)] = np.arange(len(legs))
    lines = [f"  cluster_{g}: {int((group == g).sum())} particles, mean height {height[g]:.3f} -> "
             f"{'leg_' + str(legs.index(g)) if g in legs else 'passive'}" for g in range(k)]
    out = Robot(robot.positions, particle_volume=robot.particle_volume, E=robot.E, nu=robot.nu,
                density=robot.density, group=new_id[group], groups=[ActuatorGroup(f"leg_{i}", VERTICAL)
                                                                     for i in range(len(legs))],
                material=robot.material_id)
    out.placement_hint = robot.placement_hint
    return out, lines


def split_groups_word(word: str) -> Tuple[str, Optional[int]]:
    """``legs:K`` -> ``("legs", K)``, ``kmeans:K`` -> ``("kmeans", K)``; any other word -> ``(word, None)``."""
    for head in ("legs", "kmeans"):
        if word.startswith(head):
            name, _, k = word.partition(":")
            if name != head or not k.isdigit() or int(k) < 1:
                sys.exit(f"mesh_robot: {head} groups are written '{head}:K' with K an int >= 1, got {word!r}")
            return head, int(k)
    return word, None


def default_groups(path: str, saved: Optional[Robot]) -> str:
    """``--groups`` when none is given: the saved groups, the ``leg_*`` parts, else ``legs:4``."""
    if saved is not None:
        return "saved" if saved.n_groups else "legs:4"
    return "regex:^leg_" if any(p.name.startswith("leg_") for p in load_parts(path)) else "legs:4"


def build_robot(path: str, groups: Optional[str], box: Box, dx: float, seed: int) -> Tuple[Robot, List[str]]:
    """The robot of a mesh file or ``.npz`` with its actuator groups, and the lines that say what was chosen."""
    saved = Robot.load(path) if path.lower().endswith(".npz") else None
    groups = groups or default_groups(path, saved)
    word, k = split_groups_word(groups)
    lines = [f"groups: {groups}"]
    if saved is not None:
        robot = fit_robot(saved, box)
        if k is not None:
            robot = regroup_kmeans(robot, k, seed)
        elif word != "saved":
            sys.exit(f"mesh_robot: a .npz robot takes --groups kmeans:K or legs:K (or none: its saved groups), "
                     f"got {groups!r}")
    else:
        robot = Robot.from_mesh(path, dx, groups=k if k is not None else word, fiber=VERTICAL, fit=box,
                                seed=seed, **MATERIAL)
    if word == "legs":
        robot, more = legs_from_clusters(robot, k, dx)
        lines += more
    return robot, lines


def regroup_kmeans(robot: Robot, k: int, seed: int) -> Robot:
    """A saved robot's particles split into ``k`` k-means groups ``cluster_*`` (vertical fibres)."""
    from torchmpm.robot._sampling import kmeans  # the clustering from_mesh(groups="kmeans:K") uses
    labels = kmeans(robot.positions.numpy(), k, seed)
    return Robot(robot.positions, particle_volume=robot.particle_volume, E=robot.E, nu=robot.nu,
                 density=robot.density, group=labels, groups=[ActuatorGroup(f"cluster_{j}", VERTICAL)
                                                              for j in range(k)], material=robot.material_id)


def describe(robot: Robot, source: str, box: Box, lines: Sequence[str]) -> List[str]:
    """What the run chose: source, fit box, particles, groups and their sizes, mass."""
    lo, hi = (t.numpy() for t in robot.bounding_box())
    fmt = lambda v: "(" + ", ".join(f"{x:.4g}" for x in v) + ")"  # noqa: E731
    mass = float((robot.particle_volume * MATERIAL["density"]).sum())
    out = [f"{source}: {robot.n_particles} particles, fit box {fmt(box[0])} .. {fmt(box[1])}, "
           f"particles span {fmt(lo)} .. {fmt(hi)}, mass {mass:.5g} (density {MATERIAL['density']:g})",
           *lines,
           f"actuator groups: {robot.group_counts()}, {robot.n_passive} passive"]
    return out


def main() -> None:
    p = parser(__doc__, iters=30, steps=256, lr=0.1)
    p.add_argument("--mesh", default=None,
                   help="mesh file (any format trimesh reads) or robot .npz to import (default: write the "
                        "quadruped GLB into --out)")
    p.add_argument("--fit", default=None,
                   help="box 'x0,y0,z0:x1,y1,z1' to scale the object into, aspect ratio kept (default "
                        "0.1,3.2dx,0.42:0.4,0.5,0.58, just above the floor)")
    p.add_argument("--groups", default=None,
                   help="parts, regex:PATTERN, colors, kmeans:K or legs:K (K clusters, those touching the floor "
                        "are legs); default: regex:^leg_ for a mesh with leg_* parts, a .npz's own groups, "
                        "else legs:4")
    p.add_argument("--grid", type=int, default=32, help="grid nodes per axis (default 32)")
    p.add_argument("--bed", default=None, metavar="MATERIAL",
                   help="a bed of this material under the robot, e.g. sand:friction_angle=30 or fluid")
    p.add_argument("--bed-depth", type=float, default=0.05, help="depth of the bed (default 0.05)")
    args = p.parse_args()
    run = Run(args, "mesh_robot")
    path = args.mesh or make_quadruped.write(os.path.join(run.out, "quadruped.glb"))
    dx = 1.0 / args.grid
    floor = 3 * dx + args.bed_depth if args.bed else None
    box = parse_fit(args.fit) if args.fit else default_fit(dx, floor)
    robot, lines = build_robot(path, args.groups, box, dx, args.seed)
    for line in describe(robot, path, box, lines):
        run.print(line)
    if robot.n_groups == 0:
        sys.exit("mesh_robot: the robot has no actuator groups; choose them with --groups")
    n_robot = robot.n_particles
    scene = robot
    if args.bed:
        bed = make_bed(args.bed, args.bed_depth, box, dx)
        run.print(f"bed: {bed.n_particles} particles of {bed.materials[0]} ({args.bed}), {args.bed_depth:g} deep")
        scene = robot + bed  # the robot's particles first
    # The robot and bed keep their models and parameters; E, nu and density are the example's for all.
    sim = Simulator.from_robot(scene, grid=Grid(dx, args.grid), walls=Walls(bound=3, friction=1.5), dt=2e-3,
                               gravity=-10.0, strength=20.0, dtype=torch.float32, device=run.device, **MATERIAL)
    ctrl = SinusoidController(sim.n_actuators, dt=sim.dt, n_sin=4, omega=20.0, init_scale=0.01,
                              generator=torch.Generator().manual_seed(args.seed)).to(run.device)
    opt = torch.optim.Adam(ctrl.parameters(), lr=args.lr)

    def loss_of(state):
        return -state.x[0, :n_robot, 0].mean()

    train_forward(run, sim, ctrl, opt, args.steps, loss_of)

    start = float(sim.positions[:n_robot, 0].mean())
    res, xs, acts = final_rollout(sim, ctrl, args.steps, min(args.frames, 80))
    final = float(loss_of(res.state))
    with torch.no_grad():
        passive = sim.rollout(None, args.steps, None)
    trained_distance = -final - start
    passive_distance = float(passive.state.x[0, :n_robot, 0].mean()) - start
    cam = Camera(eye=(0.45, 0.6, 1.5), target=(0.45, 0.12, 0.5), fov=32.0)
    frames = frames_3d(xs, groups=sim.group.cpu(), activations=acts, camera=cam,
                       radius=0.6 * dx / 2, floor=3 * dx)
    metrics = {"particles": sim.n_particles, "actuator groups": [g.name for g in robot.groups],
               "loss at iteration 0": run.losses[0] if run.losses else math.nan,
               "mean x travelled (trained)": trained_distance,
               "mean x travelled (zero actuation)": passive_distance,
               "s/iteration (wall)": run.seconds_per_iteration().get("wall_mean", math.nan)}
    run.finish(final, frames, metrics)


if __name__ == "__main__":
    main()
