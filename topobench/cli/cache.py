"""``bench cache``: inspect or clear the artifact cache (:class:`topobench.harness.store.cache.Cache`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from topobench.cli._common import Subparsers
from topobench.harness.errors import UserError


def add_parser(sub: Subparsers) -> None:
    c = sub.add_parser("cache", help="inspect or clear the artifact cache")
    c.add_argument("action", choices=["info", "clear"])
    c.add_argument("--kind", help="with clear: only this kind (descriptors, maps, ...)")
    c.add_argument("--cache-dir")
    c.set_defaults(func=cmd_cache)


def cmd_cache(args: argparse.Namespace) -> int:
    from topobench.harness.store.cache import Cache

    cache = Cache(Path(args.cache_dir) if args.cache_dir else None)
    if cache.root.exists() and not cache.root.is_dir():
        raise UserError(f"--cache-dir {cache.root}: exists and is not a directory")
    if args.kind is not None and args.action != "clear":
        raise UserError("--kind is for 'bench cache clear'")
    if args.action == "info":
        info = cache.info()
        print(f"cache: {cache.root}")
        for kind, v in info.items():
            print(f"  {kind:16s} {v['entries']:7d} entries  {v['bytes'] / 2**20:9.1f} MiB")
        if not info:
            print("  (empty)")
    else:
        print(f"cleared {cache.clear(args.kind)}")
        if cache.kept:
            print(f"kept {len(cache.kept)} files that the cache did not write (e.g. {cache.kept[0]})")
    return 0
