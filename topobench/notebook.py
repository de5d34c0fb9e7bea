"""The notebook API: stored results as pandas DataFrames (in the spirit of evo's pandas bridge).

>>> import topobench
>>> runs = topobench.load_results("results/", where={"method": "ours"})   # one row per run
>>> frames = topobench.load_frames("results/", where={"query": "night", "seed": 0})   # one row per frame

Both read through :func:`topobench.harness.store.results.iter_results` (the validated result store) and the
leaderboard's :func:`~topobench.leaderboard.table.results_frame`, so a DataFrame has exactly the fields that
``bench leaderboard --where`` and ``bench plot --where`` filter on.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Union

if TYPE_CHECKING:
    import pandas as pd

    from topobench.harness.store.results import RunResult

__all__ = ["load_results", "load_frames", "select_runs", "RUN_KEYS"]

#: the columns that name a run (and come first in both frames)
RUN_KEYS = ("method", "descriptor", "ff3d", "dataset", "query", "seed", "config_hash", "run_id")

Paths = Union[str, "os.PathLike[str]", Iterable[Union[str, "os.PathLike[str]"]]]


def _paths(path: Paths) -> list[Path]:
    if isinstance(path, (str, os.PathLike)):
        return [Path(path)]
    return [Path(p) for p in path]


def _matches(value: Any, wanted: Any, field: str) -> bool:
    if callable(wanted):
        return bool(wanted(value))
    if isinstance(wanted, (list, tuple, set, frozenset)):
        return any(_matches(value, w, field) for w in wanted)
    # a deterministic run (seed None) is the same run for every seed, as for ``bench plot --where seed=N``
    if field == "seed" and value is None:
        return True
    return value == wanted or str(value) == str(wanted)


def select_runs(runs: Iterable[RunResult], where: Mapping[str, Any] | None = None, *,
                option: str | None = None) -> list[RunResult]:
    """The runs whose flat fields (``method``, ``query``, ``seed``, ``config.filter.alpha``, metrics, …) match
    ``where``: field → a value (compared as is or as text), a list of values (any of them), or a predicate.
    An unknown field is a :class:`~topobench.harness.errors.UserError` naming ``option`` (e.g. ``--where``,
    as ``bench plot`` and ``bench report`` say it) or ``where``."""
    from topobench.harness.errors import UserError

    out = []
    for r in runs:
        row = r.flat()
        for k in where or {}:
            if k not in row:
                what = f"{option} {k}" if option else f"where {k!r}"
                raise UserError(f"{what}: no such field; fields: {', '.join(sorted(row))}")
        if all(_matches(row[k], v, k) for k, v in (where or {}).items()):
            out.append(r)
    return out


def _runs(path: Paths, where: Mapping[str, Any] | None) -> list[RunResult]:
    from topobench.harness.errors import UserError
    from topobench.harness.store.results import iter_results

    paths = _paths(path)
    runs = [r for r in iter_results(*paths) if r.status == "ok"]
    if not runs:
        raise UserError(f"no finished runs found in {', '.join(map(str, paths))}")
    chosen = select_runs(runs, where)
    if not chosen:
        raise UserError(f"no run matches {dict(where or {})}")
    return chosen


def load_results(path: Paths, where: Mapping[str, Any] | None = None) -> pd.DataFrame:
    """One row per finished run under ``path`` (a results directory, a run directory, or several): the run
    keys (:data:`RUN_KEYS`), the configuration as ``config.<section>.<key>``, the metrics (``auc``,
    ``ep_median``, … as in eq:recall_auc and the paper's Table 2), ``timing.*`` in seconds, the derived
    per-frame latencies in ms, and ``path``. ``where`` filters (see :func:`select_runs`)."""
    from topobench.leaderboard.table import results_frame

    df = results_frame(_runs(path, where))
    first = [c for c in RUN_KEYS if c in df.columns]
    return df[first + [c for c in df.columns if c not in first]].reset_index(drop=True)


def load_frames(path: Paths, where: Mapping[str, Any] | None = None, evaluated_only: bool = False) -> pd.DataFrame:
    """One row per query frame of every matching run: the run keys, then the run's ``frames.csv`` — the
    estimate (``x``, ``y``, ``yaw``), the ground truth (``gt_x``, ``gt_y``, ``gt_yaw``), the errors (``e_p`` [m],
    ``e_theta_deg``), per-frame latencies and the method's diagnostics. ``evaluated_only`` drops the frames
    that are not scored (the first frame initialises the filter)."""
    import pandas as pd

    parts = []
    for r in _runs(path, where):
        f = r.frames.copy()
        if evaluated_only and "evaluated" in f:
            f = f[f["evaluated"].astype(bool)]
        keys = {k: (r.run_id if k == "run_id" else r.run.get(k)) for k in RUN_KEYS}
        for i, (k, v) in enumerate(keys.items()):
            f.insert(i, k, v)
        parts.append(f)
    return pd.concat(parts, ignore_index=True)
