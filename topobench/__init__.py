"""topobench: a plugin-based benchmark harness for topometric visual localization.

Importing this package is cheap: heavy dependencies (torch, model packages, matplotlib, ray) are imported
only by the plugin or command that needs them.
"""

import pluggy

__version__ = "0.1.0"

hookimpl = pluggy.HookimplMarker("topobench")
"""Decorator for plugin hook implementations: ``@hookimpl def topobench_register(registry): ...``."""

__all__ = ["hookimpl", "__version__"]
