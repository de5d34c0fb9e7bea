"""The ``bench`` command: a thin layer over library functions that return objects."""

from __future__ import annotations

import argparse
import os
import sys
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from topobench._version import __version__
from topobench.harness.errors import UserError
from topobench.harness.progress import ProgressPrinter, set_current

__all__ = ["main", "ProgressPrinter"]

DEFAULT_METHODS = "ours,ours-headings,allom,vpr-ff3d"
DEFAULT_DESCRIPTOR = "effnet-gem"
DEFAULT_FF3D = "opencv-sfm"
DEFAULT_DATASET = "synthetic-indoor"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit code 2
        raise UserError(f"{message} (see '{self.prog} --help')")


def _seeds(text: str) -> list[int]:
    from topobench.harness.validate import parse_seeds

    return parse_seeds(text)


def _workers(text: str) -> int:
    if text == "auto":
        return min(os.cpu_count() or 1, 4)
    try:
        workers = int(text)
    except ValueError:
        raise UserError(f"--workers {text!r}: expected an integer ≥ 1 or 'auto'") from None
    if workers < 1:
        raise UserError(f"--workers {text!r}: expected an integer ≥ 1 or 'auto'")
    return workers


def _validate_run(args: argparse.Namespace, registry, variants: Sequence[dict[str, str]], progress
                  ) -> tuple[list[str], list[str], list[str], list[str], list[int], dict[str, str]]:
    """``bench run``'s validation pass, before any work: every error is one line (exit 2). Returns the
    method, descriptor, FF3D and dataset lists, the seeds and the raw ``--set`` values."""
    from topobench.harness import validate as V
    from topobench.harness.config import PLUGIN_SECTIONS, parse_sets, resolve
    from topobench.harness.grid import split_list
    from topobench.harness.lifecycle import sweep_leftovers
    from topobench.harness.runner import Resolved, RunSpec
    from topobench.harness.scheduler import parse_gpus

    lists = {}
    for flag, kind in (("--method", "method"), ("--descriptor", "descriptor"), ("--ff3d", "ff3d"),
                       ("--dataset", "dataset")):
        text = getattr(args, kind)
        lists[kind] = V.require_names(flag, text, split_list(text))
        for name in lists[kind]:
            registry.get(kind, name)
    seeds = _seeds(args.seeds)
    if getattr(args, "retries", 1) < 0:
        raise UserError(f"--retries {args.retries}: expected an integer ≥ 0")
    _workers(args.workers)
    if args.ray_address:
        from topobench.harness.ray_executor import check_address

        check_address(args.ray_address)
    parse_gpus(args.gpus)
    sets = parse_sets(args.set or [])
    core_sets = {k: v for k, v in sets.items() if k.split(".")[0] not in PLUGIN_SECTIONS}
    resolve(core_sets)
    for variant in variants:   # the values of a sweep (bench ablation --values)
        if variant:
            try:
                resolve({**core_sets, **variant})
            except UserError as exc:
                raise UserError(f"sweep value: {exc}") from None
    if args.data_root:
        sets.setdefault("dataset.data_root", args.data_root)
    queries = split_list(args.query)
    m, d, f = lists["method"][0], lists["descriptor"][0], lists["ff3d"][0]
    for name in dict.fromkeys(lists["dataset"]):  # dataset keys and query names, without loading any data
        res = Resolved(RunSpec(m, d, f, name, "", 0, sets), registry)
        for section, entry in res.entries.items():
            V.check_plugin_conf(section, entry.name, entry.load(), res.plugin_conf[section])
        if not args.show_config:
            try:
                ds = res.entries["dataset"].create(**res.overrides["dataset"])
            except ValueError as exc:
                raise UserError(f"--dataset {name}: {exc}") from None
            known = getattr(ds, "query_names", None)
            known = known() if callable(known) else known
            if queries and known is not None:
                V.check_names("--query", queries, known, f"a query of dataset {name}")
    if not args.show_config:
        V.writable_dir(Path(args.out), "--out")
        if not args.no_cache:
            from topobench.harness.cache import Cache

            V.writable_dir(Cache(Path(args.cache_dir) if args.cache_dir else None).root, "--cache-dir")
        for p in sweep_leftovers(Path(args.out)):
            progress.line(f"removed a leftover of a killed process: {p}")
    return lists["method"], lists["descriptor"], lists["ff3d"], lists["dataset"], seeds, sets


def cmd_run(args: argparse.Namespace) -> int:
    rc, _ = _run(args)
    return rc


