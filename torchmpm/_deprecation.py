"""The warning of a module kept for one release at its old path (a re-export shim)."""
from __future__ import annotations

import importlib
import os
import sys
import warnings

_PACKAGE = os.path.dirname(os.path.abspath(__file__)) + os.sep
_IMPORTLIB = os.path.dirname(os.path.abspath(importlib.__file__)) + os.sep


def _is_import_machinery(filename: str) -> bool:
    # The frames between the user's import and the shim: importlib's and torchmpm's own (its __getattr__).
    return filename.startswith("<frozen ") or os.path.abspath(filename).startswith((_PACKAGE, _IMPORTLIB))


def _is_bootstrap(filename: str) -> bool:
    return "importlib" in filename and "_bootstrap" in filename  # what warnings.warn skips when counting


def warn_moved(old: str, new: str) -> None:
    """Warn (DeprecationWarning) that module ``old`` moved to ``new``, attributed to the code that imported ``old``.

    Attributing it to the importer's line is what makes Python's default filters
    show it for code run as ``__main__``.
    """
    frame, level = sys._getframe(1), 2
    while frame is not None and _is_import_machinery(frame.f_code.co_filename):
        # warnings.warn itself passes over importlib._bootstrap frames: count only the others.
        level += not _is_bootstrap(frame.f_code.co_filename)
        frame = frame.f_back
    warnings.warn(f"{old} is deprecated and will be removed in the next release: import from {new} instead",
                  DeprecationWarning, stacklevel=level)
