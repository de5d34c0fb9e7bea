"""The paper's Table 2 (``tab:overall_localization``) over stored results, aggregated as DESIGN §3.4."""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence

import numpy as np
import pandas as pd

from topobench.harness.errors import UserError
from topobench.harness.store.results import RunResult
from topobench.leaderboard import escape as esc
from topobench.metrics import aggregate

__all__ = ["results_frame", "leaderboard", "render", "matrix", "render_matrix", "tolerance_note", "COLUMNS",
           "LATENCY_COLUMNS"]

COLUMNS = {"ep_mean": "e_p mean [m]", "ep_median": "e_p med. [m]", "ep_p90": "e_p P90 [m]",
           "eth_mean": "e_θ mean [°]", "eth_median": "e_θ med. [°]", "eth_p90": "e_θ P90 [°]", "auc": "AUC",
           "map_size_mib": "map [MiB]"}
LATENCY_COLUMNS = {"latency_ms": "ms/frame", "ff3d_ms": "FF3D ms/frame", "ff3d_failed_pct": "FF3D failed [%]"}
#: per-run counts of frames whose metric observation failed (FF3D failure or a degenerate alignment), as each
#: method stores them: ours "metric_failed", vpr-ff3d "fallback" (its estimate then falls back to the top-1 pose)
_FAILED_COUNTS = ("metric_failed", "fallback")
LOWER_IS_BETTER = {"ep_mean", "ep_median", "ep_p90", "eth_mean", "eth_median", "eth_p90", "map_size_mib",
                   *LATENCY_COLUMNS}
_NOT_ONLINE = {"map_descriptors_s", "map_build_s", "total_s"}


def _latencies(row: dict) -> tuple[float, float, int]:
    """Online latency per query frame [ms] from a run's stored stage totals (DESIGN §3.3 timing keys: every
    ``*_s`` stage of localization, not the map stages), the FF3D share of it, and the FF3D cache hits."""
    n = row.get("timing.n_query_frames") or row.get("n_frames") or 0
    stages = [k for k in row if k.startswith("timing.") and k.endswith("_s") and k[7:] not in _NOT_ONLINE]
    total = sum(float(row[k]) for k in stages if pd.notna(row[k]))
    ff3d = float(row.get("timing.ff3d_s") or 0.0)
    hits = int(row.get("timing.ff3d_cache_hits") or 0)
    return (1e3 * total / n, 1e3 * ff3d / n, hits) if n else (float("nan"), float("nan"), hits)


def _failed_pct(row: dict) -> float:
    """Share of frames [%] whose metric observation failed; NaN for a method without one (ALLOM)."""
    n = row.get("n_frames") or 0
    for key in _FAILED_COUNTS:
        if row.get(key) is not None and pd.notna(row[key]) and n:
            return 100.0 * float(row[key]) / n
    return float("nan")


def results_frame(results: Iterable[RunResult]) -> pd.DataFrame:
    """One flat row per finished run; a run lacking one of the leaderboard's metrics is a named warning (its
    cell shows "–")."""
    import sys

    from topobench.harness.store.results import METRIC_KEYS

    rows = []
    for r in results:
        if r.status != "ok":
            continue
        lacks = [k for k in METRIC_KEYS if r.metrics.get(k) is None]
        if lacks:
            print(f"warning: {r.path or r.run_id}: the result lacks {', '.join(lacks)} (shown as –)", file=sys.stderr)
        row = r.flat()
        row["latency_ms"], row["ff3d_ms"], row["ff3d_cache_hits"] = _latencies(row)
        row["ff3d_failed_pct"] = _failed_pct(row)
        n = row.get("timing.n_query_frames") or 0
        row["filter_ms"] = 1e3 * float(row.get("timing.filter_s") or 0.0) / n if n else float("nan")
        row["path"] = str(r.path) if r.path is not None else None
        rows.append(row)
    if not rows:
        raise UserError("no finished runs found in the given results")
    df = pd.DataFrame(rows)
    for k in METRIC_KEYS:  # a metric no run has is a column of "–", not a crash
        if k not in df:
            df[k] = float("nan")
    _check_tolerances(df)
    return df


def _check_tolerances(df: pd.DataFrame) -> None:
    """One dataset, one pair of tolerances: runs of a dataset scored with different (r, δ) cannot be
    aggregated (an AUC depends on them)."""
    if "tolerance_r" not in df:
        return
    for name, g in df.groupby("dataset"):
        pairs = {(r, d) for r, d in zip(g["tolerance_r"], g["tolerance_delta"], strict=True) if pd.notna(r)}
        if len(pairs) > 1:
            shown = ", ".join(f"({r:g} m, {d:g}°)" for r, d in sorted(pairs))
            raise UserError(f"dataset {name!r}: its runs were scored with different tolerances {shown}; their "
                            "AUCs cannot be aggregated (rerun them, or filter with --where)")