def _run(args: argparse.Namespace, variants: Sequence[dict[str, str]] = ({},), print_table: bool = True
         ) -> tuple[int, list]:
    """``bench run``'s body: the grid of ``args`` once per variant (extra ``--set`` values: a sweep), executed;
    returns (exit code, finished results)."""
    from topobench.harness.cache import Cache
    from topobench.harness.config import format_config
    from topobench.harness.grid import expand_grid, split_list
    from topobench.harness.registry import get_registry
    from topobench.harness.results import find_existing, iter_results
    from topobench.harness.runner import Resolved, RunSpec, bind_dataset, execute_run, planned_run
    from topobench.harness.scheduler import parse_gpus, run_grid
    from topobench.harness.specs import PluginContext

    registry = get_registry()
    progress = ProgressPrinter(quiet=args.quiet)
    # one validation pass before any work (no world generated, no model loaded): names, seeds, config values
    # and their ranges, sweep values, output directories
    methods, descs, ff3ds, datasets, seeds, sets = _validate_run(args, registry, variants, progress)
    if args.show_config:
        res = Resolved(RunSpec(methods[0], descs[0], ff3ds[0], datasets[0], "", 0, sets), registry)
        specs_of = {k: getattr(e.load(), "conf_specs", {}) or {} for k, e in res.entries.items()}
        print(format_config(res.core, res.plugin_conf, specs_of))
        return 0, []
    gpus = parse_gpus(args.gpus)
    if args.gpus == "auto" and not gpus:
        progress.line("--gpus auto: no CUDA device found; running on the CPU")

    def check(kind: str, spec: RunSpec) -> None:
        res = Resolved(spec, registry)
        try:
            res.entries[kind].create(**res.overrides[kind])
        except ValueError as exc:   # a plugin's own check of a configured value
            raise UserError(f"--{kind} {res.entries[kind].name}: {exc}") from None

    for d in dict.fromkeys(descs):  # a descriptor without its weights fails here, before any dataset work
        check("descriptor", RunSpec(methods[0], d, ff3ds[0], datasets[0], "", 0, sets))
    if any(getattr(registry.get("method", m).load(), "uses_ff3d", True) for m in methods):
        for f in dict.fromkeys(ff3ds):  # likewise an FF3D model without its package or weights, or a bad value
            check("ff3d", RunSpec(methods[0], descs[0], f, datasets[0], "", 0, sets))
    set_current(progress)  # a world generated on first use reports here (bars on a terminal; --quiet)
    datasets_cache: dict = {}
    cache = Cache(Path(args.cache_dir) if args.cache_dir else None, enabled=not args.no_cache,
                  overwrite=args.overwrite)

    def queries_of(name: str) -> list[str]:
        res = Resolved(RunSpec(methods[0], descs[0], ff3ds[0], name, "", 0, sets), registry)
        ds = bind_dataset(res.entries["dataset"].create(**res.overrides["dataset"]), PluginContext(progress, cache))
        datasets_cache[name] = ds
        return [q.name for q in ds.query_sequences()]

    for name in datasets:
        registry.get("dataset", name)
        queries_of(name)  # creates (generates, if needed) each dataset once, in this process
    specs, seen = [], set()
    for variant in variants:
        for spec in expand_grid(registry, methods=methods, descriptors=descs, ff3ds=ff3ds, datasets=datasets,
                                queries=split_list(args.query) or None, seeds=seeds,
                                sets={**sets, **variant}, dataset_factory=queries_of):
            key = (spec.label(), tuple(sorted(spec.sets.items())))
            if key not in seen:
                seen.add(key)
                specs.append(spec)
    out = Path(args.out)
    workers = len(gpus) if gpus else _workers(args.workers)
    progress.line(f"bench run: {len(specs)} run(s) → {out}/  (cache: {cache.root}; "
                  f"{'GPUs ' + ','.join(gpus) if gpus else str(workers) + ' worker(s)'})")
    t0 = time.perf_counter()
    failed: list[tuple[str, str]] = []
    done = []
    executor = "ray" if args.ray_address else args.executor
    cache_kw = {"root": cache.root, "enabled": cache.enabled, "overwrite": cache.overwrite}
    if executor == "ray":
        if gpus:
            raise UserError("--gpus is for the local executor; Ray assigns the GPUs of its cluster itself")
        from topobench.harness.ray_executor import run_grid_ray

        report = run_grid_ray(specs, out_dir=out, cache_kw=cache_kw, address=args.ray_address,
                              num_cpus=workers, retries=args.retries, rerun=args.rerun, line=progress.line,
                              datasets=datasets_cache, progress=progress)
        done = report.done
        failed = [(s.label(), f"{msg} (log: {log})") for s, msg, log in report.failed]
    elif workers > 1 or gpus:
        report = run_grid(specs, out_dir=out, cache_kw=cache_kw, workers=workers, gpus=gpus, retries=args.retries,
                          rerun=args.rerun, line=progress.line, datasets=datasets_cache, progress=progress)
        done = report.done
        failed = [(s.label(), f"{msg} (log: {log})") for s, msg, log in report.failed]
    objects: dict = {}
    sequential = specs if workers == 1 and not gpus and executor == "local" else []
    if sequential:
        progress.grid_start(len(specs))
    for i, spec in enumerate(sequential, 1):
        progress.line(f"[{i}/{len(specs)}] {spec.label()}")
        try:
            resumed = not args.rerun and find_existing(out, planned_run(spec, registry)) is not None
            result = execute_run(spec, out_dir=out, cache=cache, registry=registry, rerun=args.rerun,
                                 progress=progress, objects=objects)
        except Exception as exc:  # noqa: BLE001 - one run's failure never stops the grid
            if args.debug:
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
    finished = [r for r in iter_results(out) if r.run_id in ids] if done else []
    if finished and print_table:
        from topobench.leaderboard.table import leaderboard, render, results_frame

        print(render(leaderboard(results_frame(finished)), "markdown"))
    for label, msg in failed:
        print(f"failed: {label}: {msg}", file=sys.stderr)
    return (1 if failed else 0), finished


def _where(items: Sequence[str] | None) -> dict[str, str]:
    where = {}
    for item in items or []:
        k, sep, v = item.partition("=")
        if not sep:
            raise UserError(f"malformed --where {item!r}: expected key=value")
        where[k] = v
    return where


def _results(paths: Sequence[str], where: dict[str, str] | None = None) -> list:
    """Stored results under ``paths`` that match ``where`` (fields of the leaderboard's flat rows)."""
    from topobench.harness.results import iter_results

    runs = list(iter_results(*[Path(p) for p in paths]))
    if not runs:
        raise UserError(f"no results found in {', '.join(paths)}")
    out = []
    for r in runs:
        row = r.flat()
        for k in (where or {}):
            if k not in row:
                raise UserError(f"--where {k}: no such field; fields: {', '.join(sorted(row))}")
        # a deterministic run (seed None) is the same run for every seed, so it matches any --where seed=N
        if all(str(row[k]) == v or (k == "seed" and row[k] is None) for k, v in (where or {}).items()):
            out.append(r)
    if not out:
        raise UserError("no runs match the filter")
    return out


SWEEPS: dict[str, tuple[str, list]] = {
    # paper sec:experiments (fig:particle_count_tradeoff, the α and τ_diversity sweeps)
    "particles": ("filter.n_particles", [50, 100, 200, 500, 1000, 2000]),
    "alpha": ("filter.alpha", [round(0.1 * i, 1) for i in range(11)]),
    "diversity": ("map.tau_diversity", [0.0, 0.025, 0.05, 0.075, 0.1, 0.125, 0.15, 0.2, 0.25]),
    # not a paper sweep: alg:reference_selection's lower distance bound (Table 1: 0.10). A classical multi-view
    # backend (opencv-sfm) needs overlapping references, which a large d_min removes
    "references": ("references.d_min", [0.0, 0.025, 0.05, 0.1, 0.15, 0.2]),
}


def cmd_ablation(args: argparse.Namespace) -> int:
    """A paper sweep through the scheduler and caches: its table (markdown) and figure (PNG and SVG)."""
    from topobench.harness.registry import get_registry
    from topobench.leaderboard.plots import plot_sweep
    from topobench.leaderboard.table import leaderboard, render, results_frame

    name = args.sweep
    out = Path(args.out or f"results/ablation-{name}")
    args.out = str(out)
    notes = []
    if args.seeds != "0,1,2" or args.query:
        notes.append(f"reduced budget: seeds {args.seeds}, queries {args.query or 'all'} (the paper: every query, "
                     "seeds 0-2)")
    if name in SWEEPS:
        key, values = SWEEPS[name]
        if args.values is not None:
            values = [v.strip() for v in args.values.split(",") if v.strip()]
            if not values:
                raise UserError(f"--values {args.values!r}: expected a comma list of values for {key}")
            notes.append(f"reduced sweep: {key} in {', '.join(map(str, values))}")
        variants = [{key: str(v)} for v in values]
        field = f"config.core.{key}"
    else:  # descriptor / ff3d: every registered plugin that is ready here
        reg = get_registry()
        kind = name
        ready, skipped = [], []
        for e in reg.entries():
            if e.kind == kind:
                st = e.status_text()
                (ready if st == "ready" else skipped).append((e.name, st))
        if args.values is not None:
            from topobench.harness.grid import split_list
            from topobench.harness.validate import check_names

            wanted = split_list(args.values)
            if not wanted:
                raise UserError(f"--values {args.values!r}: expected a comma list of {kind} names")
            check_names("--values", wanted, reg.names(kind), f"a registered {kind}")
            ready = [(n, st) for n, st in ready if n in wanted]
        for n, st in skipped:
            notes.append(f"skipped {kind} {n}: {st}")
        if not ready:
            raise UserError(f"no {kind} plugin is ready here; " + "; ".join(notes))
        setattr(args, kind, ",".join(n for n, _ in ready))
        variants, field = [{}], kind
    for n in notes:
        print(n, file=sys.stderr)
    rc, results = _run(args, variants, print_table=False)
    if not results:
        return rc or 1
    df = results_frame(results)
    table = leaderboard(df, by=["method", field], latency=True)
    text = render(table, "markdown", by=["method", field])
    if name == "diversity" and "map_size_mib" in table:
        base = table[table[field] == 0.0].set_index("method")["map_size_mib"] if (table[field] == 0.0).any() else None
        if base is not None:
            rel = [r.map_size_mib / base.get(r.method, float("nan")) for r in table.itertuples()]
            text += "\n\nmap size relative to the unreduced map (τ = 0): " + ", ".join(
                f"{v}: {x:.2f}" for v, x in zip(table[field], rel, strict=True))
    figs: list[Path] = []
    if name not in SWEEPS:   # descriptor: AUC against dimension; ff3d: AUC against backend latency (Table 3)
        extra, figs = _tradeoff(name, table, field, out, args)
        text += extra
    header = f"# ablation {name} ({field})\n\n" + "".join(f"> {n}\n" for n in notes) + "\n"
    (out / f"ablation-{name}.md").write_text(header + text + "\n")
    if name in SWEEPS:
        rows = df.to_dict("records")
        for suffix in ("png", "svg"):
            figs.append(plot_sweep(rows, field, out / f"ablation-{name}.{suffix}", metric="auc"))
            if name == "particles":
                figs.append(plot_sweep(rows, field, out / f"ablation-{name}-latency.{suffix}", metric="filter_ms"))

    print(header + text)
    print(f"\nwrote {out / f'ablation-{name}.md'}" + "".join(f", {f}" for f in figs))
    return rc


