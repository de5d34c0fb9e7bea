"""The ``bench`` command: one module per command (its parser and a thin handler over a library call), and
the shared error handling.

Each module of this package has ``add_parser(subparsers)``, which adds its command and sets its handler
(``func``); the handler calls the library (:func:`topobench.run_grid`, :mod:`topobench.harness.studies.sweeps`,
:mod:`topobench.harness.studies.aliasing`, :mod:`topobench.harness.commands.outputs`, …) and
prints what it returns. Plugins add their own commands through the ``topobench_add_commands`` hook.

Exit codes: 0 success; 1 a run failed (or an internal error: one line, ``--debug`` for the traceback);
2 a user error (one line ``bench: error: …``) or a refused file-system operation; 130 interrupted (Ctrl-C),
143 ended by SIGTERM, 129 by SIGHUP (each one line, temporary directories removed, as for Ctrl-C).
"""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Sequence

from topobench._version import __version__
from topobench.cli import (
    ablation,
    aliasing,
    cache,
    datasets,
    leaderboard,
    perf,
    plot,
    plugins,
    report,
    run,
    weights,
    world,
)
from topobench.cli._common import Parser
from topobench.harness.errors import UserError

__all__ = ["main", "build_parser", "COMMANDS"]

#: the entry-point group of third-party plugins (:data:`topobench.harness.host.registry.ENTRY_POINT_GROUP`, repeated
#: here so that ``bench --help`` need not import the registry; a test keeps the two equal)
PLUGIN_GROUP = "topobench"

#: the built-in command modules, in the order ``bench --help`` lists them
COMMANDS = (run, leaderboard, ablation, aliasing, plot, report, plugins, cache, weights, perf, datasets, world)


def build_parser(*, plugin_commands: bool = True) -> argparse.ArgumentParser:
    """``bench``'s parser: the built-in commands, then those the plugins add (``topobench_add_commands``)."""
    p = Parser(prog="bench", description="topobench: benchmark topometric visual localization "
               "(VPR descriptor × FF3D model × method × dataset).")
    p.add_argument("--version", action="version", version=f"topobench {__version__}")
    p.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for module in COMMANDS:
        module.add_parser(sub)
    p.builtin_commands = frozenset(sub.choices)   # before the plugins' commands (main's start-up shortcut)
    if plugin_commands:
        from topobench.harness.host.registry import get_registry

        get_registry().call_each("topobench_add_commands", subparsers=sub)
    return p


def _needs_plugin_commands(argv: Sequence[str], builtin: frozenset[str]) -> bool:
    """Whether parsing ``argv`` needs the commands that plugins add, which means building the plugin registry
    (importing every plugin: most of ``bench``'s start-up time). Not for a built-in command (its handler builds
    the registry if it needs it) or ``--version``; for top-level help only when a third-party plugin is
    installed (the built-in plugins add no command); for any other name, which may be a plugin's command; and
    for ``bench plugins``, which must show a plugin whose command hook is broken as broken."""
    command = next((a for a in argv if not a.startswith("-")), None)
    if command is not None:
        return command not in builtin or command == "plugins"
    if "--version" in argv:
        return False
    from importlib.metadata import entry_points

    return bool(entry_points(group=PLUGIN_GROUP))


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``bench`` with ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    from topobench.harness.running.lifecycle import install

    install()
    try:
        from topobench.cli.experiment import parse_args

        parser = build_parser(plugin_commands=False)
        if _needs_plugin_commands(argv, parser.builtin_commands):
            parser = build_parser()
        args = parse_args(parser, argv)   # with --config FILE: the file's values are the defaults, flags win
        if not getattr(args, "func", None):
            parser.print_help()
            return 0 if not argv else 2
        return int(args.func(args) or 0)
    except UserError as exc:
        if debug:
            traceback.print_exc()
        print(f"bench: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        from topobench.harness.running.lifecycle import exit_status

        code, text = exit_status()
        print(text, file=sys.stderr)
        return code
    except BaseException as exc:  # noqa: BLE001 - one line for the user; --debug shows the traceback
        from topobench.harness.running.lifecycle import exit_status, interrupted

        if interrupted():  # a worker died of the same Ctrl-C (a broken pool): the interrupt is what happened
            code, text = exit_status()
            print(text, file=sys.stderr)
            return code
        if isinstance(exc, SystemExit):
            raise
        if debug:
            traceback.print_exc()
        if isinstance(exc, OSError):  # the file system said no (permissions, full disk, a file for a directory)
            where = f": {exc.filename}" if exc.filename else ""
            print(f"bench: error: {exc.strerror or exc}{where}", file=sys.stderr)
            return 2
        print(f"bench: internal error: {type(exc).__name__}: {_one_line(exc)} (rerun with --debug for the "
              "traceback)", file=sys.stderr)
        return 1


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())
