"""topobench: a plugin-based benchmark harness for topometric visual localization.

Importing this package is cheap: heavy dependencies (torch, model packages, matplotlib, ray) are imported
only by the plugin or command that needs them.
"""

from typing import TYPE_CHECKING

from topobench._version import __version__

if TYPE_CHECKING:
    import pluggy

    hookimpl: pluggy.HookimplMarker
    """Decorator for plugin hook implementations: ``@hookimpl def topobench_register(registry): ...`` (the hook
    specifications are :mod:`topobench.harness.host.hookspecs`). Defined here, so that importing the package or
    a plugin contract loads nothing of the harness; made on first use (pluggy's import costs ~60 ms, which
    ``bench --version`` and ``bench --help`` do not pay)."""

__all__ = ["hookimpl", "__version__", "load_results", "load_frames", "run_grid", "GridOptions", "GridReport"]

#: lazily imported public names → their module
_LAZY = {"load_results": "topobench.notebook", "load_frames": "topobench.notebook",
         "run_grid": "topobench.harness.running.api", "GridOptions": "topobench.harness.running.api",
         "GridReport": "topobench.harness.running.api"}


def __getattr__(name: str):
    """``topobench.hookimpl`` (pluggy's marker), ``topobench.load_results`` / ``load_frames`` (the notebook API)
    and ``run_grid`` (``bench run`` as a call) import their dependencies on first use only."""
    if name == "hookimpl":
        import pluggy

        marker = globals()["hookimpl"] = pluggy.HookimplMarker("topobench")   # one marker per process
        return marker
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'topobench' has no attribute {name!r}")