def cmd_aliasing(args: argparse.Namespace) -> int:
    """The perceptual-aliasing case study (``sec:experiments:pa``): episodes from ground truth and global VPR
    only, then ours and vpr-ff3d on the whole query, compared over the episode window."""
    import numpy as np
    from tabulate import tabulate

    from topobench.harness.cache import Cache
    from topobench.harness.config import parse_sets
    from topobench.harness.registry import get_registry
    from topobench.harness.runner import Resolved, RunSpec, compute_descriptors, fit_descriptor
    from topobench.leaderboard import aliasing as A

    registry = get_registry()
    sets = parse_sets(args.set or [])
    if args.data_root:
        sets.setdefault("dataset.data_root", args.data_root)
    res = Resolved(RunSpec("vpr-ff3d", args.descriptor, args.ff3d, args.dataset, "", None, sets), registry)
    ds = res.entries["dataset"].create(**res.overrides["dataset"])
    queries = {q.name: q for q in ds.query_sequences()}
    if args.query not in queries:
        raise UserError(f"--query {args.query!r}: {args.dataset} has queries {', '.join(queries)}")
    query = queries[args.query]
    k = int(args.k or res.core["references"]["k"])
    tol = tuple(ds.tolerances)
    cache = Cache(Path(args.cache_dir) if args.cache_dir else None)
    desc = res.entries["descriptor"].create(**res.overrides["descriptor"])
    maps = ds.map_sequences()
    print(f"aliasing: {args.dataset} query {args.query} ({len(query)} frames) vs map "
          f"{'+'.join(m.name for m in maps)}; {args.descriptor} top-{k}; tolerance {tol[0]:g} m / {tol[1]:g}°",
          file=sys.stderr)
    fit_descriptor(desc, maps, cache)
    map_desc = np.concatenate([compute_descriptors(desc, m, cache) for m in maps])
    q_desc = compute_descriptors(desc, query, cache)
    map_poses = np.concatenate([m.poses for m in maps])
    flags = A.aliased_frames(map_poses, map_desc, query.poses, q_desc, k, tol, args.min_distance)
    episodes = A.find_episodes(flags["aliased"], args.min_length, args.max_gap, args.context)
    out = Path(args.out or f"results/aliasing-{args.dataset}-{args.query}")
    out.mkdir(parents=True, exist_ok=True)
    n_alias = int(flags["aliased"].sum())
    lines = [f"# perceptual aliasing: {args.dataset}, query {args.query}", "",
             f"Selected from ground truth and global VPR only ({args.descriptor}, top-{k} over the complete map, "
             f"tolerance {tol[0]:g} m / {tol[1]:g}°): {n_alias} of {len(query)} frames have a map image within "
             f"tolerance but none among the retrieved"
             + (f" (and every retrieved image ≥ {args.min_distance:g} m away)" if args.min_distance > 0 else "")
             + f"; {len(episodes)} episode(s) of ≥ {args.min_length} frames (gaps ≤ {args.max_gap} bridged).", ""]
    if episodes:
        lines += [tabulate([(e.start, e.end, e.length, e.n_aliased, f"{e.window[0]}–{e.window[1]}")
                            for e in episodes], headers=["start", "end", "span", "aliased frames", "window"],
                           tablefmt="github"), ""]
    if not episodes:
        (out / "aliasing.md").write_text("\n".join(lines) + "\n")
        print("\n".join(lines))
        print(f"no aliasing episode on this query: nothing to compare (wrote {out / 'aliasing.md'})")
        return 1
    if not 0 <= args.episode < len(episodes):
        raise UserError(f"--episode {args.episode}: {len(episodes)} episode(s) found, numbered 0–{len(episodes) - 1}")
    ep = episodes[args.episode]
    run_args = argparse.Namespace(**{**vars(args), "method": "ours,vpr-ff3d", "out": str(out / "runs"),
                                     "show_config": False, "no_cache": False, "overwrite": False, "rerun": False,
                                     "retries": 1, "executor": "local", "quiet": args.quiet})
    rc, results = _run(run_args, print_table=False)
    results = [r for r in results if r.run["query"] == args.query and r.run["dataset"] == args.dataset]
    if not any(r.run["method"] == "ours" for r in results) or not any(r.run["method"] == "vpr-ff3d" for r in results):
        raise UserError("aliasing: the ours and vpr-ff3d runs did not both finish; see the messages above")
    rows = A.summarise(results, ep)
    lines += [f"## episode {ep.start}–{ep.end}, window {ep.window[0]}–{ep.window[1]}", "",
              tabulate([(r["method"], r["runs"], r["frames"], f"{r['ep_median']:.3f}", f"{r['ep_p90']:.3f}",
                         f"{r['eth_median']:.2f}") for r in rows],
                       headers=["method", "runs", "frames", "e_p median [m]", "e_p P90 [m]", "e_θ median [°]"],
                       tablefmt="github"),
              "", "ours: the mean of the per-seed statistics.", ""]
    curves: dict[str, list] = {}
    for r in sorted(results, key=lambda r: (r.run["method"], r.run["seed"] or 0)):
        f = r.frames
        w = f[(f["index"] >= ep.window[0]) & (f["index"] <= ep.window[1])]
        curves.setdefault(r.run["method"], []).append((w["index"].to_numpy(), w["e_p"].to_numpy(float)))
    figs = [A.plot_window_errors(curves, ep, out / f"aliasing-errors.{sfx}",
                                 title=f"{args.dataset} {args.query}: position error over the episode window")
            for sfx in ("png", "svg")]
    # the frame where vpr-ff3d's error is largest inside the episode, and the references each method chose
    vpr = next(r for r in results if r.run["method"] == "vpr-ff3d").frames
    in_ep = vpr[(vpr["index"] >= ep.start) & (vpr["index"] <= ep.end)]
    worst = int(in_ep.loc[in_ep["e_p"].idxmax(), "index"])
    frames_all = [f for m in maps for f in m.frames]
    panel = {}
    for r in sorted(results, key=lambda r: (r.run["method"] != "vpr-ff3d", r.run["seed"] or 0)):
        label = r.run["method"] + ("" if r.run["seed"] is None else f" seed {r.run['seed']}")
        if r.run["method"] == "ours" and any(k.startswith("ours") for k in panel):
            continue  # one ours row (its first seed) keeps the figure legible
        row = r.frames[r.frames["index"] == worst]
        refs = [] if row.empty or not isinstance(row["references"].iloc[0], str) else \
            [int(x) for x in row["references"].iloc[0].split(";") if x != ""]
        caps = [f"{np.hypot(*(map_poses[j, :2] - query.poses[worst, :2])):.1f} m" for j in refs]
        e = float(row["e_p"].iloc[0]) if not row.empty else float("nan")
        panel[f"{label} (e_p {e:.2f} m)"] = ([frames_all[j].load_image() for j in refs], caps)
    figs.append(A.plot_references(query.frames[worst].load_image(), panel, out / "aliasing-references.png",
                                  title=f"frame {worst}: references (distance from the query's true pose)"))
    lines += [f"worst frame (largest vpr-ff3d error in the episode): {worst}", "",
              "figures: " + ", ".join(str(p) for p in figs)]
    (out / "aliasing.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return rc


def _tradeoff(kind: str, table, field: str, out: Path, args: argparse.Namespace) -> tuple[str, list[Path]]:
    """The cost axis of the descriptor / FF3D sweeps and their figure: descriptor dimensions, or each FF3D's
    backend latency for one query + 9 references (``bench perf ff3d``'s measurement, 3 calls)."""
    from topobench.harness.perf import ff3d_latency
    from topobench.harness.registry import get_registry
    from topobench.leaderboard.plots import plot_tradeoff

    reg = get_registry()
    auc = table.groupby(field)["auc"].mean().to_dict()
    cost: dict[str, float] = {}
    if kind == "descriptor":
        for n in auc:
            cost[n] = float(reg.create("descriptor", n).dim)
        xlabel, unit = "descriptor dimension", "dim"
    else:
        from topobench.testing import rendered_view_set

        images, _, K = rendered_view_set(10)
        for n in auc:
            cost[n] = ff3d_latency(reg.create("ff3d", n), images, K, repeat=3)["median_ms"]
        xlabel, unit = "FF3D backend latency, 1 query + 9 references [ms]", "latency [ms]"
    lines = [f"\n\n| {kind} | {unit} | AUC (mean over the sweep's runs) |", "|---|---:|---:|"]
    lines += [f"| {n} | {cost[n]:.0f} | {auc[n]:.3f} |" for n in sorted(auc)]
    points = {n: (cost[n], auc[n]) for n in auc}
    figs = [plot_tradeoff(points, out / f"ablation-{kind}.{sfx}", xlabel, logx=kind == "descriptor",
                          title=f"{kind} sweep on {args.dataset}") for sfx in ("png", "svg")]
    return "\n".join(lines), figs


def cmd_leaderboard(args: argparse.Namespace) -> int:
    from topobench.harness.results import iter_results
    from topobench.leaderboard.table import leaderboard, matrix, render, render_matrix, results_frame, tolerance_note

    where = _where(args.where)
    by = [b for b in (args.by or "method").split(",") if b]
    df = results_frame(iter_results(*[Path(p) for p in args.results]))
    if args.matrix:
        axes = [a for a in args.matrix.split(",") if a]
        if len(axes) != 2:
            raise UserError(f"--matrix {args.matrix!r}: expected two fields, e.g. descriptor,ff3d")
        print(render_matrix(matrix(df, axes[0], axes[1], args.metric, where=where), args.format))
        return 0
    if args.ci is not None and not 0 < args.ci < 100:
        raise UserError(f"--ci {args.ci:g}: expected a confidence level in (0, 100), e.g. 95")
    table = leaderboard(df, by=by, where=where, latency=args.latency, ci=args.ci)
    print(render(table, args.format, by=by))
    note = tolerance_note(df)
    if note and args.format not in ("csv", "json"):
        print("\n" + note)
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from topobench.harness.validate import output_file
    from topobench.leaderboard import plots

    out = output_file(Path(args.output))
    kind = args.plot
    if kind == "trajectory":
        runs = _results(args.results, _where(args.where))
        if len(runs) > 1:
            raise UserError(f"{len(runs)} runs match; narrow with --where (e.g. method=ours --where seed=0) or "
                            "give one run directory")
        path = plots.plot_trajectory(runs[0], out)
    elif kind == "errors":
        path = plots.plot_errors_over_frames(_results(args.results, _where(args.where)), out,
                                             fields=args.by.split(","))
    elif kind == "recall":
        path = plots.plot_recall(_results(args.results, _where(args.where)), out, fields=args.by.split(","))
    elif kind == "sweep":
        from topobench.leaderboard.table import results_frame

        df = results_frame(_results(args.results, _where(args.where)))
        path = plots.plot_sweep(df.to_dict("records"), args.param, out, metric=args.metric, group=args.by)
    else:  # map
        path = _plot_map(args, out)
    print(f"wrote {path}")
    return 0


def _plot_map(args: argparse.Namespace, out: Path) -> Path:
    import numpy as np

    from topobench.harness.cache import Cache
    from topobench.harness.config import parse_sets
    from topobench.harness.registry import get_registry
    from topobench.harness.runner import Resolved, RunSpec, map_dir_of
    from topobench.leaderboard import plots

    registry = get_registry()
    cls = registry.get("method", args.method).load()
    from topobench.localization.topomap import TopoMap

    if getattr(cls, "map_type", None) is not TopoMap:
        raise UserError(f"method {args.method!r} does not build a topometric map (plot map draws ours' places)")
    sets = parse_sets(args.set or [])
    spec = RunSpec(args.method, args.descriptor, args.ff3d, args.dataset, "", 0, sets)
    res = Resolved(spec, registry)
    ds = res.entries["dataset"].create(**res.overrides["dataset"])
    map_dir = map_dir_of(spec, Cache(), registry)
    poses = np.concatenate([[f.pose for f in s.frames] for s in ds.map_sequences()])
    return plots.plot_topomap(map_dir, out, map_poses=poses)


def cmd_report(args: argparse.Namespace) -> int:
    from topobench.harness.validate import output_file
    from topobench.leaderboard.report import write_report

    out = output_file(Path(args.output))
    files = out.parent / (out.stem + "_files")
    if files.exists() and not files.is_dir():
        raise UserError(f"-o {out}: its figure directory {files} exists and is not a directory")
    runs = _results(args.results, _where(args.where))
    existed = files.exists()
    try:
        path = write_report(runs, out, title=args.title)
    except BaseException:
        if not existed:  # leave nothing half-written behind
            import shutil

            shutil.rmtree(files, ignore_errors=True)
        raise
    print(f"wrote {path} (figures in {path.parent / (path.stem + '_files')})")
    return 0


def cmd_plugins(args: argparse.Namespace) -> int:
    """``bench plugins [NAME] [--kind K] [--format table|json]``: the table fits the terminal (≤ 100 columns);
    NAME gives one plugin's full detail (paths, install hint, licence, weights)."""
    from topobench.harness import plugins_view as V
    from topobench.harness.registry import get_registry

    reg = get_registry()
    if args.name:
        weights = {n: spec for n, (_, spec, _) in _weight_entries().items()}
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


def cmd_cache(args: argparse.Namespace) -> int:
    from topobench.harness.cache import Cache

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
    return 0


def cmd_datasets_check(args: argparse.Namespace) -> int:
    """Validate a dataset's layout: per sequence its role, frames, time span, trajectory length, problems."""
    import numpy as np
    from tabulate import tabulate

    from topobench.harness.config import parse_sets, resolve
    from topobench.harness.registry import get_registry

    entry = get_registry().get("dataset", args.dataset)
    sets = parse_sets(args.set or [])
    if args.data_root:
        sets["dataset.data_root"] = args.data_root
    _, plugin = resolve(sets, {"dataset": entry.default_conf()})
    from topobench.harness.validate import check_plugin_conf

    check_plugin_conf("dataset", entry.name, entry.load(), {**entry.default_conf(), **plugin["dataset"]})
    try:
        ds = entry.create(**plugin["dataset"])
        roles = (("map", ds.map_sequences()), ("query", ds.query_sequences()))
    except UserError:
        raise
    except (ValueError, OSError, IndexError, KeyError, TypeError) as exc:  # a malformed file an adapter missed
        raise UserError(f"dataset {args.dataset}: cannot be loaded: {type(exc).__name__}: "
                        f"{' '.join(str(exc).split())[:200]}") from None
    rows = []
    image_problems = _check_images(ds, roles)
    for role, seqs in roles:
        for s in seqs:
            p = s.poses
            length = float(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1).sum()) if len(p) > 1 else 0.0
            span = s.frames[-1].timestamp - s.frames[0].timestamp if s.frames else 0.0
            rows.append((s.name, role, len(s), f"{span:.2f}", f"{length:.2f}"))
    print(f"{ds.name}: tolerances ({ds.tolerances[0]:g} m, {ds.tolerances[1]:g}°), query stride {ds.query_stride}")
    print(tabulate(rows, headers=["sequence", "role", "frames", "time span [s]", "trajectory [m]"]))
    for note in getattr(ds, "notes", []):
        print(f"note: {note}")
    problems = [line for p in getattr(ds, "problems", {}).values() for line in p.lines()] + image_problems
    print("problems: " + ("none" if not problems else f"{len(problems)}"))
    for line in problems:
        print(f"  {line}")
    return 0


