"""``bench datasets check``: a dataset's layout, per-sequence counts and problems
(:func:`topobench.harness.commands.dataset_tools.check_dataset`)."""

from __future__ import annotations

import argparse

from topobench.cli._common import Parser, Subparsers


def add_parser(sub: Subparsers) -> None:
    dsp = sub.add_parser("datasets", help="dataset tools")
    dsub = dsp.add_subparsers(dest="datasets_command", metavar="ACTION", parser_class=Parser, required=True)
    dc = dsub.add_parser("check", help="validate a dataset's layout and print per-sequence counts and problems")
    dc.add_argument("--dataset", required=True)
    dc.add_argument("--data-root", help="where the dataset lies (else $TOPOBENCH_DATA_<NAME>)")
    dc.add_argument("--set", action="append", metavar="KEY=VALUE", help="dataset.* overrides (e.g. split)")
    dc.set_defaults(func=cmd_datasets_check)


def cmd_datasets_check(args: argparse.Namespace) -> int:
    """Validate a dataset's layout: per sequence its role, frames, time span, trajectory length, problems."""
    from tabulate import tabulate

    from topobench.harness.commands.dataset_tools import check_dataset

    check = check_dataset(args.dataset, args.set or [], args.data_root)
    print(f"{check.name}: tolerances ({check.tolerances[0]:g} m, {check.tolerances[1]:g}°), "
          f"query stride {check.query_stride}")
    print(tabulate(check.rows, headers=["sequence", "role", "frames", "time span [s]", "trajectory [m]"]))
    for note in check.notes:
        print(f"note: {note}")
    print("problems: " + ("none" if not check.problems else f"{len(check.problems)}"))
    for line in check.problems:
        print(f"  {line}")
    return 0
