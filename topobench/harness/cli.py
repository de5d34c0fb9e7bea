"""The ``bench`` command: a thin layer over library functions that return objects."""

from __future__ import annotations

import argparse
import os
import sys
import time
import traceback
from collections.abc import Sequence
from pathlib import Path

from topobench import __version__
from topobench.harness.errors import UserError

__all__ = ["main"]

DEFAULT_METHODS = "ours,allom,vpr-ff3d"
DEFAULT_DESCRIPTOR = "effnet-gem"
DEFAULT_FF3D = "opencv-sfm"
DEFAULT_DATASET = "synthetic-indoor"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit code 2
        raise UserError(f"{message} (see '{self.prog} --help')")


class ProgressPrinter:
    """Progress lines on stderr: redrawn in place on a terminal, sparse and plain otherwise (CI)."""

    def __init__(self, stream=None, quiet: bool = False) -> None:
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() and not os.environ.get("CI")
        self.quiet = quiet
        self._last: dict[str, float] = {}

    def __call__(self, label: str, done: int, total: int) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        if self.tty:
            self.stream.write(f"\r\033[K  {label}: {done}/{total}")
            if done >= total:
                self.stream.write("\n")
            self.stream.flush()
        elif done >= total or now - self._last.get(label, 0) > 20:
            self._last[label] = now
            self.stream.write(f"  {label}: {done}/{total}\n")
            self.stream.flush()

    def line(self, text: str) -> None:
        if not self.quiet:
            self.stream.write(text + "\n")
            self.stream.flush()


