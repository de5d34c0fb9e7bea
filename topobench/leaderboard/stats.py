"""Bootstrap confidence intervals for leaderboard cells (an addition: the paper reports none)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from topobench.harness.errors import UserError

__all__ = ["bootstrap_cell", "frame_errors", "start_errors"]

KEYS = ("ep_mean", "ep_median", "ep_p90", "eth_mean", "eth_median", "eth_p90", "auc")


def _evaluated_frames(path: str | Path) -> pd.DataFrame:
    """A stored run's frames table, evaluated frames only (the initialising frame excluded, as the metrics)."""
    file = Path(path) / "frames.csv"
    if not file.exists():
        raise UserError(f"--ci needs the frames table of every run; {file} is missing")
    f = pd.read_csv(file)
    return f[f["evaluated"].astype(bool)] if "evaluated" in f else f


def frame_errors(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """The evaluated frames' (e_p, e_θ) of a stored run (the initialising frame excluded, as the metrics)."""
    f = _evaluated_frames(path)
    return f["e_p"].to_numpy(float), f["e_theta_deg"].to_numpy(float)


def start_errors(path: str | Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """The evaluated frames' (e_p, e_θ) of a stored run, one pair per start (``evaluation.starts``; a run
    without a ``start`` column has one start)."""
    f = _evaluated_frames(path)
    if "start" not in f:
        return [(f["e_p"].to_numpy(float), f["e_theta_deg"].to_numpy(float))]
    return [(g["e_p"].to_numpy(float), g["e_theta_deg"].to_numpy(float)) for _, g in f.groupby("start", sort=True)]


def _stats(ep: np.ndarray, et: np.ndarray, r: float, delta: float) -> dict[str, np.ndarray]:
    """Per-row summary statistics of (B, n) resampled errors (same definitions as ``metrics.summarize``)."""
    m = np.maximum(ep / r, et / delta)
    return {"ep_mean": ep.mean(1), "ep_median": np.median(ep, 1), "ep_p90": np.percentile(ep, 90, axis=1),
            "eth_mean": et.mean(1), "eth_median": np.median(et, 1), "eth_p90": np.percentile(et, 90, axis=1),
            "auc": np.clip(1.0 - m, 0.0, None).mean(1)}


def bootstrap_cell(runs: Sequence[Mapping[str, Any]], *, level: float = 95.0, n_boot: int = 1000,
                   rng: np.random.Generator) -> dict[str, tuple[float, float]]:
    """Percentile interval of each metric of one leaderboard cell, resampling as the cell is aggregated
    (run → start → seed → query): per query, its seeds (runs) with replacement; within each run its starts
    with replacement (``evaluation.starts``) and within each start its frames with replacement; then the mean
    over the resampled starts, the mean over the resampled seeds and the equal-weight mean over the queries
    (DESIGN §3.4).

    A query with one seed contributes no seed resampling, a run with one start no start resampling (and draws
    nothing for it: one-start results give the intervals they gave before starts existed); a deterministic
    method likewise.
    """
    if not 0 < level < 100:
        raise UserError(f"--ci {level}: expected a confidence level in (0, 100), e.g. 95")
    by_query: dict[str, list[Mapping[str, Any]]] = defaultdict(list)
    for run in runs:
        by_query[run["query"]].append(run)
    total = {k: np.zeros(n_boot) for k in KEYS}
    cols = np.arange(n_boot)[:, None]
    for query_runs in by_query.values():
        per_run = []
        for run in query_runs:
            per_start = []
            for ep, et in start_errors(run["path"]):
                if ep.size == 0:
                    raise UserError(f"run {run.get('run_id')} has no evaluated frames")
                idx = rng.integers(0, ep.size, (n_boot, ep.size))
                per_start.append(_stats(ep[idx], et[idx], float(run["tolerance_r"]), float(run["tolerance_delta"])))
            if len(per_start) == 1:
                per_run.append(per_start[0])
                continue
            pick_s = rng.integers(0, len(per_start), (n_boot, len(per_start)))
            per_run.append({k: np.stack([p[k] for p in per_start])[pick_s, cols].mean(1) for k in KEYS})
        pick = rng.integers(0, len(per_run), (n_boot, len(per_run)))
        for k in KEYS:
            vals = np.stack([p[k] for p in per_run])           # (runs, B)
            total[k] += vals[pick, cols].mean(1)
    alpha = (100.0 - level) / 2
    return {k: (float(np.percentile(v / len(by_query), alpha)), float(np.percentile(v / len(by_query), 100 - alpha)))
            for k, v in total.items()}
