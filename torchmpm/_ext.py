"""Loads the compiled extension ``torchmpm._C`` and refuses a missing or stale one."""
from __future__ import annotations

import importlib

import torch

from . import _build_config

BUILD_HINT = (
    "build it from the repository root with:\n"
    "    pip install --no-build-isolation -e .\n"
    "(add TORCHMPM_WITH_CUDA=1 to force the CUDA kernels, =0 to skip them)"
)


class ExtensionError(ImportError):
    """The compiled extension is missing, stale, or does not load."""


def load() -> None:
    """Import ``torchmpm._C`` (which registers the ``torch.ops.torchmpm`` ops) and check it is current."""
    try:
        importlib.import_module("torchmpm._C")
    except ImportError as e:
        raise ExtensionError(f"torchmpm's compiled extension torchmpm._C is not built or does not load ({e}); "
                             f"{BUILD_HINT}") from e
    built = torch.ops.torchmpm.build_hash()
    # Only a source checkout has csrc/ next to the package; an installed wheel is
    # what it is.
    if _build_config.CSRC.is_dir():
        current = _build_config.source_hash(built_with_cuda())
        if built != current:
            raise ExtensionError(
                f"torchmpm._C is stale: it was built from csrc/ sources with hash {built}, but csrc/ now "
                f"hashes to {current}; rebuild it: {BUILD_HINT}")


def built_with_cuda() -> bool:
    """Whether the loaded extension contains the CUDA kernels."""
    return bool(torch.ops.torchmpm.built_with_cuda())
