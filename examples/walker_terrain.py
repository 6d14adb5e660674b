"""Train DiffTaichi's 2D walker (walker2d.py) to climb a slope, or to cross rough ground.

Same robot, physics, controller, loss and optimiser as walker2d.py, with ground
that is part of the step (a height-field collider, so the loss's gradient sees
it), sticky like DiffTaichi's floor:

- ``--ground slope`` (default): flat up to x = 0.42 (just ahead of the walker's
  front leg), then an incline of ``--degrees`` (5) rising to the right. The
  walker learns to walk onto it and up.
- ``--ground rough``: a seeded random height field (``torchmpm.colliders.terrain.rough``:
  heights 0.0175 to 0.0275 over x in [0, 1], bumps up to half a cell high and
  5 to 30 cells long) on the walls' floor (y = 3 dx = 0.023). Plain SGD learns
  much more slowly here (see examples/README.md).

Run: ``python examples/walker_terrain.py --out out/walker_terrain``; quick
look: ``--iters 2 --steps 200``.
"""
import argparse
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import walker2d  # noqa: E402

from torchmpm.colliders import terrain  # noqa: E402
from torchmpm.colliders import HeightField  # noqa: E402

SLOPE_START = 0.42  # the walker spans x in [0.10, 0.40]
FLAT_HEIGHT = 0.02  # below the walls' floor (0.023): the walls carry the walker until the slope


def ground(args: argparse.Namespace) -> HeightField:
    """The height field the options ask for (257 samples over x in [0, 1], sticky)."""
    sticky = float("inf")
    if args.ground == "rough":
        # The walker's lowest particle is at y = 0.032: the bumps stay below it at the start.
        return terrain.rough((0.0, 1.0), 257, amplitude=0.0065, base=0.024, wavelength=0.04, seed=3,
                             friction=sticky)
    if not 0.0 <= args.degrees < 45.0:
        raise SystemExit(f"--degrees must be in [0, 45), got {args.degrees}")
    rise = math.tan(math.radians(args.degrees))
    return terrain.from_function(lambda x: FLAT_HEIGHT + np.maximum(0.0, x - SLOPE_START) * rise, (0.0, 1.0), 257,
                                 friction=sticky)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ground", choices=("slope", "rough"), default="slope", help="the terrain (default: slope)")
    p.add_argument("--degrees", type=float, default=5.0, help="the slope's angle (--ground slope)")


if __name__ == "__main__":
    walker2d.main("walker_terrain", __doc__, colliders=ground, add_arguments=add_arguments)