def tolerance_note(df: pd.DataFrame, fmt: str = "plain") -> str | None:
    """A note when several datasets with different tolerances are shown side by side, escaped for ``fmt``
    (it names the datasets)."""
    if "tolerance_r" not in df or df["dataset"].nunique() < 2:
        return None
    tol = df.groupby("dataset")[["tolerance_r", "tolerance_delta"]].first()
    if len({tuple(v) for v in tol.to_numpy()}) < 2:
        return None
    shown = "; ".join(f"{d}: ({r:g} m, {t:g}°)" for d, (r, t) in tol.iterrows())
    note = (f"note: datasets use different tolerances ({shown}); each AUC uses its dataset's own, AUC_avg "
            "averages those AUCs, and errors in metres are never averaged across datasets")
    return esc.cell(note, fmt)


def _filter(df: pd.DataFrame, where: dict[str, str] | None) -> pd.DataFrame:
    for key, value in (where or {}).items():
        if key not in df:
            raise UserError(f"--where {key}: no such field; fields: {', '.join(sorted(df.columns))}")
        df = df[df[key].astype(str) == value]
    if df.empty:
        raise UserError("no runs match the filter")
    return df


#: the fields that say what a row measured: every leaderboard row is one combination of them (and of the
#: configuration values that differ among its runs); seeds, queries and starts are what a row aggregates over
IDENTITY = ("method", "descriptor", "ff3d")
#: fields a row never splits on: a row's trials
AGGREGATED = ("seed", "query", "start")


def _describes_the_experiment(col: str) -> bool:
    """Whether config column ``col`` (``config.<section>.<key>``) can change what a run measures. Where the data
    lives (``dataset.root``) and how a plugin is run (``device``, ``batch_size``, ``cache_size``, a weights path,
    whose content the provenance checks) do not split rows."""
    return col != "config.dataset.root" and not col.endswith((".device", ".batch_size", ".cache_size", ".weights"))


def _short(col: str) -> str:
    """``config.core.filter.alpha`` → ``filter.alpha``; ``config.dataset.seed`` → ``dataset.seed``."""
    return col.removeprefix("config.").removeprefix("core.")


def config_labels(df: pd.DataFrame, keys: Sequence[str]) -> pd.Series:
    """Per run, a short label of the configuration values that differ among the runs sharing ``keys`` (and
    dataset), e.g. ``filter.alpha=0.9``: runs that differ in any of them are never averaged into one row.
    Empty where a group's runs agree on every value."""
    cols = [c for c in df.columns if c.startswith("config.") and _describes_the_experiment(c) and c not in keys]
    labels = pd.Series("", index=df.index, dtype=object)
    if not cols:
        return labels
    text = df[cols].map(lambda v: json.dumps(v, default=str) if isinstance(v, (list, dict)) else
                        ("–" if v is None or (isinstance(v, float) and np.isnan(v)) else str(v)))
    for _, idx in df.groupby([*keys, "dataset"], dropna=False, sort=False).groups.items():
        g = text.loc[idx]
        varying = [c for c in cols if g[c].nunique() > 1]
        if varying:
            labels.loc[idx] = [", ".join(f"{_short(c)}={row[c]}" for c in varying) for _, row in g.iterrows()]
    return labels


