"""topobench: a plugin-based benchmark harness for topometric visual localization.

Importing this package is cheap: heavy dependencies (torch, model packages, matplotlib, ray) are imported
only by the plugin or command that needs them.
"""

from topobench._version import __version__
from topobench.harness.hookspecs import hookimpl  # ``@hookimpl def topobench_register(registry): ...``

__all__ = ["hookimpl", "__version__", "load_results", "load_frames"]


def __getattr__(name: str):
    """``topobench.load_results`` / ``load_frames`` (the notebook API) import pandas on first use only."""
    if name in ("load_results", "load_frames"):
        from topobench import notebook

        return getattr(notebook, name)
    raise AttributeError(f"module 'topobench' has no attribute {name!r}")