def _check_images(ds, roles) -> list[str]:
    """Decode every image as a run will (``Frame.load_image``) and check its size: one size per dataset (its
    declared ``image_size`` when it has one, else the most common); undecodable or differently sized images
    are problems, one line per sequence and kind."""
    from collections import Counter

    want = getattr(ds, "image_size", None)
    sizes: dict[str, dict] = {}
    out: list[str] = []
    for _, seqs in roles:
        for s in seqs:
            per: dict = {}
            bad: list[str] = []
            for f in s.frames:
                try:
                    img = f.load_image()
                    per[f.image_path] = (int(img.shape[1]), int(img.shape[0]))
                except Exception as exc:  # noqa: BLE001 - any undecodable file is a reported problem
                    bad.append(f"{Path(f.image_path).name} ({type(exc).__name__})")
            if bad:
                out.append(f"{s.name}: {len(bad)} image(s) cannot be decoded (e.g. {bad[0]})")
            sizes[s.name] = per
    counts = Counter(v for per in sizes.values() for v in per.values())
    if want is None and counts:
        want = counts.most_common(1)[0][0]
    for name, per in sizes.items():
        wrong = [(p, v) for p, v in per.items() if v != tuple(want)]
        if wrong:
            p, v = wrong[0]
            out.append(f"{name}: {len(wrong)} image(s) not {want[0]}×{want[1]} (e.g. {Path(p).name}: {v[0]}×{v[1]})")
    return out


