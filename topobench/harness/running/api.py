"""The grid as a library call: ``topobench.run_grid(...) -> GridReport`` (what ``bench run`` does).

>>> import topobench
>>> report = topobench.run_grid(method="ours,vpr-ff3d", query="night", seeds="0", out="results")
>>> report.exit_code, len(report.results), report.failed
>>> print(report.table)             # the leaderboard of the finished runs (paper Table 2 layout)

One validation pass comes before any work (no world generated, no model loaded): plugin names, seeds,
config values and their ranges, sweep values, output directories; each error is a one-line
:class:`~topobench.harness.errors.UserError`. Then the datasets are created once in this process, the grid is
expanded (:func:`~topobench.harness.running.grid.expand_grid`) and executed sequentially, by the local scheduler or
on a Ray cluster. A run's failure never stops the grid: it is listed in :attr:`GridReport.failed`.
"""

from __future__ import annotations

import dataclasses
import os
import time
import traceback
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from topobench.harness.errors import UserError

if TYPE_CHECKING:
    from topobench.harness.host.registry import Registry
    from topobench.harness.running.progress import ProgressPrinter
    from topobench.harness.running.runner import RunSpec
    from topobench.harness.store.results import RunResult

__all__ = ["GridOptions", "GridReport", "run_grid", "parse_workers", "DEFAULT_METHODS", "DEFAULT_DESCRIPTOR",
           "DEFAULT_FF3D", "DEFAULT_DATASET"]

DEFAULT_METHODS = "ours,ours-headings,allom,vpr-ff3d"
DEFAULT_DESCRIPTOR = "effnet-gem"
DEFAULT_FF3D = "opencv-sfm"
DEFAULT_DATASET = "synthetic-indoor"
#: the one wording of a query too short to evaluate (``datasets check`` names it, ``bench run`` refuses it)
QUERY_TOO_SHORT = "query with {n} frame(s); at least 2 are needed (the first initialises and is not evaluated)"


@dataclass(frozen=True)
class GridOptions:
    """Everything ``bench run`` takes, with its defaults. Lists are comma lists (as on the command line) or
    sequences of names; ``sets`` are ``KEY=VALUE`` overrides (a list of strings or a mapping)."""

    method: str | Sequence[str] = DEFAULT_METHODS
    descriptor: str | Sequence[str] = DEFAULT_DESCRIPTOR
    ff3d: str | Sequence[str] = DEFAULT_FF3D
    dataset: str | Sequence[str] = DEFAULT_DATASET
    query: str | Sequence[str] = ""
    seeds: str | Sequence[int] = "0,1,2"
    sets: Sequence[str] | Mapping[str, Any] = ()
    data_root: str | None = None
    out: str | os.PathLike[str] = "results"
    cache_dir: str | os.PathLike[str] | None = None
    no_cache: bool = False
    overwrite: bool = False
    rerun: bool = False
    workers: str | int = "auto"
    gpus: str | None = None
    executor: str = "local"
    ray_address: str | None = None
    retries: int = 1
    show_config: bool = False
    quiet: bool = False
    debug: bool = False

    def text(self, name: str) -> str:
        """A list option as the command line spells it (a comma list)."""
        value = getattr(self, name)
        return value if isinstance(value, str) else ",".join(map(str, value))

    def set_items(self) -> list[str]:
        if isinstance(self.sets, Mapping):
            return [f"{k}={v}" for k, v in self.sets.items()]
        return list(self.sets)

    @classmethod
    def of(cls, obj: Any, **changes: Any) -> GridOptions:
        """The options named by the attributes of ``obj`` (an ``argparse.Namespace``: ``--set`` is ``set``)."""
        names = {f.name for f in dataclasses.fields(cls)}
        kw = {n: getattr(obj, n) for n in names if hasattr(obj, n)}
        if getattr(obj, "set", None) is not None:
            kw["sets"] = obj.set
        return cls(**{**kw, **changes})


@dataclass
class GridReport:
    """What a grid left behind: the finished results (read back from the store), the failures as
    ``(run label, message)``, the planned runs, the leaderboard table (markdown) and, with ``show_config``,
    the resolved configuration instead of any run."""

    options: GridOptions
    specs: list[RunSpec] = field(default_factory=list)
    results: list[RunResult] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)
    table: str | None = None
    config: str | None = None

    @property
    def exit_code(self) -> int:
        """``bench run``'s exit status: 1 when a run failed, else 0."""
        return 1 if self.failed else 0


