"""Plots of stored results (matplotlib, headless): PNG or SVG by the output's suffix.

Each function writes one figure and returns its path; ``bench plot …`` calls them. Figures follow the
paper: trajectories coloured by error, position error over frames for several methods on one query (the
perceptual-aliasing figure), recall curves ``R_loc(λr, λδ)`` with their AUC (``sec:experiments:metrics``),
the topometric map (the map figure) and AUC against a swept parameter (``fig:particle_count_tradeoff``).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from topobench.harness.errors import UserError
from topobench.harness.store.results import RunResult
from topobench.leaderboard.escape import mathtext as _t

__all__ = ["new_figure", "save_figure", "plot_trajectory", "plot_errors_over_frames", "plot_recall", "plot_topomap",
           "plot_sweep", "plot_tradeoff", "recall_curve", "run_label"]

_SUFFIXES = (".png", ".svg")


def new_figure(width: float = 6.4, height: float = 4.8):
    """``(pyplot, figure)`` on the headless Agg backend, ``width × height`` inches at 100 dpi."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt, plt.figure(figsize=(width, height), dpi=100)


def save_figure(plt, fig, path: Path) -> Path:
    """Write ``fig`` to ``path`` (``.png`` or ``.svg``, folders created), close it, return the path."""
    path = Path(path)
    if path.suffix.lower() not in _SUFFIXES:
        raise UserError(f"{path}: plots are written as .png or .svg")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def run_label(r: RunResult, fields: Sequence[str] = ("method",)) -> str:
    """The run's ``fields`` joined by `` / ``, as figure text (:func:`~topobench.leaderboard.escape.mathtext`)."""
    return _t(" / ".join(str(r.run.get(f) if r.run.get(f) is not None else "-") for f in fields))


def _evaluated(r: RunResult):
    f = r.frames
    return f[f["evaluated"].astype(bool)] if "evaluated" in f else f


def plot_trajectory(result: RunResult, path: Path, clip: float | None = None) -> Path:
    """Estimate vs ground truth of one run, estimates coloured by position error (clipped at ``clip``,
    default 4 × the dataset's position tolerance)."""
    f = _evaluated(result)
    missing = [c for c in ("x", "y", "gt_x", "gt_y") if c not in f]
    if missing:
        from topobench.harness.errors import UserError

        raise UserError(f"{result.path}/frames.csv: malformed frames table, missing column(s) {', '.join(missing)}")
    r_tol = float(result.metrics.get("tolerance_r", 0.5))
    clip = clip or 4 * r_tol
    plt, fig = new_figure()
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(f["gt_x"], f["gt_y"], "-", color="0.6", lw=2, label="ground truth")
    sc = ax.scatter(f["x"], f["y"], c=np.minimum(f["e_p"], clip), cmap="viridis", vmin=0, vmax=clip, s=10,
                    label="estimate", zorder=3)
    fig.colorbar(sc, ax=ax, label=f"position error [m] (clipped at {clip:g})")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    m = result.metrics
    ax.set_title(f"{run_label(result, ('method', 'descriptor', 'ff3d'))} — {_t(result.run['query'])}, "
                 f"seed {result.run.get('seed')}\nAUC {m['auc']:.3f}, e_p median {m['ep_median']:.2f} m", fontsize=9)
    ax.legend(loc="best", fontsize=8)
    return save_figure(plt, fig, path)


def plot_errors_over_frames(results: Sequence[RunResult], path: Path, fields: Sequence[str] = ("method",),
                            log: bool = True) -> Path:
    """Position error over query frames for several runs on one query (the paper's aliasing figure)."""
    if not results:
        raise UserError("no runs to plot")
    queries = {(r.run["dataset"], r.run["query"]) for r in results}
    if len(queries) > 1:
        raise UserError(f"error-over-frames compares runs on one query; got {sorted(queries)} "
                        "(filter with --where query=NAME)")
    plt, fig = new_figure(8, 4)
    ax = fig.add_subplot(1, 1, 1)
    for r in results:
        f = _evaluated(r)
        ax.plot(f["index"], np.maximum(f["e_p"], 1e-3) if log else f["e_p"], lw=1.2,
                label=f"{run_label(r, fields)} (AUC {r.metrics['auc']:.3f})")
    r_tol = float(results[0].metrics.get("tolerance_r", 0.5))
    ax.axhline(r_tol, color="k", ls="--", lw=0.8, label=f"tolerance r = {r_tol:g} m")
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("query frame index")
    ax.set_ylabel("position error [m]")
    ds, q = next(iter(queries))
    ax.set_title(_t(f"{ds}: {q}"), fontsize=10)
    ax.legend(fontsize=8)
    return save_figure(plt, fig, path)


