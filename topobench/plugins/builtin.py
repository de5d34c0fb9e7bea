"""The built-in plugin: registers the core's own features through the same hook as third-party plugins."""

from __future__ import annotations

from topobench import hookimpl
from topobench.harness.registry import Registry


@hookimpl
def topobench_register(registry: Registry) -> None:
    """Register every built-in descriptor, FF3D model, method and dataset (lazily, by import path)."""
    for register in _REGISTRARS:
        register(registry)


def _methods(registry: Registry) -> None:
    pass


_REGISTRARS = [_methods]
