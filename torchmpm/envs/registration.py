"""The gymnasium ids of torchmpm's environments, registered without making gymnasium a dependency.

``import torchmpm`` calls :func:`register_if_installed`: where gymnasium is
installed it registers every id of :data:`torchmpm.envs.specs.SPECS`
(``torchmpm/Walker-v0``, ``torchmpm/Walker-v1``, ``torchmpm/Finger-v0``,
``torchmpm/Finger-v1``, ``torchmpm/Pusher-v1``), so ``gymnasium.make("torchmpm/Walker-v1")`` works after
``import torchmpm``; where it is not, nothing happens. Without importing torchmpm
first, gymnasium's module prefix imports it: ``gymnasium.make("torchmpm:torchmpm/Walker-v1")``.

(gymnasium 1.x, which the environments need, no longer loads plugins from
package entry points, so there is no entry point to declare.)

This module imports gymnasium only inside the functions; the ids point at
the classes by name, so registering imports none of them.
"""
from __future__ import annotations

import importlib.util

from .specs import SPECS

__all__ = ["register_envs", "register_if_installed"]


def register_envs() -> None:
    """Register every id of :data:`torchmpm.envs.specs.SPECS` with gymnasium; ids already there are left as they are.

    Each id makes ``torchmpm.envs.single.<Task>Env(version=v)`` (``gymnasium.make``)
    and ``torchmpm.envs.vector.<Task>VectorEnv(num_envs, version=v)``
    (``gymnasium.make_vec``, the default vectorization for these ids).

    Raises:
        ImportError: gymnasium is not installed.
    """
    import gymnasium

    for env_id, spec in SPECS.items():
        if env_id in gymnasium.registry:
            continue
        task = spec.name.capitalize()
        gymnasium.register(env_id, entry_point=f"torchmpm.envs.single:{task}Env",
                           vector_entry_point=f"torchmpm.envs.vector:{task}VectorEnv",
                           kwargs={"version": spec.version}, disable_env_checker=False)


def register_if_installed() -> bool:
    """:func:`register_envs` where gymnasium is installed; returns whether it registered."""
    if importlib.util.find_spec("gymnasium") is None:
        return False
    register_envs()
    return True
