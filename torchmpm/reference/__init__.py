"""Pure-PyTorch reference implementation of torchmpm's step: the test oracle.

One module per kernel header of ``csrc/include/torchmpm/`` (the table is in
docs/architecture.md, "The map"): :mod:`~torchmpm.reference.stencil`,
:mod:`~torchmpm.reference.step_math`, :mod:`~torchmpm.reference.boundary`,
:mod:`~torchmpm.reference.colliders`, :mod:`~torchmpm.reference.materials`,
:mod:`~torchmpm.reference.particle_material`, :mod:`~torchmpm.reference.plasticity`,
:mod:`~torchmpm.reference.hencky`, :mod:`~torchmpm.reference.viscosity`,
:mod:`~torchmpm.reference.actuation`, and the small-matrix helpers
:mod:`~torchmpm.reference.linalg`, :mod:`~torchmpm.reference.polar`,
:mod:`~torchmpm.reference.svd`; :mod:`~torchmpm.reference.step` composes them into
:func:`mpm_step`.
"""
from .actuation import actuation_stress
from .boundary import apply_boundary, friction_project
from .linalg import cofactor
from .materials import fixed_corotated_pk1, linear_pk1, neo_hookean_pk1
from .particle_material import pk1
from .polar import polar_rotation
from .stencil import bspline_weights
from .step import mpm_step

__all__ = ["mpm_step", "actuation_stress", "apply_boundary", "bspline_weights", "friction_project", "pk1", "neo_hookean_pk1",
           "fixed_corotated_pk1", "linear_pk1", "polar_rotation", "cofactor"]