def recall_curve(e_p: np.ndarray, e_theta: np.ndarray, r: float, delta: float, lambdas: np.ndarray) -> np.ndarray:
    """``R_loc(λr, λδ)``: the fraction of frames with ``e_p ≤ λr`` and ``e_θ ≤ λδ`` for each λ. Its integral
    over λ ∈ [0, 1] is the AUC (``metrics.auc``, closed form)."""
    m = np.maximum(np.asarray(e_p) / r, np.asarray(e_theta) / delta)
    return (m[None, :] <= lambdas[:, None]).mean(1)


def plot_recall(results: Iterable[RunResult], path: Path, fields: Sequence[str] = ("method",),
                n: int = 201) -> Path:
    """Recall curves per group (``fields``), aggregated like the leaderboard (runs → mean over seeds per
    query → mean over queries); one panel per dataset. The legend's AUC is the curve's area."""
    groups: dict[str, dict[tuple, dict[str, list[RunResult]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list)))
    for r in results:
        groups[r.run["dataset"]][tuple(r.run.get(f) for f in fields)][r.run["query"]].append(r)
    if not groups:
        raise UserError("no runs to plot")
    lam = np.linspace(0, 1, n)
    plt, fig = new_figure(5.5 * len(groups), 4.5)
    for k, (ds, by_group) in enumerate(sorted(groups.items()), 1):
        ax = fig.add_subplot(1, len(groups), k)
        for gkey, queries in sorted(by_group.items(), key=lambda kv: str(kv[0])):
            q_curves = []
            for runs in queries.values():
                curves = []
                for r in runs:
                    f = _evaluated(r)
                    curves.append(recall_curve(f["e_p"].to_numpy(), f["e_theta_deg"].to_numpy(),
                                               float(r.metrics["tolerance_r"]), float(r.metrics["tolerance_delta"]),
                                               lam))
                q_curves.append(np.mean(curves, 0))
            curve = np.mean(q_curves, 0)
            area = float(np.trapezoid(curve, lam))
            label = _t(" / ".join("-" if v is None else str(v) for v in gkey))
            ax.plot(lam, curve, lw=1.5, label=f"{label} (AUC {area:.3f})")
        any_run = next(iter(next(iter(by_group.values())).values()))[0]
        r_tol, d_tol = any_run.metrics["tolerance_r"], any_run.metrics["tolerance_delta"]
        ax.set_xlabel(f"λ  (thresholds λ·{r_tol:g} m, λ·{d_tol:g}°)")
        ax.set_ylabel("R_loc")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_title(_t(ds), fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    return save_figure(plt, fig, path)


def plot_topomap(map_dir: Path, path: Path, map_poses: np.ndarray | None = None, n_sigma: float = 2.0) -> Path:
    """The topometric map of ``ours`` (the paper's map figure): each place's planar covariance as an
    ``n_sigma`` ellipse (world frame, from the tangent covariance at its mean), its mean heading as an
    arrow, its representatives as dots; ``map_poses`` (optional) in grey underneath."""
    from matplotlib.patches import Ellipse

    from topobench.localization.topomap import TopoMap

    m = TopoMap.load(Path(map_dir))
    pl = m.places
    plt, fig = new_figure(7, 6)
    ax = fig.add_subplot(1, 1, 1)
    if map_poses is not None:
        ax.plot(map_poses[:, 0], map_poses[:, 1], ".", color="0.8", ms=1, label="map frames")
    cmap = plt.get_cmap("tab20")
    span = np.ptp(pl.mu_p[:, :2], axis=0).max() if pl.n_places > 1 else 1.0
    for j in range(pl.n_places):
        c, s = np.cos(pl.mu_p[j, 2]), np.sin(pl.mu_p[j, 2])
        R = np.array([[c, -s], [s, c]])
        cov = R @ pl.cov_p[j, :2, :2] @ R.T
        w, v = np.linalg.eigh(cov)
        ang = np.degrees(np.arctan2(v[1, 1], v[0, 1]))
        colour = cmap(j % 20)
        ax.add_patch(Ellipse(pl.mu_p[j, :2], 2 * n_sigma * np.sqrt(w[1]), 2 * n_sigma * np.sqrt(w[0]), angle=ang,
                             fill=False, color=colour, lw=1.5))
        ax.arrow(pl.mu_p[j, 0], pl.mu_p[j, 1], 0.05 * span * c, 0.05 * span * s, width=0.004 * span,
                 color=colour, length_includes_head=True)
        reps = m.rep_pose[m.rep_place == j]
        ax.plot(reps[:, 0], reps[:, 1], "o", color=colour, ms=3)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{pl.n_places} places, {len(m.rep_place)} representatives "
                 f"(ellipses {n_sigma:g}σ, arrows: mean heading)", fontsize=9)
    return save_figure(plt, fig, path)