def cmd_perf_ff3d(args: argparse.Namespace) -> int:
    """``bench perf ff3d``: backend latency of one FF3D call (query + references), the paper's Table 3."""
    import json

    from tabulate import tabulate

    from topobench.harness.config import parse_sets, resolve
    from topobench.harness.perf import ff3d_latency
    from topobench.harness.registry import get_registry
    from topobench.testing import rendered_view_set

    if args.views < 1 or args.repeat < 1:
        raise UserError("--views and --repeat must be at least 1")
    reg = get_registry()
    sets = parse_sets(args.set or [])
    if any(not k.startswith("ff3d.") for k in sets):
        raise UserError("bench perf ff3d: --set takes ff3d.KEY=VALUE (e.g. ff3d.random_init=true)")
    rows = []
    images, _, K = rendered_view_set(args.views)
    for name in [n for n in args.ff3d.split(",") if n]:
        entry = reg.get("ff3d", name)
        _, typed = resolve(sets, {"ff3d": entry.default_conf()})
        model = entry.create(**typed["ff3d"])
        res = ff3d_latency(model, images, None if args.no_intrinsics else K, repeat=args.repeat, warmup=args.warmup)
        rows.append(res)
        print(f"  {name}: median {res['median_ms']:.1f} ms per {args.views}-view call", file=sys.stderr)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    print(tabulate([(r["model"], r["views"], f"{r['median_ms']:.1f}", f"{r['mean_ms']:.1f}",
                     f"{r['min_ms']:.1f}–{r['max_ms']:.1f}", r["repeat"], r["failures"], r["device"],
                     r["gpu"] or "-", r["dtype"], r["weights"]) for r in rows],
                   headers=["ff3d", "views", "median [ms]", "mean [ms]", "range [ms]", "calls", "failed", "device",
                            "gpu", "dtype", "weights"]))
    print("\nrendered synthetic views (decoded beforehand, not timed); CUDA synchronised around each call; "
          f"{args.warmup} warm-up call(s) discarded")
    return 0


def cmd_perf_filter(args: argparse.Namespace) -> int:
    """``bench perf filter``: the particle-filter step latency of ``fig:particle_count_tradeoff`` on this
    machine (recorded synthetic-indoor stream through ours' own loop), beside the paper's figures."""
    import json

    from tabulate import tabulate

    from topobench.harness.perf import filter_latency, machine_description, plot_filter_latency

    try:
        counts = [int(v) for v in args.particles.split(",") if v]
    except ValueError:
        raise UserError(f"--particles {args.particles!r}: expected a comma list of integers, e.g. 50,200,2000"
                        ) from None
    if not counts or min(counts) < 1 or args.repeat < 1:
        raise UserError("--particles needs positive counts and --repeat at least 1")
    fixture = Path(args.fixture) if args.fixture else None
    if fixture is not None and not fixture.exists():
        raise UserError(f"--fixture {fixture}: no such file (scripts/record_filter_fixture.py writes one)")
    compiled = False if args.numpy else None
    machine = machine_description()
    rows = filter_latency(counts, repeat=args.repeat, fixture=fixture, compiled=compiled)
    machine["load_1_5_15_after"] = machine_description()["load_1_5_15"]
    path = "numpy path (compiled kernels off)" if args.numpy or not machine["compiled_kernels"] else "compiled kernels"
    print(tabulate([(r["n_particles"], f"{r['median_ms']:.3f}", f"{r['p90_ms']:.3f}",
                     "-" if r["paper_ms"] is None else f"{r['paper_ms']:.2f}",
                     "-" if r["speedup_vs_paper"] is None else f"{r['speedup_vs_paper']:.0f}×", r["frames"])
                    for r in rows],
                   headers=["N_p", "median [ms]", "P90 [ms]", "paper [ms]", "paper / median", "frames"]))
    print(f"\nfilter stage of ours per frame (fig:particle_count_tradeoff: no reference selection, no FF3D), "
          f"recorded synthetic-indoor stream, {path}; machine: {machine['cpu']}, {machine['cores']} cores, "
          f"load {machine['load_1_5_15']} → {machine['load_1_5_15_after']}; numpy {machine['numpy']}, "
          f"numba {machine['numba'] or '-'}. Paper: its GPU workstation.")
    figs = []
    if args.output:
        out = Path(args.output)
        for sfx in ("png", "svg"):
            figs.append(plot_filter_latency(rows, out.with_suffix(f".{sfx}"),
                                            title=f"{machine['cpu']} ({machine['cores']} cores), {path}"))
        print("figures: " + ", ".join(str(f) for f in figs))
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": machine, "path": path, "rows": rows}, indent=2))
    return 0


