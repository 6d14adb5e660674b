"""Loads the compiled extension ``torchmpm._C`` and refuses a missing or stale one.

``import torchmpm`` never fails because of the extension: :func:`try_load` keeps
the reason, the pure-PyTorch reference keeps working, and :func:`require`
raises it (with how to build) when a compiled op is called.
"""
from __future__ import annotations

import importlib
from typing import Optional

import torch

from . import build_config
from ..materials.table import MATERIALS, MODELS, PLASTIC_PARAMS

BUILD_HINT = (
    "build it from the repository root with:\n"
    "    pip install --no-build-isolation -e .\n"
    "(add TORCHMPM_WITH_CUDA=1 to force the CUDA kernels, =0 to skip them)"
)


class ExtensionError(ImportError):
    """The compiled extension is missing, stale, or does not load."""


_load_error: Optional[ExtensionError] = None
_loaded = False


def load() -> None:
    """Import ``torchmpm._C`` (which registers the ``torch.ops.torchmpm`` ops) and check it is current.

    Raises:
        ExtensionError: the extension is not built, does not load, was built from
            other sources (stale), or disagrees with ``torchmpm/materials/table.py`` or with
            the collider shapes' layout (``torchmpm/colliders/``).
    """
    try:
        importlib.import_module("torchmpm._C")
    except ImportError as e:
        raise ExtensionError(f"torchmpm's compiled extension torchmpm._C is not built or does not load ({e}); "
                             f"{BUILD_HINT}") from e
    built = torch.ops.torchmpm.build_hash()
    # Only a source checkout has csrc/ next to the package; an installed wheel is
    # what it is.
    if build_config.CSRC.is_dir():
        current = build_config.source_hash(built_with_cuda())
        if built != current:
            raise ExtensionError(
                f"torchmpm._C is stale: it was built from csrc/ sources with hash {built}, but csrc/ now "
                f"hashes to {current}; rebuild it: {BUILD_HINT}")
    check_material_table()


def check_material_table() -> None:
    """The kernels' material table (names, kinds, parameter counts, lane paths) and packed plastic
    parameter layout against :mod:`torchmpm.materials.table`'s records.

    Raises:
        ExtensionError: naming the first column that differs, with both sides.
    """
    ops = torch.ops.torchmpm
    if not hasattr(ops, "material_kinds"):
        raise ExtensionError(f"torchmpm._C is stale (it has no material table); rebuild it: {BUILD_HINT}")
    columns = (("names", tuple(ops.material_names()), MATERIALS),
               ("kinds", tuple(ops.material_kinds()), tuple(m.kind for m in MODELS)),
               ("parameter counts", tuple(ops.material_param_counts()), tuple(len(m.params()) for m in MODELS)),
               ("lane paths", tuple(bool(b) for b in ops.material_lane_paths()), tuple(m.lanes for m in MODELS)),
               ("plastic parameter layout", tuple(ops.plastic_param_names()), PLASTIC_PARAMS))
    for what, kernels, python in columns:
        if kernels != python:
            raise ExtensionError(f"torchmpm._C's material {what} {kernels} differ from torchmpm/materials/table.py's "
                                 f"{python}; the two tables must agree (rebuild after changing either: {BUILD_HINT})")
    check_collider_layout()


def check_collider_layout() -> None:
    """Raise ExtensionError where the kernels' collider layout differs from the shape classes'."""
    from ..colliders.packing import check_kernel_layout  # here: the package is not needed to import extension

    if not hasattr(torch.ops.torchmpm, "collider_layout"):
        raise ExtensionError(f"torchmpm._C is stale (it has no collider layout); rebuild it: {BUILD_HINT}")
    try:
        check_kernel_layout(torch.ops.torchmpm.collider_layout())
    except ValueError as e:
        raise ExtensionError(f"torchmpm._C: {e}; rebuild it, or make the two agree: {BUILD_HINT}") from e


def try_load() -> Optional[ExtensionError]:
    """:func:`load`, keeping the error instead of raising it; returns it (None when loaded)."""
    global _load_error, _loaded
    try:
        load()
    except ExtensionError as e:
        _load_error, _loaded = e, False
        return e
    _load_error, _loaded = None, True
    return None


def refuse(error: ExtensionError) -> None:
    """Mark the loaded extension unusable with ``error`` (a check after loading failed)."""
    global _load_error, _loaded
    _load_error, _loaded = error, False


def available() -> bool:
    """Whether the compiled kernels are loaded and current."""
    return _loaded


def require(what: str = "torchmpm.mpm_step") -> None:
    """Raise the reason the extension is unavailable, prefixed with what needed it."""
    if not _loaded:
        err = _load_error or ExtensionError(f"torchmpm._C was not loaded; {BUILD_HINT}")
        raise ExtensionError(f"{what} needs the compiled kernels, which are unavailable: {err} "
                             f"(the pure-PyTorch torchmpm.reference.mpm_step works without them)") from err


def built_with_cuda() -> bool:
    """Whether the loaded extension contains the CUDA kernels (False when it is not loaded)."""
    if not hasattr(torch.ops.torchmpm, "built_with_cuda"):
        return False
    return bool(torch.ops.torchmpm.built_with_cuda())