def _seeds(text: str) -> list[int]:
    try:
        return [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise UserError(f"--seeds {text!r}: expected comma-separated integers, e.g. 0,1,2") from None


def cmd_run(args: argparse.Namespace) -> int:
    from topobench.harness.cache import Cache
    from topobench.harness.config import PLUGIN_SECTIONS, format_config, parse_sets, resolve
    from topobench.harness.grid import expand_grid, split_list
    from topobench.harness.registry import get_registry
    from topobench.harness.results import iter_results
    from topobench.harness.runner import Resolved, RunSpec, execute_run
    from topobench.harness.scheduler import parse_gpus, run_grid

    registry = get_registry()
    sets = parse_sets(args.set or [])
    resolve({k: v for k, v in sets.items() if k.split(".")[0] not in PLUGIN_SECTIONS})  # fail fast
    if args.data_root:
        sets.setdefault("dataset.data_root", args.data_root)
    methods, descs = split_list(args.method), split_list(args.descriptor)
    ff3ds, datasets = split_list(args.ff3d), split_list(args.dataset)
    if args.show_config:
        res = Resolved(RunSpec(methods[0], descs[0], ff3ds[0], datasets[0], "", 0, sets), registry)
        print(format_config(res.core, res.plugin_conf))
        return 0
    progress = ProgressPrinter(quiet=args.quiet)
    datasets_cache: dict = {}

    def queries_of(name: str) -> list[str]:
        res = Resolved(RunSpec(methods[0], descs[0], ff3ds[0], name, "", 0, sets), registry)
        ds = res.entries["dataset"].create(**res.overrides["dataset"])
        datasets_cache[name] = ds
        return [q.name for q in ds.query_sequences()]

    for name in datasets:
        registry.get("dataset", name)
        queries_of(name)  # creates (generates, if needed) each dataset once, in this process
    specs = expand_grid(registry, methods=methods, descriptors=descs, ff3ds=ff3ds, datasets=datasets,
                        queries=split_list(args.query) or None, seeds=_seeds(args.seeds), sets=sets,
                        dataset_factory=queries_of)
    out = Path(args.out)
    cache = Cache(Path(args.cache_dir) if args.cache_dir else None, enabled=not args.no_cache,
                  overwrite=args.overwrite)
    gpus = parse_gpus(args.gpus)
    if args.workers == "auto":
        workers = min(os.cpu_count() or 1, 4)
    else:
        try:
            workers = max(1, int(args.workers))
        except ValueError:
            raise UserError(f"--workers {args.workers!r}: expected a number or 'auto'") from None
    workers = len(gpus) if gpus else workers
    progress.line(f"bench run: {len(specs)} run(s) → {out}/  (cache: {cache.root}; "
                  f"{'GPUs ' + ','.join(gpus) if gpus else str(workers) + ' worker(s)'})")
    t0 = time.perf_counter()
    failed: list[tuple[str, str]] = []
    done = []
    if workers > 1 or gpus:
        report = run_grid(specs, out_dir=out, cache_kw={"root": cache.root, "enabled": cache.enabled,
                                                         "overwrite": cache.overwrite},
                          workers=workers, gpus=gpus, retries=args.retries, rerun=args.rerun,
                          line=progress.line, datasets=datasets_cache)
        done = report.done
        failed = [(s.label(), f"{msg} (log: {log})") for s, msg, log in report.failed]
    objects: dict = {}
    for i, spec in enumerate(specs if workers == 1 and not gpus else [], 1):
        progress.line(f"[{i}/{len(specs)}] {spec.label()}")
        try:
            result = execute_run(spec, out_dir=out, cache=cache, registry=registry, rerun=args.rerun,
                                 progress=progress, objects=objects)
        except Exception as exc:  # noqa: BLE001 - one run's failure never stops the grid
            if args.debug:
                traceback.print_exc()
            failed.append((spec.label(), f"{type(exc).__name__}: {exc}"))
            progress.line(f"    FAILED: {type(exc).__name__}: {exc}")
            continue
        done.append(result)
        m = result.metrics
        progress.line(f"    AUC {m['auc']:.3f}  e_p median {m['ep_median']:.3f} m  e_θ median "
                      f"{m['eth_median']:.2f}°  map {m['map_size_mib']:.1f} MiB  ({result.timing['total_s']:.1f} s)")
    progress.line(f"finished {len(done)} run(s), {len(failed)} failed, in {time.perf_counter() - t0:.1f} s")
    if done:
        from topobench.leaderboard.table import leaderboard, render, results_frame

        ids = {r.run_id for r in done}
        table = leaderboard(results_frame(r for r in iter_results(out) if r.run_id in ids))
        print(render(table, "markdown"))
    for label, msg in failed:
        print(f"failed: {label}: {msg}", file=sys.stderr)
    return 1 if failed else 0


def cmd_leaderboard(args: argparse.Namespace) -> int:
    from topobench.harness.results import iter_results
    from topobench.leaderboard.table import leaderboard, render, results_frame

    where = {}
    for item in args.where or []:
        k, sep, v = item.partition("=")
        if not sep:
            raise UserError(f"malformed --where {item!r}: expected key=value")
        where[k] = v
    by = [b for b in (args.by or "method").split(",") if b]
    df = results_frame(iter_results(*[Path(p) for p in args.results]))
    print(render(leaderboard(df, by=by, where=where), args.format, by=by))
    return 0


def cmd_plugins(args: argparse.Namespace) -> int:
    from tabulate import tabulate

    from topobench.harness.registry import get_registry

    reg = get_registry()
    rows = [(e.kind, e.name, e.package, e.version, e.status_text(), e.description) for e in reg.entries()]
    print(tabulate(rows, headers=["kind", "name", "package", "version", "status", "description"]))
    for label, msg in reg.broken:
        print(f"broken plugin {label}: {msg}")
    return 0


def cmd_cache(args: argparse.Namespace) -> int:
    from topobench.harness.cache import Cache

    cache = Cache(Path(args.cache_dir) if args.cache_dir else None)
    if args.action == "info":
        info = cache.info()
        print(f"cache: {cache.root}")
        for kind, v in info.items():
            print(f"  {kind:16s} {v['entries']:7d} entries  {v['bytes'] / 2**20:9.1f} MiB")
        if not info:
            print("  (empty)")
    else:
        cache.clear(args.kind)
        print(f"cleared {cache.root / (args.kind or '')}")
    return 0


def cmd_world_preview(args: argparse.Namespace) -> int:
    from topobench.datasets.synthetic.preview import preview
    from topobench.harness.config import parse_sets
    from topobench.harness.registry import get_registry

    reg = get_registry()
    entry = reg.get("dataset", args.dataset)
    sets = parse_sets(args.set or [])
    from topobench.harness.config import resolve

    _, plugin = resolve(sets, {"dataset": entry.default_conf()})
    ds = entry.create(**plugin["dataset"])
    if not hasattr(ds, "world"):
        raise UserError(f"dataset {args.dataset!r} is not a synthetic world")
    path = preview(ds, Path(args.output))
    print(f"wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="bench", description="topobench: benchmark topometric visual localization "
                "(VPR descriptor × FF3D model × method × dataset).")
    p.add_argument("--version", action="version", version=f"topobench {__version__}")
    p.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    r = sub.add_parser("run", help="run a grid of localization runs and print the leaderboard",
                       description="Run every combination of the comma lists (and seeds); results go to --out. "
                       "With no arguments: ours, allom and vpr-ff3d on the embedded synthetic-indoor world with "
                       "the offline descriptor and FF3D, seeds 0,1,2.")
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
    r.add_argument("--retries", type=int, default=1, help="retries of a run whose process crashed (default 1)")
    r.add_argument("--show-config", action="store_true", help="print the resolved configuration and exit")
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.set_defaults(func=cmd_run)

    lb = sub.add_parser("leaderboard", help="aggregate stored results into the paper's Table 2 layout")
    lb.add_argument("results", nargs="+", help="results directories (or run directories)")
    lb.add_argument("--format", default="markdown", choices=["markdown", "latex", "csv", "json", "html", "plain"])
    lb.add_argument("--by", default="method", help="comma list of run fields to group by (default method)")
    lb.add_argument("--where", action="append", metavar="KEY=VALUE", help="keep runs whose field equals value")
    lb.set_defaults(func=cmd_leaderboard)

    pl = sub.add_parser("plugins", help="list every registered descriptor, FF3D model, method and dataset")
    pl.set_defaults(func=cmd_plugins)

    c = sub.add_parser("cache", help="inspect or clear the artifact cache")
    c.add_argument("action", choices=["info", "clear"])
    c.add_argument("--kind", help="with clear: only this kind (descriptors, maps, ...)")
    c.add_argument("--cache-dir")
    c.set_defaults(func=cmd_cache)

    w = sub.add_parser("world", help="synthetic-world tools")
    wsub = w.add_subparsers(dest="world_command", metavar="ACTION", parser_class=_Parser)
    wp = wsub.add_parser("preview", help="top-down map, traversals and sample images as one PNG")
    wp.add_argument("--dataset", default=DEFAULT_DATASET)
    wp.add_argument("--set", action="append", metavar="KEY=VALUE")
    wp.add_argument("-o", "--output", default="preview.png")
    wp.set_defaults(func=cmd_world_preview)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 0 if not argv else 2
        return int(args.func(args) or 0)
    except UserError as exc:
        if debug:
            traceback.print_exc()
        print(f"bench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("bench: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
