"""``bench leaderboard``: stored results in the paper's Table 2 layout
(:func:`topobench.harness.commands.outputs.leaderboard`)."""

from __future__ import annotations

import argparse

from topobench.cli._common import Subparsers


def add_parser(sub: Subparsers) -> None:
    lb = sub.add_parser("leaderboard", help="aggregate stored results into the paper's Table 2 layout")
    lb.add_argument("results", nargs="+", help="results directories (or run directories)")
    lb.add_argument("--format", default="markdown", choices=["markdown", "latex", "csv", "json", "html", "plain"])
    lb.add_argument("--by", default="", help="comma list of run fields to break rows down by, e.g. query (rows are "
                    "always one per method, descriptor, FF3D model and differing config value; a row aggregates "
                    "over seeds and starts)")
    lb.add_argument("--merge", default="", help="comma list of row fields to average over instead: descriptor, "
                    "ff3d, config, method (the output says what it merged)")
    lb.add_argument("--where", action="append", metavar="KEY=VALUE", help="keep runs whose field equals value")
    lb.add_argument("--matrix", metavar="ROWS,COLS", help="a ROWS × COLS matrix per method instead (the "
                    "descriptor × FF3D matrix: descriptor,ff3d)")
    lb.add_argument("--metric", default="auc_avg", help="the matrix's cell value (default auc_avg: the mean over "
                    "datasets of per-dataset AUCs; other metrics need one dataset)")
    lb.add_argument("--latency", action="store_true", help="add online latency per frame (total and FF3D) and "
                    "the share of frames whose metric observation failed (FF3D or alignment) columns")
    lb.add_argument("--ci", type=float, metavar="LEVEL", help="bootstrap confidence intervals at LEVEL percent "
                    "over seeds, starts and frames (e.g. 95; the paper reports none)")
    lb.set_defaults(func=cmd_leaderboard)


def cmd_leaderboard(args: argparse.Namespace) -> int:
    from topobench.harness.commands.outputs import leaderboard

    by = [b for b in (args.by or "").split(",") if b]
    merge = [m for m in (args.merge or "").split(",") if m]
    board = leaderboard(args.results, by=by, where=args.where or [], matrix=args.matrix, metric=args.metric,
                        latency=args.latency, ci=args.ci, fmt=args.format, merge=merge)
    print(board.text)
    return 0
