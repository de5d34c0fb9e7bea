"""What the command modules share: the one-line-error parser class and the defaults of the grid flags."""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn

from topobench.harness.errors import UserError
from topobench.harness.running.api import DEFAULT_DATASET, DEFAULT_DESCRIPTOR, DEFAULT_FF3D, DEFAULT_METHODS

__all__ = ["Parser", "DEFAULT_METHODS", "DEFAULT_DESCRIPTOR", "DEFAULT_FF3D", "DEFAULT_DATASET", "to_stderr",
           "Subparsers", "add_grid_flags"]

#: what each command module's ``add_parser`` receives (``ArgumentParser.add_subparsers``'s result)
Subparsers = argparse._SubParsersAction


class Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line (``bench: error: …``, exit code 2)."""

    def error(self, message: str) -> NoReturn:
        raise UserError(f"{message} (see '{self.prog} --help')")


def add_grid_flags(parser: argparse.ArgumentParser, out_help: str, *, quiet: bool = False) -> None:
    """The grid flags a command that runs a grid shares with ``bench run`` (without their help texts):
    ``--set``, ``--out``, ``--workers`` (and ``--quiet``), where the data and the cache lie, GPUs, Ray."""
    parser.add_argument("--set", action="append", metavar="KEY=VALUE")
    parser.add_argument("--out", help=out_help)
    parser.add_argument("--workers", default="auto")
    if quiet:
        parser.add_argument("--quiet", action="store_true")
    for flag in ("--data-root", "--cache-dir", "--gpus", "--ray-address"):
        parser.add_argument(flag)
    parser.add_argument("--config", metavar="FILE", help="an experiment file (TOML) holding these flags and the "
                        "--set overrides ([set.SECTION] tables); flags given here override it")
    parser.set_defaults(experiment_config=True)


def to_stderr(text: str) -> None:
    """The ``line`` callback of the library calls: progress notes and failures go to stderr."""
    print(text, file=sys.stderr)
