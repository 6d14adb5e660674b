"""torchmpm: differentiable MLS-MPM soft-body simulation for PyTorch (ChainQueen).

``torchmpm.mpm_step`` is one step, forward and hand-derived backward, on the CPU
or CUDA; ``torchmpm.reference.mpm_step`` is the same step in plain PyTorch.
"""
from . import reference
from ._ext import ExtensionError, built_with_cuda
from .step import mpm_step, set_check_finite

__all__ = ["mpm_step", "set_check_finite", "reference", "built_with_cuda", "ExtensionError"]
__version__ = "0.1.0"
