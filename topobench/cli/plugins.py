"""``bench plugins``: every registered descriptor, FF3D model, method and dataset
(:mod:`topobench.harness.commands.plugins_view`)."""

from __future__ import annotations

import argparse

from topobench.cli._common import Subparsers


def add_parser(sub: Subparsers) -> None:
    pl = sub.add_parser("plugins", help="list every registered descriptor, FF3D model, method and dataset",
                        description="One row per plugin (kind, name, status: ready / needs weights / needs package / "
                        "needs data, description), fitted to the terminal; NAME shows one plugin in full.")
    pl.add_argument("name", nargs="?", help="a plugin's name: its full detail (paths, install hint, licence, weights)")
    pl.add_argument("--kind", choices=["descriptor", "ff3d", "method", "dataset"], help="only plugins of this kind")
    pl.add_argument("--format", default="table", choices=["table", "json"], help="table (default) or json")
    pl.set_defaults(func=cmd_plugins)


def cmd_plugins(args: argparse.Namespace) -> int:
    """``bench plugins [NAME] [--kind K] [--format table|json]``: the table fits the terminal (≤ 100 columns);
    NAME gives one plugin's full detail (paths, install hint, licence, weights)."""
    from topobench.harness.commands import plugins_view as V
    from topobench.harness.commands.weights_admin import weight_entries
    from topobench.harness.host.registry import get_registry

    reg = get_registry()
    if args.name:
        weights: dict = {}
        for e, spec in weight_entries(reg):
            weights.setdefault(e.name, spec)
        infos = [V.detail(e, weights) for e in V.find_entries(reg, args.name, args.kind)]
        print(V.to_json(infos) if args.format == "json" else
              "\n\n".join(V.render_detail(i, V.table_width()) for i in infos))
        return 0
    rows = V.plugin_rows(reg, args.kind)
    if args.format == "json":
        print(V.to_json(rows))
        return 0
    print(V.render_table(rows, V.table_width()))
    for label, msg in reg.broken:
        print(V.render_broken(label, msg, V.table_width()))
    return 0
