"""Deprecated: moved to :mod:`torchmpm.materials.per_particle` (this name goes in the next release)."""
import warnings

from .materials.per_particle import *  # noqa: F401,F403
from .materials.per_particle import __all__  # noqa: F401

warnings.warn("torchmpm.particle_materials moved to torchmpm.materials.per_particle", DeprecationWarning,
              stacklevel=2)