def plot_sweep(rows: Sequence[Mapping[str, Any]], param: str, path: Path, metric: str = "auc",
               group: str = "method") -> Path:
    """``metric`` (aggregated as DESIGN §3.4, per dataset) against a swept config value, one line per
    ``group`` value and one panel per dataset (like ``fig:particle_count_tradeoff``). ``rows`` are
    flat result rows (``results_frame``)."""
    from topobench.metrics import aggregate

    rows = [r for r in rows if param in r and r.get(param) is not None]
    if not rows:
        raise UserError(f"no run has the field {param!r} (config keys read config.<section>.<key>)")
    values = sorted({r[param] for r in rows}, key=lambda v: (isinstance(v, str), v))
    if len(values) < 2:
        raise UserError(f"{param} takes one value ({values[0]!r}) in these results: nothing is swept")
    agg = aggregate(rows, keys=[metric], group=(group, param))
    datasets = sorted({k[-1] for k in agg if k[-1] != "*"})
    plt, fig = new_figure(5.5 * len(datasets), 4.2)
    numeric = all(isinstance(v, int | float) for v in values)
    for k, ds in enumerate(datasets, 1):
        ax = fig.add_subplot(1, len(datasets), k)
        for g in sorted({key[0] for key in agg if key[-1] == ds}, key=str):
            pts = sorted(((key[1], cell[metric]) for key, cell in agg.items() if key[0] == g and key[-1] == ds),
                         key=lambda p: values.index(p[0]))
            xs = [p[0] if numeric else values.index(p[0]) for p in pts]
            ax.plot(xs, [p[1] for p in pts], "o-", label=_t(g))
        if numeric and min(values) > 0 and max(values) / min(values) >= 10:
            ax.set_xscale("log")
        if not numeric:
            ax.set_xticks(range(len(values)), [_t(v) for v in values])
        ax.set_xlabel(_t(param))
        ax.set_ylabel(_t(metric))
        ax.set_title(_t(ds), fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return save_figure(plt, fig, path)


def plot_tradeoff(points: Mapping[str, tuple[float, float]], path: Path, xlabel: str, ylabel: str = "AUC",
                  logx: bool = False, title: str = "") -> Path:
    """One labelled point per plugin: a cost (descriptor dimension, FF3D latency) against a metric — the
    layout of the paper's descriptor figure and of ``tab:geometry_ablation``."""
    if not points:
        raise UserError("nothing to plot: no plugin has both values")
    plt, fig = new_figure(6.0, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    for name, (x, y) in sorted(points.items()):
        ax.plot([x], [y], "o", color="tab:blue")
        ax.annotate(_t(name), (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title, fontsize=10)
    return save_figure(plt, fig, path)
