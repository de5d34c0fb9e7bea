"""``bench world preview``: a synthetic world at a glance
(:func:`topobench.harness.commands.dataset_tools.preview_world`)."""

from __future__ import annotations

import argparse

from topobench.cli._common import DEFAULT_DATASET, Parser, Subparsers


def add_parser(sub: Subparsers) -> None:
    w = sub.add_parser("world", help="synthetic-world tools")
    wsub = w.add_subparsers(dest="world_command", metavar="ACTION", parser_class=Parser)
    wp = wsub.add_parser("preview", help="top-down map, traversals and sample images as one PNG")
    wp.add_argument("--dataset", default=DEFAULT_DATASET)
    wp.add_argument("--set", action="append", metavar="KEY=VALUE")
    wp.add_argument("-o", "--output", default="preview.png")
    wp.set_defaults(func=cmd_world_preview)


def cmd_world_preview(args: argparse.Namespace) -> int:
    from topobench.harness.commands.dataset_tools import preview_world

    print(f"wrote {preview_world(args.dataset, args.output, args.set or [])}")
    return 0