def leaderboard(df: pd.DataFrame, by: Sequence[str] = (), where: dict[str, str] | None = None,
                latency: bool = False, ci: float | None = None, n_boot: int = 1000,
                rng: np.random.Generator | None = None, merge: Sequence[str] = ()) -> pd.DataFrame:
    """One row per dataset and combination of method, descriptor, FF3D model and the configuration values that
    differ among the selected runs (column ``config``, when any do): the Table 2 columns, run/seed counts, a
    flag for incomplete seeds. Seeds, queries and starts are aggregated over (``eq:overall``'s protocol).

    ``by`` adds fields to break rows down by (e.g. ``query``); ``merge`` names identity fields to average over
    instead (``descriptor``, ``ff3d``, ``config``, ``method``): the table's ``attrs["merged"]`` says what was
    merged. ``attrs["row_keys"]`` lists the row-key columns. ``latency`` adds the online latency per frame (and
    its FF3D share) from the stored timings; ``ci`` (e.g. 95) adds bootstrap confidence intervals
    ``<key>_lo``/``<key>_hi`` over frames and seeds (:func:`topobench.leaderboard.stats.bootstrap_cell`; reads
    each run's frames table).
    """
    df = _filter(df, where)
    for key in merge:
        if key not in (*IDENTITY, "config"):
            raise UserError(f"--merge {key}: expected some of {', '.join((*IDENTITY, 'config'))}")
    for key in by:
        if key in ("seed", "start"):
            raise UserError(f"--by {key}: a row aggregates over seeds and starts; filter with --where {key}=… instead")
    df = df.copy()
    ident = [k for k in IDENTITY if k not in merge]
    merged = {k: sorted({str(v) for v in df[k]}) for k in IDENTITY if k in merge and k in df and df[k].nunique() > 1}
    df["config"] = "" if "config" in merge else config_labels(df, [*ident, *by])
    if "config" in merge:
        merged_cfg = config_labels(df.drop(columns="config"), ident)
        if merged_cfg.astype(bool).any():
            merged["config"] = sorted(set(merged_cfg) - {""})
    keys_by = [*ident, *(["config"] if df["config"].astype(bool).any() else []),
               *[b for b in by if b not in ident and b != "config"]]
    by = keys_by
    for key in by:
        if key not in df:
            raise UserError(f"--by {key}: no such field; fields: {', '.join(sorted(df.columns))}")
    keys = list(COLUMNS) + (list(LATENCY_COLUMNS) if latency else [])
    recs = df.to_dict("records")
    agg = aggregate(recs, keys=keys, group=by)
    rows = []
    for gkey, cell in agg.items():
        if gkey[-1] == "*":
            continue
        seeds = cell["seeds"]
        n_seeds = {q: len(s) for q, s in seeds.items()}
        row = {"dataset": gkey[-1], **{b: v for b, v in zip(by, gkey[:-1], strict=True)}}
        row.update({k: cell[k] for k in keys})
        row["runs"] = cell["n_runs"]
        row["queries"] = cell["n_queries"]
        row["seeds"] = max(n_seeds.values())
        row["incomplete"] = len(set(n_seeds.values())) > 1
        sel = [r for r in recs if (*(r.get(b) for b in by), r["dataset"]) == gkey] if latency or ci is not None else []
        if latency:
            row["ff3d_cached"] = any(int(r.get("ff3d_cache_hits") or 0) > 0 for r in sel)
        if ci is not None:
            from topobench.leaderboard.stats import bootstrap_cell

            bounds = bootstrap_cell(sel, level=ci, n_boot=n_boot,
                                    rng=rng if rng is not None else np.random.default_rng(0))
            for k, (lo, hi) in bounds.items():
                row[f"{k}_lo"], row[f"{k}_hi"] = lo, hi
        rows.append(row)
    out = pd.DataFrame(rows).sort_values(["dataset", *by], key=lambda c: c.astype(str)).reset_index(drop=True)
    if "method" in out:
        out["keeps_images"] = [_keeps_images(m) for m in out["method"]]
    out.attrs["row_keys"] = list(by)
    out.attrs["merged"] = merged
    return out


def merged_note(table: pd.DataFrame, fmt: str = "plain") -> str | None:
    """The line that says what ``--merge`` averaged into each row, escaped for ``fmt`` (it names plugins)."""
    merged = table.attrs.get("merged") or {}
    if not merged:
        return None
    return esc.cell("merged (--merge): " + "; ".join(f"{k} over {', '.join(v)}" for k, v in merged.items()), fmt)


def _keeps_images(method: str) -> bool:
    """Whether a method's deployable map keeps reference images (from its plugin; unknown → True)."""
    from topobench.harness.host.registry import get_registry

    try:
        return bool(getattr(get_registry().get("method", method).load(), "keeps_images", True))
    except Exception:  # noqa: BLE001 - a leaderboard of foreign results must still render
        return True


def _fmt(col: str, v: float) -> str:
    if pd.isna(v):
        return "–"
    return f"{v:.1f}" if col in ("map_size_mib", *LATENCY_COLUMNS) else f"{v:.3f}"


_BOLD = {"markdown": "**{}**", "latex": "\\textbf{{{}}}", "html": "<b>{}</b>"}
_UNDER = {"markdown": "<u>{}</u>", "latex": "\\underline{{{}}}", "html": "<u>{}</u>"}
#: the "raw"/"unsafe" formats keep the bold and underline markup of the numbers; every name in a cell or header
#: has been escaped for its format before (:mod:`topobench.leaderboard.escape`)
_TABLEFMT = {"markdown": "github", "latex": "latex_raw", "html": "unsafehtml", "plain": "simple"}


