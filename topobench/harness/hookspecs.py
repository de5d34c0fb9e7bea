"""Hook specifications of the topobench plugin host (pluggy; modelled on ``tox/plugin/spec.py``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:
    from topobench.harness.registry import Registry

hookspec = pluggy.HookspecMarker("topobench")
hookimpl = pluggy.HookimplMarker("topobench")
"""Decorator for plugin hook implementations (``topobench.hookimpl``): ``@hookimpl def topobench_register(...)``."""


@hookspec
def topobench_register(registry: "Registry") -> None:
    """Register descriptors, FF3D models, methods and datasets.

    Fires once per plugin when the registry is first built (at the first command that needs plugins), for
    the built-in plugin and then for every entry point of the group ``topobench``, in that order. Call
    ``registry.add_descriptor/add_ff3d/add_method/add_dataset(name, factory, conf=...)``; a factory may be
    a ``"module:attribute"`` string, imported only when the plugin is first used. ``weights=[WeightSpec, …]``
    (``topobench.plugins.weights``) declares the files it needs, which ``bench weights`` lists, verifies and
    fetches.
    """
