"""``bench ablation``: one of the paper's sweeps, its table and figure
(:func:`topobench.harness.studies.sweeps.run`)."""

from __future__ import annotations

import argparse

from topobench.cli._common import (
    DEFAULT_DATASET,
    DEFAULT_DESCRIPTOR,
    DEFAULT_FF3D,
    Subparsers,
    add_grid_flags,
    to_stderr,
)


def add_parser(sub: Subparsers) -> None:
    from topobench.harness.studies.sweeps import names

    ab = sub.add_parser("ablation", help="a paper sweep (particles, alpha, diversity, descriptor, ff3d; references: "
                        "d_min, not in the paper) + figure",
                        description="Run one of the paper's sweeps through the scheduler and caches, write its table "
                        "and figure under --out, and say what was skipped or reduced.")
    ab.add_argument("sweep", nargs="?", choices=names(), help="the sweep (required, here or as sweep = \"NAME\" in "
                    "the --config file)")
    ab.add_argument("--values", help="comma list replacing the sweep's values / plugins (labelled reduced)")
    for flag, default in (("--method", "ours"), ("--descriptor", DEFAULT_DESCRIPTOR), ("--ff3d", DEFAULT_FF3D),
                          ("--dataset", DEFAULT_DATASET), ("--query", ""), ("--seeds", "0,1,2")):
        ab.add_argument(flag, default=default, help=f"as for run (default {default or 'all'})")
    add_grid_flags(ab, "results directory (default results/ablation-<sweep>)")
    ab.set_defaults(func=cmd_ablation)


def cmd_ablation(args: argparse.Namespace) -> int:
    """A paper sweep through the scheduler and caches: its table (markdown) and figure (PNG and SVG)."""
    from topobench.harness.errors import UserError
    from topobench.harness.running.api import GridOptions
    from topobench.harness.studies import sweeps

    if not args.sweep:
        raise UserError(f"bench ablation: which sweep? one of {', '.join(sweeps.names())}, on the command line or as "
                        "sweep = \"NAME\" in the --config file")
    result = sweeps.run(args.sweep, args.values, GridOptions.of(args, out="results"), out=args.out,
                        line=to_stderr)
    if not result.results:
        return result.exit_code
    if getattr(args, "experiment", None):   # the resolved experiment beside the sweep: --config reruns it
        from topobench.cli.experiment import write_resolved

        write_resolved(args.experiment, [result.table_path.parent if result.table_path else None,
                                         *(r.path for r in result.results)])
    print(result.text)
    print(f"\nwrote {result.table_path}" + "".join(f", {f}" for f in result.figures))
    return result.exit_code
