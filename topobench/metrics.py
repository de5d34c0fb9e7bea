"""Evaluation metrics of the paper (``sec:experiments:metrics``) and their aggregation (DESIGN §3.4)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from topobench.geometry.se2 import wrap

__all__ = ["pose_errors", "recall", "auc", "summarize", "aggregate", "SUMMARY_KEYS"]

SUMMARY_KEYS = ("ep_mean", "ep_median", "ep_p90", "eth_mean", "eth_median", "eth_p90", "auc")


def pose_errors(estimates: ArrayLike, ground_truth: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``e_p = ‖p̂ − p‖₂`` [m] and ``e_θ = 180/π · |wrap(θ̂ − θ)|`` [deg] per frame."""
    est = np.asarray(estimates, dtype=np.float64).reshape(-1, 3)
    gt = np.asarray(ground_truth, dtype=np.float64).reshape(-1, 3)
    if est.shape != gt.shape:
        raise ValueError(f"{est.shape[0]} estimates for {gt.shape[0]} ground-truth poses")
    e_p = np.hypot(est[:, 0] - gt[:, 0], est[:, 1] - gt[:, 1])
    e_th = np.degrees(np.abs(wrap(est[:, 2] - gt[:, 2])))
    return e_p, e_th


def recall(e_p: ArrayLike, e_theta: ArrayLike, r: float, delta: float) -> float:
    """Joint localization recall ``R_loc(r, δ)`` (``eq:joint_localization_recall``)."""
    ep, et = np.asarray(e_p, float), np.asarray(e_theta, float)
    if ep.size == 0:
        return float("nan")
    return float(np.mean((ep <= r) & (et <= delta)))


def auc(e_p: ArrayLike, e_theta: ArrayLike, r: float, delta: float) -> float:
    """``AUC(r, δ) = ∫₀¹ R_loc(λr, λδ) dλ`` (``eq:joint_recall_auc``) in closed form.

    A frame counts for ``λ ≥ m_t = max(e_p,t / r, e_θ,t / δ)``, so its contribution is ``max(0, 1 − m_t)``.
    """
    ep, et = np.asarray(e_p, float), np.asarray(e_theta, float)
    if ep.size == 0:
        return float("nan")
    m = np.maximum(ep / r, et / delta)
    return float(np.mean(np.clip(1.0 - m, 0.0, None)))


def summarize(e_p: ArrayLike, e_theta: ArrayLike, r: float, delta: float) -> dict[str, float]:
    """Mean / median / P90 of both errors and the AUC of one run."""
    ep, et = np.asarray(e_p, float), np.asarray(e_theta, float)
    if ep.size == 0:
        return {k: float("nan") for k in SUMMARY_KEYS} | {"n_frames": 0}
    return {
        "ep_mean": float(ep.mean()), "ep_median": float(np.median(ep)), "ep_p90": float(np.percentile(ep, 90)),
        "eth_mean": float(et.mean()), "eth_median": float(np.median(et)), "eth_p90": float(np.percentile(et, 90)),
        "auc": auc(ep, et, r, delta), "n_frames": int(ep.size),
    }


def aggregate(runs: Iterable[Mapping[str, Any]], keys: Iterable[str] = SUMMARY_KEYS,
              group: Iterable[str] = ("method",)) -> dict[tuple[Any, ...], dict[str, Any]]:
    """The paper's aggregation: run → mean over seeds per query → equal-weight mean over a dataset's queries.
    A run's metrics are already the equal-weight mean over its starts (``evaluation.starts``; one start is the
    paper's protocol), so the whole chain is run → start → seed → query.

    ``runs`` are mappings with ``dataset``, ``query``, ``seed``, the ``group`` fields and the metric
    ``keys``. Returns ``{(*group values, dataset): {key: value, "n_runs", "n_queries", "seeds"}}`` plus,
    under dataset ``"*"``, ``auc_avg``: the equal-weight mean over datasets of their AUCs (errors in metres
    are never averaged across datasets).
    """
    keys, group = tuple(keys), tuple(group)
    per_query: dict[tuple[Any, ...], dict[str, list[Mapping[str, Any]]]] = defaultdict(lambda: defaultdict(list))
    for run in runs:
        gkey = (*(run.get(g) for g in group), run["dataset"])
        per_query[gkey][run["query"]].append(run)
    out: dict[tuple[Any, ...], dict[str, Any]] = {}
    for gkey, queries in per_query.items():
        q_means = {q: {k: float(np.mean([r[k] for r in rs])) for k in keys} for q, rs in queries.items()}
        cell: dict[str, Any] = {k: float(np.mean([m[k] for m in q_means.values()])) for k in keys}
        cell["n_runs"] = sum(len(rs) for rs in queries.values())
        cell["n_queries"] = len(queries)
        cell["seeds"] = {q: sorted({r.get("seed") for r in rs}, key=str) for q, rs in queries.items()}
        out[gkey] = cell
    if "auc" in keys:
        by_group: dict[tuple[Any, ...], list[float]] = defaultdict(list)
        for gkey, cell in out.items():
            by_group[gkey[:-1]].append(cell["auc"])
        for g, aucs in by_group.items():
            out[(*g, "*")] = {"auc_avg": float(np.mean(aucs)), "n_datasets": len(aucs)}
    return out
