"""Pure-PyTorch reference implementation of torchmpm's step: the test oracle."""
from .actuation import actuation_stress
from .materials import (cofactor, fixed_corotated_pk1, linear_pk1, neo_hookean_pk1, pk1,
                        polar_rotation)
from .boundary import apply_boundary, friction_project
from .step import bspline_weights, mpm_step

__all__ = ["mpm_step", "actuation_stress", "apply_boundary", "bspline_weights", "friction_project", "pk1", "neo_hookean_pk1",
           "fixed_corotated_pk1", "linear_pk1", "polar_rotation", "cofactor"]
