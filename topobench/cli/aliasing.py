"""``bench aliasing``: the perceptual-aliasing case study (:func:`topobench.harness.studies.aliasing.study`)."""

from __future__ import annotations

import argparse

from topobench.cli import _common as C
from topobench.harness.errors import UserError


def add_parser(sub: C.Subparsers) -> None:
    al = sub.add_parser("aliasing", help="the perceptual-aliasing case study (episodes from VPR + ground truth)",
                        description="Find perceptual-aliasing episodes without running any localization method "
                        "(frames with a map image within tolerance of the true pose but none among the K globally "
                        "retrieved), then run ours and vpr-ff3d on the whole query and compare them over the "
                        "episode window (paper sec:experiments:pa). On COLD use --dataset cold-aliasing "
                        "--query seq2_cloudy1 (map Seq2 cloudy2).")
    al.add_argument("--dataset", default=C.DEFAULT_DATASET)
    al.add_argument("--query", help="the query sequence to analyse (required, here or in --config's file)")
    al.add_argument("--descriptor", default=C.DEFAULT_DESCRIPTOR)
    al.add_argument("--ff3d", default=C.DEFAULT_FF3D)
    al.add_argument("--seeds", default="0,1,2", help="seeds of ours (default 0,1,2)")
    al.add_argument("--k", type=int, help="retrieved references (default: the config's references.k, 9)")
    al.add_argument("--min-length", type=int, default=3, help="shortest episode in frames (default 3)")
    al.add_argument("--max-gap", type=int, default=2, help="non-aliased frames bridged inside an episode (default 2)")
    al.add_argument("--context", type=int, default=20, help="frames of context each side of the episode (default 20)")
    al.add_argument("--min-distance", type=float, default=0.0,
                    help="stricter: every retrieved image also ≥ this many metres from the true pose (default 0: off)")
    al.add_argument("--episode", type=int, default=0, help="which episode to analyse, longest first (default 0)")
    C.add_grid_flags(al, "output directory (default results/aliasing-<dataset>-<query>)", quiet=True)
    al.set_defaults(func=cmd_aliasing)


def cmd_aliasing(args: argparse.Namespace) -> int:
    """The perceptual-aliasing case study (``sec:experiments:pa``): episodes from ground truth and global VPR
    only, then ours and vpr-ff3d on the whole query, compared over the episode window."""
    from topobench.harness.running.api import GridOptions
    from topobench.harness.studies.aliasing import study

    if not args.query:
        raise UserError("bench aliasing: --query is required (the query sequence to analyse), on the command line "
                        "or as query = \"NAME\" in the --config file")
    grid = GridOptions.of(args, dataset=args.dataset, query=args.query, out="results")
    res = study(args.dataset, args.query, k=args.k, min_length=args.min_length, max_gap=args.max_gap,
                context=args.context, min_distance=args.min_distance, episode=args.episode, out=args.out,
                options=grid, line=C.to_stderr)
    if getattr(args, "experiment", None):   # the resolved experiment beside the study: --config reruns it
        from topobench.cli.experiment import write_resolved

        write_resolved(args.experiment, [res.path.parent, *(r.path for r in res.results)])
    print(res.text)
    if not res.episodes:
        print(f"no aliasing episode on this query: nothing to compare (wrote {res.path})")
    return res.exit_code