def parse_workers(text: str | int) -> int:
    """``--workers``: an integer ≥ 1 or ``auto`` (one per CPU core, at most 4)."""
    text = str(text)
    if text == "auto":
        return min(os.cpu_count() or 1, 4)
    try:
        workers = int(text)
    except ValueError:
        raise UserError(f"--workers {text!r}: expected an integer ≥ 1 or 'auto'") from None
    if workers < 1:
        raise UserError(f"--workers {text!r}: expected an integer ≥ 1 or 'auto'")
    return workers


def _validate(opts: GridOptions, registry: Registry, variants: Sequence[Mapping[str, str]],
              progress: ProgressPrinter) -> tuple[list[str], list[str], list[str], list[str], list[int], dict]:
    """The validation pass, before any work: every error is one line. Returns the method, descriptor, FF3D
    and dataset lists, the seeds and the raw ``--set`` values."""
    from topobench.harness.host import validate as V
    from topobench.harness.host.config import PLUGIN_SECTIONS, parse_sets, resolve
    from topobench.harness.running.grid import split_list
    from topobench.harness.running.lifecycle import sweep_leftovers
    from topobench.harness.running.runner import Resolved, RunSpec
    from topobench.harness.running.scheduler import parse_gpus

    lists = {}
    for flag, kind in (("--method", "method"), ("--descriptor", "descriptor"), ("--ff3d", "ff3d"),
                       ("--dataset", "dataset")):
        text = opts.text(kind)
        lists[kind] = V.require_names(flag, text, split_list(text))
        for name in lists[kind]:
            registry.get(kind, name)
    seeds = V.parse_seeds(opts.text("seeds"))
    if opts.retries < 0:
        raise UserError(f"--retries {opts.retries}: expected an integer ≥ 0")
    parse_workers(opts.workers)
    if opts.ray_address:
        from topobench.harness.running.ray_executor import check_address

        check_address(opts.ray_address)
    parse_gpus(opts.gpus)
    sets = parse_sets(opts.set_items())
    core_sets = {k: v for k, v in sets.items() if k.split(".")[0] not in PLUGIN_SECTIONS}
    resolve(core_sets)
    for variant in variants:   # the values of a sweep (bench ablation --values)
        if variant:
            try:
                resolve({**core_sets, **variant})
            except UserError as exc:
                raise UserError(f"sweep value: {exc}") from None
    if opts.data_root:
        sets.setdefault("dataset.data_root", opts.data_root)
    queries = split_list(opts.text("query"))
    m, d, f = lists["method"][0], lists["descriptor"][0], lists["ff3d"][0]
    for name in dict.fromkeys(lists["dataset"]):  # dataset keys and query names, without loading any data
        res = Resolved(RunSpec.probe(m, d, f, name, sets), registry)
        for section, entry in res.entries.items():
            V.check_plugin_conf(section, entry.name, entry.load(), res.plugin_conf[section])
        if not opts.show_config:
            try:
                ds = res.entries["dataset"].create(**res.overrides["dataset"])
            except ValueError as exc:
                raise UserError(f"--dataset {name}: {exc}") from None
            known = getattr(ds, "query_names", None)
            known = known() if callable(known) else known
            if queries and known is not None:
                V.check_names("--query", queries, known, f"a query of dataset {name}")
    if not opts.show_config:
        V.writable_dir(Path(opts.out), "--out")
        if not opts.no_cache:
            from topobench.harness.store.cache import Cache

            V.cache_writable(V.writable_dir(Cache(Path(opts.cache_dir) if opts.cache_dir else None).root,
                                            "--cache-dir"))
        for p in sweep_leftovers(Path(opts.out)):
            progress.line(f"removed a leftover of a killed process: {p}")
    return lists["method"], lists["descriptor"], lists["ff3d"], lists["dataset"], seeds, sets


