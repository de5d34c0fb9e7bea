"""Stored results → leaderboard, figures and report: the library calls behind ``bench leaderboard``, ``bench
plot`` and ``bench report`` (the same calls a notebook makes; each returns its object or the path it wrote).

Runs are chosen with :func:`topobench.notebook.select_runs` (the one ``where`` matching of the package);
tables come from :mod:`topobench.leaderboard.table` (paper Table 2 layout), figures from
:mod:`topobench.leaderboard.plots`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from topobench.harness.errors import UserError

if TYPE_CHECKING:
    import pandas as pd

    from topobench.harness.store.results import RunResult

__all__ = ["Leaderboard", "parse_where", "matching_runs", "leaderboard", "plot", "plot_map", "report", "PLOTS"]

PathLike = str | os.PathLike[str]

#: the figures of stored results ``plot`` draws, with what each shows
PLOTS = {"trajectory": "estimate vs ground truth of one run, coloured by position error",
         "errors": "position error over frames of several runs on one query",
         "recall": "recall curves R_loc(λr, λδ) with their AUC, per group and dataset",
         "sweep": "a metric against a swept config value (e.g. config.filter.n_particles)"}


Where = Mapping[str, Any] | Sequence[str] | None


def parse_where(where: Where) -> dict[str, Any]:
    """``where`` as a mapping: a mapping as is, or ``KEY=VALUE`` strings (``--where``)."""
    if isinstance(where, Mapping):
        return dict(where)
    out = {}
    for item in where or []:
        k, sep, v = item.partition("=")
        if not sep:
            raise UserError(f"malformed --where {item!r}: expected key=value")
        out[k] = v
    return out


def matching_runs(paths: Sequence[PathLike], where: Where = None) -> list[RunResult]:
    """The stored results under ``paths`` whose flat fields match ``where`` (a mapping or ``KEY=VALUE``
    strings; :func:`topobench.notebook.select_runs`: a deterministic run matches any seed)."""
    from topobench.harness.store.results import iter_results
    from topobench.notebook import select_runs

    where = parse_where(where)
    runs = list(iter_results(*[Path(p) for p in paths]))
    if not runs:
        raise UserError(f"no results found in {', '.join(map(str, paths))}")
    out = select_runs(runs, where, option="--where")
    if not out:
        raise UserError("no runs match the filter")
    return out


@dataclass
class Leaderboard:
    """A leaderboard of stored results: the table (or, with ``matrix``, one matrix per method) and its
    rendering in ``fmt`` (with the tolerance note where the format has room for it)."""

    text: str
    table: pd.DataFrame | None = None
    matrices: dict[str, pd.DataFrame] | None = None


def leaderboard(paths: Sequence[PathLike], *, by: Sequence[str] = (), where: Where = None,
                matrix: str | Sequence[str] | None = None, metric: str = "auc_avg", latency: bool = False,
                ci: float | None = None, fmt: str = "markdown", merge: Sequence[str] = ()) -> Leaderboard:
    """Aggregate the results under ``paths`` (paper Table 2 layout): one row per method, descriptor, FF3D model
    and differing configuration (:func:`topobench.leaderboard.table.leaderboard`), broken down further ``by``
    run fields, averaged over the ``merge`` fields (said in a note); ``matrix``
    (two fields as a comma list or a pair, e.g. descriptor,ff3d) gives a ROWS × COLS matrix of ``metric``
    per method instead; ``latency`` adds the online latency columns, ``ci`` bootstrap confidence intervals
    at that level."""
    from topobench.harness.store.results import iter_results
    from topobench.leaderboard import table as T

    where = parse_where(where)
    df = T.results_frame(iter_results(*[Path(p) for p in paths]))
    if matrix:
        raw = matrix if isinstance(matrix, str) else ",".join(matrix)
        axes = [a for a in raw.split(",") if a]
        if len(axes) != 2:
            raise UserError(f"--matrix {raw!r}: expected two fields, e.g. descriptor,ff3d")
        mats = T.matrix(df, axes[0], axes[1], metric, where=where)
        return Leaderboard(T.render_matrix(mats, fmt), matrices=mats)
    if ci is not None and not 0 < ci < 100:
        raise UserError(f"--ci {ci:g}: expected a confidence level in (0, 100), e.g. 95")
    table = T.leaderboard(df, by=list(by), where=where, latency=latency, ci=ci, merge=list(merge))
    text = T.render(table, fmt, by=table.attrs["row_keys"])
    for note in (T.tolerance_note(df, fmt), T.merged_note(table, fmt)):
        if note and fmt not in ("csv", "json"):
            text += "\n\n" + note
    return Leaderboard(text, table=table)


def plot(kind: str, paths: Sequence[PathLike], output: PathLike, *, where: Where = None,
         by: str = "method", param: str | None = None, metric: str = "auc") -> Path:
    """Draw figure ``kind`` (:data:`PLOTS`) of the matching stored results into ``output`` (PNG or SVG by
    its suffix); ``by`` is the comma list of label/group fields, ``param`` the swept field of ``sweep``."""
    from topobench.harness.host.validate import output_file
    from topobench.leaderboard import plots

    out = output_file(Path(output))
    if kind not in PLOTS:
        raise UserError(f"unknown plot {kind!r}; plots: {', '.join(PLOTS)}, map")
    runs = matching_runs(paths, where)
    if kind == "trajectory":
        if len(runs) > 1:
            raise UserError(f"{len(runs)} runs match; narrow with --where (e.g. method=ours --where seed=0) or "
                            "give one run directory")
        return plots.plot_trajectory(runs[0], out)
    if kind == "errors":
        return plots.plot_errors_over_frames(runs, out, fields=by.split(","))
    if kind == "recall":
        return plots.plot_recall(runs, out, fields=by.split(","))
    from topobench.leaderboard.table import results_frame

    if param is None:
        raise UserError("plot sweep needs the swept field (--param, e.g. config.filter.n_particles)")
    return plots.plot_sweep(results_frame(runs).to_dict("records"), param, out, metric=metric, group=by)


def plot_map(output: PathLike, *, method: str = "ours", descriptor: str = "effnet-gem", ff3d: str = "opencv-sfm",
             dataset: str = "synthetic-indoor", sets: Sequence[str] = ()) -> Path:
    """Build (or load from the cache) ``method``'s deployable topometric map and draw its place ellipses,
    headings and representatives over the map trajectory."""
    import numpy as np

    from topobench.harness.host.config import parse_sets
    from topobench.harness.host.registry import get_registry
    from topobench.harness.host.validate import output_file
    from topobench.harness.running.runner import Resolved, RunSpec, bound_dataset, map_dir_of
    from topobench.harness.store.cache import Cache
    from topobench.leaderboard import plots

    out = output_file(Path(output))
    registry = get_registry()
    cls = registry.get("method", method).load()
    from topobench.localization.topomap import TopoMap

    if getattr(cls, "map_type", None) is not TopoMap:
        raise UserError(f"method {method!r} does not build a topometric map (plot map draws ours' places)")
    spec = RunSpec.probe(method, descriptor, ff3d, dataset, parse_sets(sets))
    res = Resolved(spec, registry)
    from topobench.harness.running.progress import current

    cache = Cache()
    ds = bound_dataset(res.entries["dataset"], res.overrides["dataset"], cache)
    map_dir = map_dir_of(spec, cache, registry, progress=current())   # a cold map renders the world first
    poses = np.concatenate([[f.pose for f in s.frames] for s in ds.map_sequences()])
    return plots.plot_topomap(map_dir, out, map_poses=poses)


def report(paths: Sequence[PathLike], output: PathLike, *, where: Where = None,
           title: str = "topobench report") -> Path:
    """One static offline HTML page of the matching results (leaderboards, matrix, plots); its figures go
    to ``<output stem>_files/`` (removed again when the page cannot be written)."""
    from topobench.harness.host.validate import output_file
    from topobench.leaderboard.report import write_report

    out = output_file(Path(output))
    files = out.parent / (out.stem + "_files")
    if files.exists() and not files.is_dir():
        raise UserError(f"-o {out}: its figure directory {files} exists and is not a directory")
    runs = matching_runs(paths, where)
    existed = files.exists()
    try:
        return write_report(runs, out, title=title)
    except BaseException:
        if not existed:  # leave nothing half-written behind
            import shutil

            shutil.rmtree(files, ignore_errors=True)
        raise
