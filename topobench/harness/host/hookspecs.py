"""Hook specifications of the topobench plugin host (pluggy; modelled on ``tox/plugin/spec.py``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:
    import argparse

    from topobench.harness.specs import PluginRegistry

hookspec = pluggy.HookspecMarker("topobench")


@hookspec
def topobench_register(registry: "PluginRegistry") -> None:
    """Register descriptors, FF3D models, methods and datasets.

    Fires once per plugin when the registry is first built (at the first command that needs plugins), for
    the built-in plugin and then for every entry point of the group ``topobench``, in that order. Call
    ``registry.add_descriptor/add_ff3d/add_method/add_dataset(name, factory, conf=...)``; a factory may be
    a ``"module:attribute"`` string, imported only when the plugin is first used. ``weights=[WeightSpec, …]``
    (``topobench.plugins.weights``) declares the files it needs, which ``bench weights`` lists, verifies and
    fetches.
    """


@hookspec
def topobench_add_commands(subparsers: "argparse._SubParsersAction") -> None:
    """Add commands to ``bench`` (tox-style: a plugin's commands sit beside the built-in ones).

    Fires once per plugin whenever ``bench`` builds its parser, after the built-in commands were added, for
    every plugin of the registry in the order of ``topobench_register``. ``subparsers`` is the result of
    ``ArgumentParser.add_subparsers``: add a command with ``p = subparsers.add_parser(name, help=...)``,
    declare its arguments, and set its handler with ``p.set_defaults(func=handler)``; ``handler(args)``
    returns the exit status (``int``). A handler raising :class:`topobench.harness.errors.UserError` gives the
    usual one-line error (exit 2). A plugin whose hook raises (e.g. a name that is already taken) is
    reported like a broken plugin — a warning, and ``bench`` goes on without it — or is fatal with
    ``TOPOBENCH_STRICT_PLUGINS=1``.
    """