def render(table: pd.DataFrame, fmt: str = "markdown", by: Sequence[str] = ("method",)) -> str:
    """Render a leaderboard; in markdown/latex/html the best value per dataset and column is bold, the
    smallest map among methods that keep reference images underlined; with CIs a cell reads
    ``value [lo, hi]``."""
    if fmt == "json":
        return json.dumps(table.to_dict("records"), indent=1, default=float)
    if fmt == "csv":
        return _csv(table)
    columns = dict(COLUMNS) | {k: v for k, v in LATENCY_COLUMNS.items() if k in table}
    shown = table.astype(object)
    for col in table.columns:     # the names (dataset, the row keys): data, escaped for the format; a run
        if col not in columns:    # without an FF3D model (ALLOM) shows "–", not nan or None
            dash = col in (*IDENTITY, "config")
            shown[col] = ["–" if dash and (v is None or (isinstance(v, float) and np.isnan(v))) else
                          v if v is None or isinstance(v, (bool, float, int)) else esc.cell(v, fmt)
                          for v in table[col]]
    underline = set()
    if "keeps_images" in table:
        for _, idx in table.groupby("dataset").groups.items():
            keep = [i for i in idx if table.loc[i, "keeps_images"]]
            if len(keep) > 1:
                underline.add(min(keep, key=lambda i: table.loc[i, "map_size_mib"]))
    for col in columns:
        for _, idx in table.groupby("dataset").groups.items():
            vals = table.loc[idx, col]
            best = vals.min() if col in LOWER_IS_BETTER else vals.max()
            for i in idx:
                v = table.loc[i, col]
                txt = _fmt(col, v)
                if col == "map_size_mib" and i in underline and fmt in _UNDER:
                    txt = _UNDER[fmt].format(txt)
                if len(idx) > 1 and pd.notna(v) and np.isclose(v, best) and fmt in _BOLD:
                    txt = _BOLD[fmt].format(txt)
                if f"{col}_lo" in table:
                    txt += f" [{_fmt(col, table.loc[i, f'{col}_lo'])}, {_fmt(col, table.loc[i, f'{col}_hi'])}]"
                shown.loc[i, col] = txt
    shown = shown.rename(columns={c: _header(c, columns, fmt) for c in shown.columns})
    from tabulate import tabulate

    hidden = [esc.cell(c, fmt) for c in table.columns if c in ("incomplete", "keeps_images", "ff3d_cached")
              or c.endswith(("_lo", "_hi"))]
    text = tabulate(shown.drop(columns=hidden), headers="keys", tablefmt=_TABLEFMT[fmt], showindex=False,
                    disable_numparse=True)
    notes = []
    if table["incomplete"].any():
        notes.append("warning: some cells mix query sequences with different numbers of seeds")
    if "ff3d_cached" in table and table["ff3d_cached"].any():
        notes.append("note: some latencies include FF3D outputs served from the cache (rerun with --no-cache "
                     "to time the model)")
    if any(c.endswith("_lo") for c in table.columns):
        notes.append("intervals: bootstrap over seeds, starts and frames (the paper reports none)")
    if notes:
        sep = "<br>\n" if fmt == "html" else "\n"
        text += "\n\n" + sep.join(notes)
    return text


def _header(col: str, columns: dict[str, str], fmt: str) -> str:
    """A column's header: a field name is data (escaped for ``fmt``); a metric's header is ours, escaped only in
    LaTeX (its ``_`` and ``%``)."""
    if col not in columns:
        return esc.cell(col, fmt)
    return esc.cell(columns[col], fmt) if fmt == "latex" else columns[col]


def _csv(table: pd.DataFrame) -> str:
    """CSV whose text cells and headers cannot act as spreadsheet formulas (:func:`escape.csv_cell`)."""
    out = table.copy()
    for col in out.columns:
        if not pd.api.types.is_numeric_dtype(out[col]) and not pd.api.types.is_bool_dtype(out[col]):
            out[col] = [esc.csv_cell(v) for v in out[col]]
    return out.rename(columns=esc.csv_cell).to_csv(index=False)


