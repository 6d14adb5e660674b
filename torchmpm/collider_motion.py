"""Deprecated alias of :mod:`torchmpm.colliders.motion`, kept for one release; import from there."""
import warnings

from .colliders.motion import *  # noqa: F401,F403 (the alias re-exports the module's names)
from .colliders.motion import __all__  # noqa: F401

warnings.warn("torchmpm.collider_motion moved to torchmpm.colliders.motion; this alias will be removed in the next release",
              DeprecationWarning, stacklevel=2)