def cmd_perf_frame(args: argparse.Namespace) -> int:
    """``bench perf frame``: each method's online time per query frame, split by stage (one run each)."""
    import json

    from tabulate import tabulate

    from topobench.harness.cache import Cache
    from topobench.harness.config import parse_sets
    from topobench.harness.perf import frame_profile, machine_description
    from topobench.harness.registry import get_registry

    reg = get_registry()
    methods = [m for m in args.method.split(",") if m]
    sets = parse_sets(args.set or [])
    query = args.query
    if not query:
        entry = reg.get("dataset", args.dataset)
        query = entry.create().query_sequences()[0].name
    cache = Cache(Path(args.cache_dir) if args.cache_dir else None)
    machine = machine_description()
    rows = frame_profile(methods, descriptor=args.descriptor, ff3d=args.ff3d, dataset=args.dataset, query=query,
                         seed=args.seed, cache=cache, sets=sets)
    cols = ["ff3d call", "ff3d cache", "decode", "references", "filter", "alignment", "other stages", "rest",
            "all but ff3d call", "total"]
    print(tabulate([[r["method"], *(f"{r[c]:.3f}" for c in cols), r["frames"],
                     f"{r['ff3d_cache_hits']}/{r['ff3d_calls']}"] for r in rows],
                   headers=["method", *cols, "frames", "ff3d cache hits"]))
    print(f"\nmedian ms per query frame ({args.dataset}:{query}, seed {args.seed}, first frame excluded): "
          "ff3d call = the model's infer; ff3d cache = hashing the input images and the cache lookup; decode = "
          "query and reference image decode/resize; rest = the frame's wall time minus its stages (harness loop, "
          f"diagnostics). Machine: {machine['cpu']}, {machine['cores']} cores, load {machine['load_1_5_15']}, "
          f"compiled kernels {'on' if machine['compiled_kernels'] else 'off'}.")
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": machine, "query": query, "rows": rows}, indent=2))
    return 0


def cmd_perf_compare(args: argparse.Namespace) -> int:
    from tabulate import tabulate

    from topobench.harness.perf import perf_compare

    res = perf_compare(Path(args.repo), args.base, bench_dir=Path(args.benchmarks) if args.benchmarks else None,
                       threshold=args.threshold, rounds=args.rounds, min_time=args.min_time, select=args.select,
                       line=lambda t: print(t, file=sys.stderr))
    rows = [(k, f"{res.base_ms[k]:.3f}", f"{res.head_ms[k]:.3f}", f"{v:.2f}",
             "FAIL" if k in res.failed else ("noise (not confirmed)" if k in res.suspects else "ok"))
            for k, v in sorted(res.ratios.items())]
    print(tabulate(rows, headers=["benchmark", f"{args.base} [ms]", "head [ms]", "ratio", "verdict"]))
    for k in res.new:
        print(f"new (no base measurement): {k}")
    if res.failed:
        print(f"latency regression: {len(res.failed)} benchmark(s) slower than {args.threshold:g}× {args.base} "
              "(confirmed by a rerun)", file=sys.stderr)
        return 1
    print(f"no latency regression beyond {args.threshold:g}× against {args.base}")
    return 0


def _weight_entries() -> dict[str, tuple[str, Any, Any]]:
    """Every preset with a published weights file: name → (kind, WeightSpec, verifier or None). A verifier
    loads the file strictly into the architecture (and may return what it noticed); the FF3D families loaded
    by their own package's ``from_pretrained`` have none (their check is the first use)."""
    from topobench.plugins.descriptors.official import PRESETS, build_preset
    from topobench.plugins.ff3d.da3 import DA3_PRESETS, weight_spec
    from topobench.plugins.ff3d.hub import HUB_FILES, HUB_PRESETS, hub_weight_spec
    from topobench.plugins.weights import load_strict

    def descriptor(n):
        def verify(path):
            if path.suffix == ".mat":
                from topobench.plugins.descriptors.official import load_netvlad_mat

                load_netvlad_mat(build_preset(n), path)
            else:
                load_strict(build_preset(n), path, PRESETS[n]["weights"])
        return verify

    def da3(n):
        def verify(path):
            from topobench.plugins.ff3d.da3 import _strip_hub_prefix, build_da3_network

            load_strict(build_da3_network(DA3_PRESETS[n][0]), path, weight_spec(n), remap=_strip_hub_prefix)
        return verify

    def zipmap(n):
        def verify(path):
            from topobench.plugins.ff3d.hub import create

            model = create(n, weights=str(path), device="cpu")
            model.model()
            return (f"load ok, no tensor missing; {len(model.dropped)} the configuration does not build dropped "
                    f"(e.g. {model.dropped[0]})") if model.dropped else None
        return verify

    out: dict[str, tuple[str, Any, Any]] = {n: ("descriptor", PRESETS[n]["weights"], descriptor(n)) for n in PRESETS}
    out.update({n: ("ff3d", weight_spec(n), da3(n)) for n in DA3_PRESETS})
    out.update({n: ("ff3d", hub_weight_spec(n), zipmap(n) if n in HUB_FILES else None) for n in HUB_PRESETS})
    return out


def cmd_weights(args: argparse.Namespace) -> int:
    """``bench weights list`` (what each preset needs, where it looks, found or not), ``verify`` and ``fetch``,
    for the official descriptors and FF3D models."""
    from tabulate import tabulate

    from topobench.plugins.weights import find_weights, sha256_of

    entries = _weight_entries()
    names = [n for n in entries if not args.preset or n in args.preset.split(",")]
    if not names:
        raise UserError(f"--preset {args.preset}: no such preset; presets: {', '.join(entries)}")
    if args.action == "fetch":
        from topobench.plugins.weights import fetch_weights

        if not args.preset:
            raise UserError("bench weights fetch: name the presets to download with --preset (e.g. cosplace512)")
        for n in names:
            found = find_weights(entries[n][1])
            if found is not None:   # nothing to download (possibly a preset sharing the file)
                print(f"{n}: already present at {found}")
                continue
            print(f"{n}: {fetch_weights(entries[n][1], line=lambda t: print(t, file=sys.stderr))}")
        return 0
    rows, bad = [], 0
    for n in names:
        kind, spec, verify = entries[n]
        path = find_weights(spec)
        if args.action == "list":
            rows.append((kind, n, spec.filename, str(path) if path else "not found", spec.source, spec.licence))
            continue
        if path is None:
            rows.append((kind, n, "not found", "-", f"put {spec.filename} in {spec.locations()[0].parent}/"))
            continue
        sha = sha256_of(path)
        check = "-" if not spec.sha256 else ("ok" if sha == spec.sha256 else "MISMATCH")
        if verify is None:
            loads = "not checked here: its package's from_pretrained loads the folder at first use"
        else:
            try:
                loads = verify(path) or "strict load ok"
            except UserError as exc:
                loads, bad = f"FAILS: {exc}", bad + 1
        bad += check == "MISMATCH"
        published = f"published: {check}" if spec.sha256 else "no published checksum"
        rows.append((kind, n, str(path), f"sha256 {sha[:16]}… ({published})", loads))
    head = ["kind", "preset", "file", "found at", "published at", "licence"] if args.action == "list" else \
        ["kind", "preset", "file", "checksum", "architecture"]
    print(tabulate(rows, headers=head))
    if args.action == "list":
        from topobench.plugins.weights import weights_dir

        print(f"\nsearch order: --set descriptor.weights=PATH (ff3d.weights for FF3D models), "
              f"{weights_dir()}/<preset>/<file>, $TORCH_HOME/hub/checkpoints/<file>, then the Hugging Face cache "
              "(models published there)")
    return 1 if bad else 0