def run_grid(options: GridOptions | None = None, /, *, variants: Sequence[Mapping[str, str]] = ({},),
             with_table: bool = True, **kw: Any) -> GridReport:
    """Validate and execute a grid (``bench run``): every combination of the comma lists and seeds, once per
    variant (extra ``KEY=VALUE`` overrides: a sweep). ``kw`` are :class:`GridOptions` fields (they replace
    those of ``options``). Progress goes to stderr (nothing with ``quiet``); ``with_table`` renders the
    leaderboard of the finished runs into :attr:`GridReport.table`."""
    opts = dataclasses.replace(options, **kw) if options is not None else GridOptions(**kw)
    from topobench.harness.running.progress import ProgressPrinter

    progress = ProgressPrinter(quiet=opts.quiet)
    return _execute(opts, variants, with_table, progress)


def _execute(opts: GridOptions, variants: Sequence[Mapping[str, str]], with_table: bool,
             progress: ProgressPrinter) -> GridReport:
    from topobench.harness.host.config import config_hash, format_config
    from topobench.harness.host.registry import get_registry
    from topobench.harness.running.grid import expand_grid, split_list
    from topobench.harness.running.progress import set_current
    from topobench.harness.running.runner import Resolved, RunSpec, bind_dataset, execute_run
    from topobench.harness.running.scheduler import parse_gpus
    from topobench.harness.running.scheduler import run_grid as run_local
    from topobench.harness.specs import PluginContext
    from topobench.harness.store.cache import Cache
    from topobench.harness.store.results import iter_results

    registry = get_registry()
    report = GridReport(opts)
    methods, descs, ff3ds, datasets, seeds, sets = _validate(opts, registry, variants, progress)
    if opts.show_config:
        res = Resolved(RunSpec.probe(methods[0], descs[0], ff3ds[0], datasets[0], sets), registry)
        specs_of = {k: getattr(e.load(), "conf_specs", {}) or {} for k, e in res.entries.items()}
        report.config = format_config(res.core, res.plugin_conf, specs_of)
        return report
    gpus = parse_gpus(opts.gpus)
    if opts.gpus == "auto" and not gpus:
        progress.line("--gpus auto: no CUDA device found; running on the CPU")

    def check(kind: str, spec: RunSpec) -> None:
        res = Resolved(spec, registry)
        try:
            res.entries[kind].create(**res.overrides[kind])
        except ValueError as exc:   # a plugin's own check of a configured value
            raise UserError(f"--{kind} {res.entries[kind].name}: {exc}") from None

    for d in dict.fromkeys(descs):  # a descriptor without its weights fails here, before any dataset work
        check("descriptor", RunSpec.probe(methods[0], d, ff3ds[0], datasets[0], sets))
    if any(getattr(registry.get("method", m).load(), "uses_ff3d", True) for m in methods):
        for f in dict.fromkeys(ff3ds):  # likewise an FF3D model without its package or weights, or a bad value
            check("ff3d", RunSpec.probe(methods[0], descs[0], f, datasets[0], sets))
    set_current(progress)  # datasets bound outside the runs (bound_dataset) report here (bars on a terminal; quiet)
    datasets_cache: dict = {}
    cache = Cache(Path(opts.cache_dir) if opts.cache_dir else None, enabled=not opts.no_cache,
                  overwrite=opts.overwrite)

    objects: dict = {}  # created plugins by configuration (runner.plugin_objects): resume's check reuses them

    def queries_of(name: str) -> list[str]:
        if name not in datasets_cache:  # once per dataset (each creation verifies the dataset's files)
            res = Resolved(RunSpec.probe(methods[0], descs[0], ff3ds[0], name, sets), registry)
            datasets_cache[name] = bind_dataset(res.entries["dataset"].create(**res.overrides["dataset"]),
                                                PluginContext(progress, cache))
            objects[("dataset", name, config_hash(res.plugin_conf["dataset"]))] = datasets_cache[name]
        return [q.name for q in datasets_cache[name].query_sequences()]

    for name in datasets:
        registry.get("dataset", name)
        queries_of(name)  # creates (generates, if needed) each dataset once, in this process
    specs, seen = report.specs, set()
    for variant in variants:
        for spec in expand_grid(registry, methods=methods, descriptors=descs, ff3ds=ff3ds, datasets=datasets,
                                queries=split_list(opts.text("query")) or None, seeds=seeds,
                                sets={**sets, **variant}, dataset_factory=queries_of):
            key = (spec.label(), tuple(sorted(spec.sets.items())))
            if key not in seen:
                seen.add(key)
                specs.append(spec)
    for spec in specs:   # a query no run can evaluate: refused before any run, as bad input
        if len(datasets_cache[spec.dataset].query(spec.query)) < 2:
            n = len(datasets_cache[spec.dataset].query(spec.query))
            raise UserError(f"--dataset {spec.dataset}: {spec.query}: {QUERY_TOO_SHORT.format(n=n)}")
    out = Path(opts.out)
    workers = len(gpus) if gpus else parse_workers(opts.workers)
    progress.line(f"bench run: {len(specs)} run(s) → {out}/  (cache: {cache.root}; "
                  f"{'GPUs ' + ','.join(gpus) if gpus else str(workers) + ' worker(s)'})")
    t0 = time.perf_counter()
    failed = report.failed
    done = []
    executor = "ray" if opts.ray_address else opts.executor
    cache_kw = {"root": cache.root, "enabled": cache.enabled, "overwrite": cache.overwrite}
    if executor == "ray":
        if gpus:
            raise UserError("--gpus is for the local executor; Ray assigns the GPUs of its cluster itself")
        from topobench.harness.running.ray_executor import run_grid_ray

        pool = run_grid_ray(specs, out_dir=out, cache_kw=cache_kw, address=opts.ray_address, num_cpus=workers,
                            retries=opts.retries, rerun=opts.rerun, line=progress.line, datasets=datasets_cache,
                            progress=progress, objects=objects)
        done = pool.done
        failed.extend((s.label(), f"{msg} (log: {log})") for s, msg, log in pool.failed)
    elif workers > 1 or gpus:
        pool = run_local(specs, out_dir=out, cache_kw=cache_kw, workers=workers, gpus=gpus, retries=opts.retries,
                         rerun=opts.rerun, line=progress.line, datasets=datasets_cache, progress=progress,
                         objects=objects)
        done = pool.done
        failed.extend((s.label(), f"{msg} (log: {log})") for s, msg, log in pool.failed)
    sequential = specs if workers == 1 and not gpus and executor == "local" else []
    finished: set[int] = set()
    if sequential:
        from topobench.harness.running.plan import finished_runs

        # resume as the parallel executors do: one line for the finished runs, one for those recomputed
        # because their inputs changed (each run below checks again: execute_run reuses only a match)
        _, todo = finished_runs(specs, out, opts.rerun, progress.line, store=cache, objects=objects)
        finished = set(range(len(specs))) - set(todo)
        progress.grid_start(len(specs))
    from topobench.harness.running.boundary import PluginTimeout

    for i, spec in enumerate(sequential, 1):
        progress.line(f"[{i}/{len(specs)}] {spec.label()}")
        try:
            resumed = i - 1 in finished
            for attempt in range(opts.retries + 1):   # a plugin call past its timeout is retried like a crash
                try:
                    result = execute_run(spec, out_dir=out, cache=cache, registry=registry, rerun=opts.rerun,
                                         progress=progress, objects=objects)
                    break
                except PluginTimeout as exc:
                    if attempt == opts.retries:
                        raise
                    progress.line(f"  retrying {spec.label()}: {type(exc).__name__}: {exc}")
        except Exception as exc:  # noqa: BLE001 - one run's failure never stops the grid
            if opts.debug:
                traceback.print_exc()
            failed.append((spec.label(), f"{type(exc).__name__}: {exc}"))
            progress.run_done("failed", f"    FAILED: {type(exc).__name__}: {exc}")
            continue
        done.append(result)
        m = result.metrics
        progress.run_done("skipped" if resumed else "ok",
                          f"    AUC {m['auc']:.3f}  e_p median {m['ep_median']:.3f} m  e_θ median "
                          f"{m['eth_median']:.2f}°  map {m['map_size_mib']:.1f} MiB  ({result.timing['total_s']:.1f} s)"
                          + ("  (already finished: resumed)" if resumed and progress.tty else ""))
    progress.close()
    set_current(None)
    progress.line(f"finished {len(done)} run(s), {len(failed)} failed, in {time.perf_counter() - t0:.1f} s")
    ids = {r.run_id for r in done}
    report.results = [r for r in iter_results(out) if r.run_id in ids] if done else []
    if report.results and with_table:
        from topobench.leaderboard.table import leaderboard, render, results_frame

        report.table = render(leaderboard(results_frame(report.results)), "markdown")
    return report
