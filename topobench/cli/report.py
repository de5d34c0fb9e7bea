"""``bench report``: one static offline HTML page of stored results
(:func:`topobench.harness.commands.outputs.report`)."""

from __future__ import annotations

import argparse

from topobench.cli._common import Subparsers


def add_parser(sub: Subparsers) -> None:
    rp = sub.add_parser("report", help="one static offline HTML page: leaderboards, matrix and plots")
    rp.add_argument("results", nargs="+", help="results directories (or run directories)")
    rp.add_argument("--where", action="append", metavar="KEY=VALUE")
    rp.add_argument("-o", "--output", default="report.html")
    rp.add_argument("--title", default="topobench report")
    rp.set_defaults(func=cmd_report)


def cmd_report(args: argparse.Namespace) -> int:
    from topobench.harness.commands.outputs import report

    path = report(args.results, args.output, where=args.where or [], title=args.title)
    print(f"wrote {path} (figures in {path.parent / (path.stem + '_files')})")
    return 0
