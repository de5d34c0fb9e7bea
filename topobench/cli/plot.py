"""``bench plot``: figures of stored results, and ours' topometric map (:mod:`topobench.harness.commands.outputs`)."""

from __future__ import annotations

import argparse

from topobench.cli._common import DEFAULT_DATASET, DEFAULT_DESCRIPTOR, DEFAULT_FF3D, Parser, Subparsers
from topobench.harness.commands.outputs import PLOTS


def add_parser(sub: Subparsers) -> None:
    pt = sub.add_parser("plot", help="plots of stored results (PNG or SVG by the output suffix)")
    psub = pt.add_subparsers(dest="plot", metavar="PLOT", parser_class=Parser, required=True)
    for name, text in PLOTS.items():
        q = psub.add_parser(name, help=text, description=text)
        q.add_argument("results", nargs="+", help="results directories (or run directories)")
        q.add_argument("--where", action="append", metavar="KEY=VALUE", help="keep runs whose field equals value")
        q.add_argument("--by", default="method", help="group/label field(s) (default method)")
        q.add_argument("-o", "--output", default=f"{name}.png")
        if name == "sweep":
            q.add_argument("--param", required=True, help="the swept field, e.g. config.filter.n_particles")
            q.add_argument("--metric", default="auc")
        q.set_defaults(func=cmd_plot)
    q = psub.add_parser("map", help="the topometric map of ours: place ellipses, headings, representatives",
                        description="Build (or load from the cache) a method's deployable map and draw it.")
    q.add_argument("--method", default="ours")
    q.add_argument("--descriptor", default=DEFAULT_DESCRIPTOR)
    q.add_argument("--ff3d", default=DEFAULT_FF3D)
    q.add_argument("--dataset", default=DEFAULT_DATASET)
    q.add_argument("--set", action="append", metavar="KEY=VALUE")
    q.add_argument("-o", "--output", default="map.png")
    q.set_defaults(func=cmd_plot)


def cmd_plot(args: argparse.Namespace) -> int:
    from topobench.harness.commands import outputs

    if args.plot == "map":
        path = outputs.plot_map(args.output, method=args.method, descriptor=args.descriptor, ff3d=args.ff3d,
                                dataset=args.dataset, sets=args.set or [])
    else:
        path = outputs.plot(args.plot, args.results, args.output, where=args.where or [], by=args.by,
                            param=getattr(args, "param", None), metric=getattr(args, "metric", "auc"))
    print(f"wrote {path}")
    return 0
