"""Old import paths kept for one release after a module moved: importing one warns once and yields the new
module itself (the same object, so ``monkeypatch`` and ``isinstance`` see one module)."""

from __future__ import annotations

import importlib
import sys
import warnings
from types import ModuleType

__all__ = ["moved"]


def _caller_level(old: str) -> int:
    """The ``stacklevel`` (for a warning issued in :func:`moved`) of the first frame outside the old module and
    the import machinery (``importlib.import_module`` included): the ``import`` statement that named the old
    path, so that Python's default filters show the warning where that statement is written. ``warnings``
    itself passes over the frozen ``importlib._bootstrap`` frames, so they are not counted."""
    frame = sys._getframe(2)    # the old module's body, which called moved()
    level = 2
    while frame is not None:
        internal = frame.f_code.co_filename.startswith("<frozen importlib")
        if not internal and frame.f_globals.get("__name__") not in (old, "importlib"):
            break
        frame = frame.f_back
        level += 0 if internal else 1
    return level


def moved(old: str, new: str) -> ModuleType:
    """Make the module being imported as ``old`` the module ``new``, with a :class:`DeprecationWarning` naming
    both; called as the whole body of the old module."""
    warnings.warn(f"{old} has moved to {new}; the old path is an alias kept for one release",
                  DeprecationWarning, stacklevel=_caller_level(old))
    module = importlib.import_module(new)
    sys.modules[old] = module
    return module
