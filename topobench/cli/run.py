"""``bench run``: a grid of localization runs and its leaderboard (:func:`topobench.harness.running.api.run_grid`)."""

from __future__ import annotations

import argparse
import sys

from topobench.cli._common import DEFAULT_DATASET, DEFAULT_DESCRIPTOR, DEFAULT_FF3D, DEFAULT_METHODS, Subparsers


def add_parser(sub: Subparsers) -> None:
    r = sub.add_parser("run", help="run a grid of localization runs and print the leaderboard",
                       description="Run every combination of the comma lists (and seeds); results go to --out. "
                       "With no arguments: ours, ours-headings, allom and vpr-ff3d on the embedded synthetic-indoor "
                       "world with the offline descriptor and FF3D, seeds 0,1,2.")
    r.add_argument("--method", default=DEFAULT_METHODS, help=f"comma list (default {DEFAULT_METHODS})")
    r.add_argument("--descriptor", default=DEFAULT_DESCRIPTOR, help=f"comma list (default {DEFAULT_DESCRIPTOR})")
    r.add_argument("--ff3d", default=DEFAULT_FF3D, help=f"comma list (default {DEFAULT_FF3D})")
    r.add_argument("--dataset", default=DEFAULT_DATASET, help=f"comma list (default {DEFAULT_DATASET})")
    r.add_argument("--query", default="", help="comma list of query sequences (default: all of the dataset)")
    r.add_argument("--seeds", default="0,1,2", help="comma list of seeds (default 0,1,2)")
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a config key (repeatable); see --show-config")
    r.add_argument("--data-root", help="where the dataset lies (sets dataset.data_root)")
    r.add_argument("--out", default="results", help="results directory (default ./results)")
    r.add_argument("--cache-dir", help="cache directory (default $TOPOBENCH_CACHE or ~/.cache/topobench)")
    r.add_argument("--no-cache", action="store_true", help="compute everything, store nothing in the cache")
    r.add_argument("--overwrite", action="store_true", help="recompute and replace cache entries")
    r.add_argument("--rerun", action="store_true", help="rerun runs whose result already exists")
    r.add_argument("--workers", default="auto", help="runs in parallel, each in its own process (default auto: "
                   "one per CPU core, at most 4; 1 runs everything in this process)")
    r.add_argument("--gpus", help="comma list of GPU ids or 'auto': one worker per GPU, pinned with "
                   "CUDA_VISIBLE_DEVICES")
    r.add_argument("--executor", default="local", choices=["local", "ray"],
                   help="local (default): worker processes on this machine; ray: tasks on a Ray cluster (optional "
                   "extra 'ray'; without --ray-address a local Ray with --workers CPUs is started)")
    r.add_argument("--ray-address", help="address of an existing Ray cluster (host:port, ray://host:10001 or "
                   "auto); implies --executor ray")
    r.add_argument("--retries", type=int, default=1, help="retries of a run whose process crashed (default 1)")
    r.add_argument("--show-config", action="store_true", help="print the resolved configuration and exit")
    r.add_argument("--format", choices=["text", "toml"], default="text", help="--show-config's format: text "
                   "(default) or toml, a complete experiment file for --config with every default and its comment")
    r.add_argument("--config", metavar="FILE", help="an experiment file (TOML) holding these flags and the --set "
                   "overrides ([set.SECTION] tables); flags given here override it")
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.set_defaults(func=cmd_run, command_parser=r, experiment_config=True)


def cmd_run(args: argparse.Namespace) -> int:
    from topobench.harness.running.api import GridOptions, run_grid

    if args.format != "text" and not args.show_config:
        from topobench.harness.errors import UserError

        raise UserError(f"--format {args.format} is the format of --show-config; add --show-config")
    report = run_grid(GridOptions.of(args))
    if report.config is not None:
        from topobench.cli.experiment import show_config_toml

        print(show_config_toml(args, args.command_parser) if args.format == "toml" else report.config, end=
              "" if args.format == "toml" else "\n")
        return 0
    if getattr(args, "experiment", None):   # the resolved experiment beside the results: --config reruns it
        from topobench.cli.experiment import write_resolved

        write_resolved(args.experiment, [args.out, *(r.path for r in report.results)])
    if report.table:
        print(report.table)
    for label, msg in report.failed:
        print(f"failed: {label}: {msg}", file=sys.stderr)
    return report.exit_code
