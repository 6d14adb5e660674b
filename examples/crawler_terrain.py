"""Train the 3D quadruped of crawler3d.py to crawl along +x over a bumpy height field.

Same robot, physics, controller, loss and optimiser as crawler3d.py (the
reduced 32^3 scene by default, ``--full`` for DiffTaichi's size). The ground is
a seeded random height field (``torchmpm.colliders.terrain.rough`` over the whole floor,
bumps up to 1.5 cells above the walls' floor, 4 to 30 cells across) with the
floor's friction coefficient 1.5; the robot starts 1.5 cells higher so that it
begins clear of it.

Run: ``python examples/crawler_terrain.py --out out/crawler_terrain``; quick
look: ``--iters 1 --steps 20``.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import crawler3d  # noqa: E402

from torchmpm.colliders import terrain  # noqa: E402


def ground(dx: float):
    bumps = terrain.rough(((0.0, 1.0), (0.0, 1.0)), 65, dim=3, amplitude=1.5 * dx, base=3 * dx, wavelength=4 * dx,
                          seed=5, friction=1.5)
    return bumps, 1.5 * dx


if __name__ == "__main__":
    crawler3d.main("crawler_terrain", __doc__, ground=ground)
