"""Deprecated alias of :mod:`torchmpm.colliders.terrain`, kept for one release; import from there."""
import warnings

from .colliders.terrain import *  # noqa: F401,F403 (the alias re-exports the module's names)
from .colliders.terrain import __all__  # noqa: F401

warnings.warn("torchmpm.terrain moved to torchmpm.colliders.terrain; this alias will be removed in the next release",
              DeprecationWarning, stacklevel=2)
