"""torchmpm: differentiable MLS-MPM soft-body simulation for PyTorch (ChainQueen).

- :func:`mpm_step`: one step, forward and hand-derived backward, on the CPU or CUDA;
  :func:`torchmpm.reference.mpm_step` is the same step in plain PyTorch, which
  works without the compiled extension (:func:`available` says whether it loaded).
- :class:`Robot` (``torchmpm.robot``): particles, materials and actuator groups from
  shapes, meshes or images.
- :class:`Simulator` (``torchmpm.simulator``): an ``nn.Module`` rolling a robot
  forward under a controller (``torchmpm.controllers``), with checkpointing.
- ``torchmpm.physics``: the shared facts (Lamé parameters, rest state, the one
  stability criterion :func:`torchmpm.physics.check_stability`).
- ``torchmpm.viz``: 2D/3D frames, videos, loss curves, PLY export.
- :func:`set_cpu_thread_policy` (``torchmpm.cpu_threads``): how CPU steps use threads
  (by default they measure whether torch's threads or the calling thread is faster).
- ``torchmpm.envs``: gymnasium environments; where gymnasium is installed, importing
  torchmpm registers their ids (``gymnasium.make("torchmpm/Walker-v1")``).
"""
import importlib

from . import materials, physics, reference, viz
from .ops.extension import ExtensionError, available, built_with_cuda
from .cpu_threads import cpu_thread_policy, cpu_thread_stats, set_cpu_thread_policy
from .step import mpm_step, set_check_finite
from .robot import ActuatorGroup, Robot
from .materials import MaterialField
from .simulator import Grid, RolloutResult, Simulator, State, Walls

__all__ = ["mpm_step", "set_check_finite", "materials", "MaterialField", "physics", "reference", "viz", "available",
           "built_with_cuda", "ExtensionError", "Robot", "ActuatorGroup", "Simulator", "Grid", "Walls", "State",
           "RolloutResult", "set_cpu_thread_policy", "cpu_thread_policy", "cpu_thread_stats"]
__version__ = "0.1.0"


_MOVED = ("render", "export")  # re-export shims of torchmpm.viz, kept for one release


def __getattr__(name: str):
    # ``torchmpm.render`` / ``torchmpm.export`` as attributes: import the shim (and warn) only when asked for.
    if name in _MOVED:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# Last: it imports torchmpm.envs' gymnasium-free modules, which need the names above.
from .envs.registration import register_if_installed as _register_gymnasium_envs  # noqa: E402

_register_gymnasium_envs()
