"""The paper's Table 2 (``tab:overall_localization``) over stored results, aggregated as DESIGN §3.4."""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence

import numpy as np
import pandas as pd

from topobench.harness.errors import UserError
from topobench.harness.metrics import aggregate
from topobench.harness.results import RunResult

__all__ = ["results_frame", "leaderboard", "render", "COLUMNS"]

COLUMNS = {"ep_mean": "e_p mean [m]", "ep_median": "e_p med. [m]", "ep_p90": "e_p P90 [m]",
           "eth_mean": "e_θ mean [°]", "eth_median": "e_θ med. [°]", "eth_p90": "e_θ P90 [°]", "auc": "AUC",
           "map_size_mib": "map [MiB]"}
LOWER_IS_BETTER = {"ep_mean", "ep_median", "ep_p90", "eth_mean", "eth_median", "eth_p90", "map_size_mib"}


def results_frame(results: Iterable[RunResult]) -> pd.DataFrame:
    rows = [r.flat() for r in results if r.status == "ok"]
    if not rows:
        raise UserError("no finished runs found in the given results")
    return pd.DataFrame(rows)


def leaderboard(df: pd.DataFrame, by: Sequence[str] = ("method",), where: dict[str, str] | None = None
                ) -> pd.DataFrame:
    """One row per (dataset, *by): the Table 2 columns, run/seed counts, a flag for incomplete seeds."""
    for key, value in (where or {}).items():
        if key not in df:
            raise UserError(f"--where {key}: no such field; fields: {', '.join(sorted(df.columns))}")
        df = df[df[key].astype(str) == value]
    if df.empty:
        raise UserError("no runs match the filter")
    for key in by:
        if key not in df:
            raise UserError(f"--by {key}: no such field; fields: {', '.join(sorted(df.columns))}")
    keys = [k for k in COLUMNS]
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
        rows.append(row)
    out = pd.DataFrame(rows).sort_values(["dataset", *by]).reset_index(drop=True)
    if "method" in out:
        out["keeps_images"] = [_keeps_images(m) for m in out["method"]]
    return out


def _keeps_images(method: str) -> bool:
    """Whether a method's deployable map keeps reference images (from its plugin; unknown → True)."""
    from topobench.harness.registry import get_registry

    try:
        return bool(getattr(get_registry().get("method", method).load(), "keeps_images", True))
    except Exception:  # noqa: BLE001 - a leaderboard of foreign results must still render
        return True


def render(table: pd.DataFrame, fmt: str = "markdown", by: Sequence[str] = ("method",)) -> str:
    """Render a leaderboard; in markdown/latex/html the best value per dataset and column is bold."""
    if fmt == "json":
        return json.dumps(table.to_dict("records"), indent=1, default=float)
    if fmt == "csv":
        return table.to_csv(index=False)
    shown = table.astype(object)
    underline = set()
    if "keeps_images" in table:
        for _, idx in table.groupby("dataset").groups.items():
            keep = [i for i in idx if table.loc[i, "keeps_images"]]
            if len(keep) > 1:
                underline.add(min(keep, key=lambda i: table.loc[i, "map_size_mib"]))
    for col in COLUMNS:
        for _, idx in table.groupby("dataset").groups.items():
            vals = table.loc[idx, col]
            best = vals.min() if col in LOWER_IS_BETTER else vals.max()
            for i in idx:
                v = table.loc[i, col]
                txt = f"{v:.3f}" if col != "map_size_mib" else f"{v:.1f}"
                if col == "map_size_mib" and i in underline:
                    txt = {"markdown": f"<u>{txt}</u>", "latex": f"\\underline{{{txt}}}",
                           "html": f"<u>{txt}</u>"}.get(fmt, txt)
                if len(idx) > 1 and np.isclose(v, best):
                    txt = {"markdown": f"**{txt}**", "latex": f"\\textbf{{{txt}}}",
                           "html": f"<b>{txt}</b>"}.get(fmt, txt)
                shown.loc[i, col] = txt
    shown = shown.rename(columns=COLUMNS)
    from tabulate import tabulate

    tablefmt = {"markdown": "github", "latex": "latex_raw", "html": "unsafe_html", "plain": "simple"}[fmt]
    hidden = [c for c in ("incomplete", "keeps_images") if c in shown]
    text = tabulate(shown.drop(columns=hidden), headers="keys", tablefmt=tablefmt, showindex=False,
                    disable_numparse=True)
    if table["incomplete"].any():
        text += "\n\nwarning: some cells mix query sequences with different numbers of seeds"
    return text