def matrix(df: pd.DataFrame, rows: str = "descriptor", cols: str = "ff3d", metric: str = "auc_avg",
           where: dict[str, str] | None = None) -> dict[str, pd.DataFrame]:
    """The descriptor × FF3D matrix, one per method: cell = ``metric`` aggregated as DESIGN §3.4.

    ``auc_avg`` is the equal-weight mean over datasets of per-dataset AUCs (each with its own tolerances);
    any other metric needs a single dataset (errors in metres are never averaged across datasets).
    Runs that ignore a choice (ALLOM: no FF3D) appear in column ``-``. Returns ``{method: DataFrame}``
    with the cell values, and ``.attrs["runs"]`` holding the run counts behind each cell.
    """
    df = _filter(df, where)
    for key in (rows, cols):
        if key not in df:
            raise UserError(f"--matrix {key}: no such field; fields: {', '.join(sorted(df.columns))}")
    df = df.assign(**{rows: df[rows].fillna("-"), cols: df[cols].fillna("-")})
    if metric == "auc_avg":
        keys = ["auc"]
    elif metric in COLUMNS or metric in LATENCY_COLUMNS:
        if df["dataset"].nunique() > 1:
            raise UserError(f"--metric {metric}: the results span datasets {sorted(df['dataset'].unique())}; "
                            "only auc_avg may combine datasets (add --where dataset=NAME)")
        keys = [metric]
    else:
        raise UserError(f"--metric {metric!r}: expected auc_avg or one of {', '.join([*COLUMNS, *LATENCY_COLUMNS])}")
    out: dict[str, pd.DataFrame] = {}
    group = ("method", rows, cols)
    agg = aggregate(df.to_dict("records"), keys=keys, group=group)
    for method in sorted(df["method"].unique()):
        cells: dict[tuple[str, str], float] = {}
        counts: dict[tuple[str, str], int] = {}
        for gkey, cell in agg.items():
            if gkey[0] != method:
                continue
            if metric == "auc_avg" and gkey[-1] == "*":
                cells[(gkey[1], gkey[2])] = cell["auc_avg"]
            elif metric != "auc_avg" and gkey[-1] != "*":
                cells[(gkey[1], gkey[2])] = cell[metric]
            if gkey[-1] != "*":
                counts[(gkey[1], gkey[2])] = counts.get((gkey[1], gkey[2]), 0) + cell["n_runs"]
        r_vals = sorted({k[0] for k in cells})
        c_vals = sorted({k[1] for k in cells})
        m = pd.DataFrame([[cells.get((r, c), np.nan) for c in c_vals] for r in r_vals], index=r_vals, columns=c_vals)
        m.index.name, m.columns.name = rows, cols
        m.attrs["runs"] = counts
        m.attrs["metric"] = metric
        out[method] = m
    return out


def render_matrix(mats: dict[str, pd.DataFrame], fmt: str = "markdown") -> str:
    """Render :func:`matrix` output, one table per method; the best cell of each is bold."""
    from tabulate import tabulate

    if fmt == "json":
        return json.dumps({m: {"rows": t.index.name, "cols": t.columns.name, "metric": t.attrs.get("metric"),
                               "values": {r: t.loc[r].to_dict() for r in t.index}} for m, t in mats.items()},
                          indent=1, default=float)
    parts = []
    for method, t in mats.items():
        metric = t.attrs.get("metric", "auc_avg")
        if fmt == "csv":
            parts.append(_csv(t.assign(method=method).reset_index()))
            continue
        lower = metric in LOWER_IS_BETTER
        finite = t.to_numpy()[np.isfinite(t.to_numpy(dtype=float))]
        best = (finite.min() if lower else finite.max()) if finite.size else np.nan
        body = []
        for r in t.index:
            line = [esc.cell(r, fmt)]
            for c in t.columns:
                v = t.loc[r, c]
                txt = _fmt(metric, v) if pd.notna(v) else "–"
                if pd.notna(v) and t.size > 1 and np.isclose(v, best) and fmt in _BOLD:
                    txt = _BOLD[fmt].format(txt)
                n = t.attrs.get("runs", {}).get((r, c))
                line.append(f"{txt} ({n})" if n and fmt != "latex" else txt)
            body.append(line)
        slash = r"\textbackslash{}" if fmt == "latex" else "\\"
        head = [f"{esc.cell(t.index.name, fmt)} {slash} {esc.cell(t.columns.name, fmt)}",
                *(esc.cell(c, fmt) for c in t.columns)]
        title = esc.cell(f"{method}: {metric} (runs per cell in parentheses)", fmt)
        table = tabulate(body, headers=head, tablefmt=_TABLEFMT.get(fmt, "github"), disable_numparse=True)
        parts.append({"markdown": f"**{title}**\n\n{table}", "html": f"<h3>{title}</h3>\n{table}"}.get(
            fmt, f"{title}\n{table}"))
    return "\n\n".join(parts)
