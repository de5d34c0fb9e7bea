"""``bench weights``: what each registered plugin's weight files are, where they are looked for, verify and fetch
(``topobench.harness.commands.weights_admin`` iterates the registry, so a third-party plugin's weights appear too)."""

from __future__ import annotations

import argparse
import sys

from topobench.cli._common import Subparsers
from topobench.harness.errors import UserError


def add_parser(sub: Subparsers) -> None:
    wt = sub.add_parser("weights", help="official model weights: what each preset needs, where it looks, verify")
    wt.add_argument("action", choices=["list", "verify", "fetch"],
                    help="list: what each preset needs and where it looks; verify: checksum + strict load of the "
                    "files found; fetch: download the --preset files that have a direct URL (not with "
                    "TOPOBENCH_OFFLINE set)")
    wt.add_argument("--preset", help="comma list of presets (default: all)")
    wt.set_defaults(func=cmd_weights)


def cmd_weights(args: argparse.Namespace) -> int:
    """``bench weights list`` (what each preset needs, where it looks, found or not), ``verify`` and ``fetch``,
    for every registered plugin's weight files (``topobench.harness.commands.weights_admin``)."""
    from tabulate import tabulate

    from topobench.harness.commands import weights_admin as WA
    from topobench.harness.host.registry import get_registry

    reg = get_registry()
    presets = args.preset.split(",") if args.preset else None
    if args.action == "fetch":
        if not args.preset:
            raise UserError("bench weights fetch: name the presets to download with --preset (e.g. cosplace512)")
        for e, spec in WA.weight_entries(reg, presets):   # one by one, so each download is reported as it ends
            res = WA.fetch_one(e, spec, line=lambda t: print(t, file=sys.stderr))
            print(f"{e.name}: {res.path}" if res.fetched else f"{e.name}: already present at {res.path}")
        return 0
    if args.action == "list":
        rows = [r.cells() for r in WA.list_weights(reg, presets)]
        print(tabulate(rows, headers=["kind", "preset", "file", "found at", "published at", "licence"]))
        from topobench.plugins.weights import weights_dir

        print(f"\nsearch order: --set descriptor.weights=PATH (ff3d.weights for FF3D models), "
              f"{weights_dir()}/<preset>/<file>, $TORCH_HOME/hub/checkpoints/<file>, then the Hugging Face cache "
              "(models published there)")
        return 0
    checks = WA.verify_weights(reg, presets)
    print(tabulate([c.cells() for c in checks], headers=["kind", "preset", "file", "checksum", "architecture"]))
    return 1 if any(c.failed for c in checks) else 0