def cmd_world_preview(args: argparse.Namespace) -> int:
    from topobench.datasets.synthetic.preview import preview
    from topobench.harness.config import parse_sets
    from topobench.harness.registry import get_registry
    from topobench.harness.validate import check_plugin_conf, output_file

    out = output_file(Path(args.output))
    reg = get_registry()
    entry = reg.get("dataset", args.dataset)
    sets = parse_sets(args.set or [])
    from topobench.harness.config import resolve

    _, plugin = resolve(sets, {"dataset": entry.default_conf()})
    check_plugin_conf("dataset", entry.name, entry.load(), {**entry.default_conf(), **plugin["dataset"]})
    try:
        ds = entry.create(**plugin["dataset"])
    except ValueError as exc:
        raise UserError(f"--dataset {args.dataset}: {exc}") from None
    if not hasattr(ds, "world"):
        raise UserError(f"dataset {args.dataset!r} is not a synthetic world")
    path = preview(ds, out)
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
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.set_defaults(func=cmd_run)

    lb = sub.add_parser("leaderboard", help="aggregate stored results into the paper's Table 2 layout")
    lb.add_argument("results", nargs="+", help="results directories (or run directories)")
    lb.add_argument("--format", default="markdown", choices=["markdown", "latex", "csv", "json", "html", "plain"])
    lb.add_argument("--by", default="method", help="comma list of run fields to group by (default method)")
    lb.add_argument("--where", action="append", metavar="KEY=VALUE", help="keep runs whose field equals value")
    lb.add_argument("--matrix", metavar="ROWS,COLS", help="a ROWS × COLS matrix per method instead (the "
                    "descriptor × FF3D matrix: descriptor,ff3d)")
    lb.add_argument("--metric", default="auc_avg", help="the matrix's cell value (default auc_avg: the mean over "
                    "datasets of per-dataset AUCs; other metrics need one dataset)")
    lb.add_argument("--latency", action="store_true", help="add online latency per frame (total and FF3D) and "
                    "the share of frames whose metric observation failed (FF3D or alignment) columns")
    lb.add_argument("--ci", type=float, metavar="LEVEL", help="bootstrap confidence intervals at LEVEL percent "
                    "over seeds and frames (e.g. 95; the paper reports none)")
    lb.set_defaults(func=cmd_leaderboard)

    ab = sub.add_parser("ablation", help="a paper sweep (particles, alpha, diversity, descriptor, ff3d; references: "
                        "d_min, not in the paper) + figure",
                        description="Run one of the paper's sweeps through the scheduler and caches, write its table "
                        "and figure under --out, and say what was skipped or reduced.")
    ab.add_argument("sweep", choices=[*SWEEPS, "descriptor", "ff3d"])
    ab.add_argument("--values", help="comma list replacing the sweep's values / plugins (labelled reduced)")
    for flag, default in (("--method", "ours"), ("--descriptor", DEFAULT_DESCRIPTOR), ("--ff3d", DEFAULT_FF3D),
                          ("--dataset", DEFAULT_DATASET), ("--query", ""), ("--seeds", "0,1,2")):
        ab.add_argument(flag, default=default, help=f"as for run (default {default or 'all'})")
    ab.add_argument("--set", action="append", metavar="KEY=VALUE")
    ab.add_argument("--out", help="results directory (default results/ablation-<sweep>)")
    ab.add_argument("--workers", default="auto")
    for flag in ("--data-root", "--cache-dir", "--gpus", "--ray-address"):
        ab.add_argument(flag)
    ab.set_defaults(func=cmd_ablation, no_cache=False, overwrite=False, rerun=False, retries=1, show_config=False,
                    quiet=False, executor="local")

    al = sub.add_parser("aliasing", help="the perceptual-aliasing case study (episodes from VPR + ground truth)",
                        description="Find perceptual-aliasing episodes without running any localization method "
                        "(frames with a map image within tolerance of the true pose but none among the K globally "
                        "retrieved), then run ours and vpr-ff3d on the whole query and compare them over the "
                        "episode window (paper sec:experiments:pa). On COLD use --dataset cold-aliasing "
                        "--query seq2_cloudy1 (map Seq2 cloudy2).")
    al.add_argument("--dataset", default=DEFAULT_DATASET)
    al.add_argument("--query", required=True, help="the query sequence to analyse")
    al.add_argument("--descriptor", default=DEFAULT_DESCRIPTOR)
    al.add_argument("--ff3d", default=DEFAULT_FF3D)
    al.add_argument("--seeds", default="0,1,2", help="seeds of ours (default 0,1,2)")
    al.add_argument("--k", type=int, help="retrieved references (default: the config's references.k, 9)")
    al.add_argument("--min-length", type=int, default=3, help="shortest episode in frames (default 3)")
    al.add_argument("--max-gap", type=int, default=2, help="non-aliased frames bridged inside an episode (default 2)")
    al.add_argument("--context", type=int, default=20, help="frames of context each side of the episode (default 20)")
    al.add_argument("--min-distance", type=float, default=0.0,
                    help="stricter: every retrieved image also ≥ this many metres from the true pose (default 0: off)")
    al.add_argument("--episode", type=int, default=0, help="which episode to analyse, longest first (default 0)")
    al.add_argument("--set", action="append", metavar="KEY=VALUE")
    al.add_argument("--out", help="output directory (default results/aliasing-<dataset>-<query>)")
    al.add_argument("--workers", default="auto")
    al.add_argument("--quiet", action="store_true")
    for flag in ("--data-root", "--cache-dir", "--gpus", "--ray-address"):
        al.add_argument(flag)
    al.set_defaults(func=cmd_aliasing)

    pt = sub.add_parser("plot", help="plots of stored results (PNG or SVG by the output suffix)")
    psub = pt.add_subparsers(dest="plot", metavar="PLOT", parser_class=_Parser, required=True)
    helps = {"trajectory": "estimate vs ground truth of one run, coloured by position error",
             "errors": "position error over frames of several runs on one query",
             "recall": "recall curves R_loc(λr, λδ) with their AUC, per group and dataset",
             "sweep": "a metric against a swept config value (e.g. config.filter.n_particles)"}
    for name, text in helps.items():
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

    rp = sub.add_parser("report", help="one static offline HTML page: leaderboards, matrix and plots")
    rp.add_argument("results", nargs="+", help="results directories (or run directories)")
    rp.add_argument("--where", action="append", metavar="KEY=VALUE")
    rp.add_argument("-o", "--output", default="report.html")
    rp.add_argument("--title", default="topobench report")
    rp.set_defaults(func=cmd_report)

    pl = sub.add_parser("plugins", help="list every registered descriptor, FF3D model, method and dataset",
                        description="One row per plugin (kind, name, status: ready / needs weights / needs package / "
                        "needs data, description), fitted to the terminal; NAME shows one plugin in full.")
    pl.add_argument("name", nargs="?", help="a plugin's name: its full detail (paths, install hint, licence, weights)")
    pl.add_argument("--kind", choices=["descriptor", "ff3d", "method", "dataset"], help="only plugins of this kind")
    pl.add_argument("--format", default="table", choices=["table", "json"], help="table (default) or json")
    pl.set_defaults(func=cmd_plugins)

    c = sub.add_parser("cache", help="inspect or clear the artifact cache")
    c.add_argument("action", choices=["info", "clear"])
    c.add_argument("--kind", help="with clear: only this kind (descriptors, maps, ...)")
    c.add_argument("--cache-dir")
    c.set_defaults(func=cmd_cache)

    wt = sub.add_parser("weights", help="official model weights: what each preset needs, where it looks, verify")
    wt.add_argument("action", choices=["list", "verify", "fetch"],
                    help="list: what each preset needs and where it looks; verify: checksum + strict load of the "
                    "files found; fetch: download the --preset files that have a direct URL (not with "
                    "TOPOBENCH_OFFLINE set)")
    wt.add_argument("--preset", help="comma list of presets (default: all)")
    wt.set_defaults(func=cmd_weights)

    pf = sub.add_parser("perf", help="latency tools")
    pfsub = pf.add_subparsers(dest="perf_command", metavar="ACTION", parser_class=_Parser, required=True)
    pc = pfsub.add_parser("compare", help="the latency regression gate: this tree vs a git revision",
                          description="Run the benchmarks against REV (a temporary git worktree) and this working "
                          "tree, interleaved; fail when a median ratio exceeds the threshold and a rerun confirms it.")
    pc.add_argument("--base", required=True, metavar="REV", help="git revision to compare against (e.g. HEAD~1)")
    pc.add_argument("--repo", default=".", help="the repository (default: the current directory)")
    pc.add_argument("--benchmarks", help="benchmark directory (default: <repo>/benchmarks)")
    pc.add_argument("--threshold", type=float, default=1.30, help="fail above this head/base median ratio (1.30)")
    pc.add_argument("--rounds", type=int, default=2, help="interleaved base/head rounds (default 2)")
    pc.add_argument("--min-time", type=float, default=1e-3, help="seconds per sample, batching fast calls (1e-3)")
    pc.add_argument("--select", help="pytest -k expression to run a subset")
    pc.set_defaults(func=cmd_perf_compare)
    pff = pfsub.add_parser("ff3d", help="backend latency of one FF3D call (query + references; paper Table 3)",
                           description="Time one FF3D call on a query and its references (rendered synthetic views, "
                           "decoded beforehand so image loading is excluded; CUDA synchronised), with device and "
                           "dtype. --set ff3d.random_init=true times a DA3, VGGT, π³, π³-X or ZipMap model without its "
                           "weights (the others also need --set ff3d.config=config.json; latency does not depend on "
                           "weight values).")
    pff.add_argument("--ff3d", default=DEFAULT_FF3D, help=f"comma list of FF3D plugins (default {DEFAULT_FF3D})")
    pff.add_argument("--views", type=int, default=10, help="images per call: the query + 9 references (default 10)")
    pff.add_argument("--repeat", type=int, default=5, help="timed calls (default 5)")
    pff.add_argument("--warmup", type=int, default=1, help="untimed calls first (default 1)")
    pff.add_argument("--set", action="append", metavar="KEY=VALUE",
                     help="FF3D config override, e.g. ff3d.random_init=true")
    pff.add_argument("--no-intrinsics", action="store_true", help="do not pass the camera intrinsics")
    pff.add_argument("--json", help="also write the measurements to this JSON file")
    pff.set_defaults(func=cmd_perf_ff3d)

    pft = pfsub.add_parser("filter", help="particle-filter step latency against N_p (fig:particle_count_tradeoff)",
                           description="Replay the recorded synthetic-indoor stream (benchmarks/data/"
                           "synthetic_indoor_filter.npz) through ours' own loop at each N_p and report the per-frame "
                           "filter-stage latency (median, P90) beside the paper's published figures.")
    pft.add_argument("--particles", default="50,100,200,500,1000,2000", help="comma list of N_p")
    pft.add_argument("--repeat", type=int, default=3, help="replays per N_p (seeds 0, 1, ...; default 3)")
    pft.add_argument("--numpy", action="store_true", help="time the pure-numpy path (compiled kernels off)")
    pft.add_argument("--fixture", help="another recorded stream (.npz from scripts/record_filter_fixture.py)")
    pft.add_argument("-o", "--output", default="perf-filter.png", help="figure path (.png and .svg are written)")
    pft.add_argument("--json", help="also write the measurements to this JSON file")
    pft.set_defaults(func=cmd_perf_filter)

    pfr = pfsub.add_parser("frame", help="online time per query frame split by stage (FF3D call, decode, references, "
                           "filter, rest)", description="Run each method once (cached descriptors, maps and FF3D "
                           "outputs are used when present) and split its per-frame online time.")
    pfr.add_argument("--method", default="ours,vpr-ff3d", help="comma list (default ours,vpr-ff3d)")
    pfr.add_argument("--descriptor", default=DEFAULT_DESCRIPTOR)
    pfr.add_argument("--ff3d", default=DEFAULT_FF3D)
    pfr.add_argument("--dataset", default=DEFAULT_DATASET)
    pfr.add_argument("--query", default="", help="query sequence (default: the dataset's first)")
    pfr.add_argument("--seed", type=int, default=0)
    pfr.add_argument("--set", action="append", metavar="KEY=VALUE", help="config override, e.g. filter.n_particles=200")
    pfr.add_argument("--cache-dir")
    pfr.add_argument("--json", help="also write the split to this JSON file")
    pfr.set_defaults(func=cmd_perf_frame)

    dsp = sub.add_parser("datasets", help="dataset tools")
    dsub = dsp.add_subparsers(dest="datasets_command", metavar="ACTION", parser_class=_Parser, required=True)
    dc = dsub.add_parser("check", help="validate a dataset's layout and print per-sequence counts and problems")
    dc.add_argument("--dataset", required=True)
    dc.add_argument("--data-root", help="where the dataset lies (else $TOPOBENCH_DATA_<NAME>)")
    dc.add_argument("--set", action="append", metavar="KEY=VALUE", help="dataset.* overrides (e.g. split)")
    dc.set_defaults(func=cmd_datasets_check)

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
    from topobench.harness.lifecycle import install

    install()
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
        print(f"bench: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("bench: interrupted", file=sys.stderr)
        return 130
    except BaseException as exc:  # noqa: BLE001 - one line for the user; --debug shows the traceback
        from topobench.harness.lifecycle import interrupted

        if interrupted():  # a worker died of the same Ctrl-C (a broken pool): the interrupt is what happened
            print("bench: interrupted", file=sys.stderr)
            return 130
        if isinstance(exc, SystemExit):
            raise
        if debug:
            traceback.print_exc()
        if isinstance(exc, OSError):  # the file system said no (permissions, full disk, a file for a directory)
            where = f": {exc.filename}" if exc.filename else ""
            print(f"bench: error: {exc.strerror or exc}{where}", file=sys.stderr)
            return 2
        print(f"bench: internal error: {type(exc).__name__}: {_one_line(exc)} (rerun with --debug for the "
              "traceback)", file=sys.stderr)
        return 1


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


if __name__ == "__main__":
    sys.exit(main())
