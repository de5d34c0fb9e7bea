"""``bench datasets check|init|export``: a dataset's layout, per-sequence counts and problems; a template of the
``folder`` layout; a supported dataset written in it (:mod:`topobench.harness.commands.dataset_tools`)."""

from __future__ import annotations

import argparse
import sys

from topobench.cli._common import Parser, Subparsers


def add_parser(sub: Subparsers) -> None:
    dsp = sub.add_parser("datasets", help="dataset tools")
    dsub = dsp.add_subparsers(dest="datasets_command", metavar="ACTION", parser_class=Parser, required=True)
    dc = dsub.add_parser("check", help="validate a dataset's layout and print per-sequence counts and problems")
    dc.add_argument("--dataset", required=True)
    dc.add_argument("--data-root", help="where the dataset lies (else $TOPOBENCH_DATA_<NAME>)")
    dc.add_argument("--set", action="append", metavar="KEY=VALUE", help="dataset.* overrides (e.g. split)")
    dc.set_defaults(func=cmd_datasets_check)
    di = dsub.add_parser("init", help="write a commented dataset.toml template of the 'folder' layout in DIR")
    di.add_argument("directory", metavar="DIR")
    di.set_defaults(func=cmd_datasets_init)
    de = dsub.add_parser("export", help="write a dataset, as a run reads it, in the 'folder' layout")
    de.add_argument("--dataset", required=True, help="e.g. cold, 4seasons, robotcar, synthetic-indoor")
    de.add_argument("--to", default="folder", choices=["folder"], help="the layout to write (default folder)")
    de.add_argument("directory", metavar="DIR", help="where to write it (new or empty)")
    de.add_argument("--data-root", help="where the dataset lies (else $TOPOBENCH_DATA_<NAME>)")
    de.add_argument("--set", action="append", metavar="KEY=VALUE", help="dataset.* overrides (e.g. route_fraction)")
    de.set_defaults(func=cmd_datasets_export)


def cmd_datasets_check(args: argparse.Namespace) -> int:
    """Validate a dataset's layout: per sequence its role, frames, time span, trajectory length, problems."""
    from tabulate import tabulate

    from topobench.harness.commands.dataset_tools import check_dataset

    check = check_dataset(args.dataset, args.set or [], args.data_root)
    if not check.loaded:
        print(f"{check.name}: cannot be loaded; problems: {len(check.problems)}")
        for line in check.problems:
            print(f"  {line}")
        print(f"bench: error: dataset {args.dataset} cannot be loaded ({len(check.problems)} problem(s) above)",
              file=sys.stderr)
        return 2
    print(f"{check.name}: tolerances ({check.tolerances[0]:g} m, {check.tolerances[1]:g}°), "
          f"query stride {check.query_stride}")
    print(tabulate(check.rows, headers=["sequence", "role", "frames", "time span [s]", "trajectory [m]"]))
    for note in check.notes:
        print(f"note: {note}")
    print("problems: " + ("none" if not check.problems else f"{len(check.problems)}"))
    for line in check.problems:
        print(f"  {line}")
    return 0


def cmd_datasets_init(args: argparse.Namespace) -> int:
    """Write the folder layout's commented dataset.toml template."""
    from topobench.harness.commands.dataset_tools import init_folder

    path = init_folder(args.directory)
    print(f"wrote {path}: name your map and query sequence folders in it, then run "
          f"'bench datasets check --dataset folder --data-root {args.directory}'")
    return 0


def cmd_datasets_export(args: argparse.Namespace) -> int:
    """Write a supported dataset in the folder layout."""
    from topobench.harness.commands.dataset_tools import export_dataset

    out = export_dataset(args.dataset, args.directory, args.to, args.set or [], args.data_root)
    print(f"wrote {args.dataset} to {out} (read it with --dataset folder --data-root {out})")
    return 0
