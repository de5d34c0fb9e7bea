"""The perceptual-aliasing case study (paper ``sec:experiments:pa``).

Episodes are selected **without running any localization method**, from ground truth and global VPR only:
a query frame is *aliased* when some map image lies within the dataset tolerance (r, δ) of the query's true
pose but none of the K globally retrieved references (cosine, the complete map) does. Consecutive aliased
frames (gaps of at most ``max_gap`` frames bridged) of at least ``min_length`` frames form an episode; its
window adds ``context`` frames on each side. Methods are then run on the whole query and compared over the
window: median and P90 position error and median yaw error (seeded methods: the mean of the per-seed
statistics), and the position error along the window.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from topobench.geometry import se2
from topobench.leaderboard.escape import mathtext
from topobench.localization.retrieval import retrieve, unit_rows

__all__ = ["Episode", "aliased_frames", "find_episodes", "window_stats", "summarise", "plot_window_errors",
           "plot_references"]


@dataclass(frozen=True)
class Episode:
    """Query frames ``start`` … ``end`` (inclusive) flagged as aliased, and the analysis window around it."""

    start: int
    end: int
    n_aliased: int
    window: tuple[int, int]

    @property
    def length(self) -> int:
        return self.end - self.start + 1


def _within(poses_a: np.ndarray, poses_b: np.ndarray, r: float, delta_deg: float) -> np.ndarray:
    """``len(a) × len(b)`` mask: position within ``r`` metres and yaw within ``delta_deg`` degrees."""
    d = np.hypot(poses_a[:, None, 0] - poses_b[None, :, 0], poses_a[:, None, 1] - poses_b[None, :, 1])
    dth = np.abs(se2.wrap(poses_a[:, None, 2] - poses_b[None, :, 2]))
    return (d <= r) & (dth <= np.radians(delta_deg))


def aliased_frames(map_poses: np.ndarray, map_desc: np.ndarray, query_poses: np.ndarray, query_desc: np.ndarray,
                   k: int, tolerance: tuple[float, float], min_distance: float = 0.0) -> dict[str, np.ndarray]:
    """Per query frame: ``nearby`` (a map image within tolerance exists), ``retrieved_ok`` (one of the top-``k``
    retrieved map images is within tolerance), ``aliased`` = nearby ∧ ¬retrieved_ok, ``retrieved`` (the
    top-``k`` indices, best first) and ``nearest_retrieved_m`` (the closest retrieved image's distance).
    ``min_distance`` > 0 is a stricter variant: every retrieved image must also lie at least that far from
    the true pose (retrieval pointing elsewhere, not merely imprecise)."""
    r, delta = tolerance
    unit = unit_rows(map_desc)
    retrieved = np.stack([retrieve(unit, q, k, normalized=True) for q in np.asarray(query_desc)])
    nearby = np.zeros(len(query_poses), bool)
    ok = np.zeros(len(query_poses), bool)
    for lo in range(0, len(query_poses), 256):   # blocks: the full mask can be large on real datasets
        w = _within(query_poses[lo:lo + 256], map_poses, r, delta)
        nearby[lo:lo + 256] = w.any(axis=1)
        ok[lo:lo + 256] = np.take_along_axis(w, retrieved[lo:lo + 256], axis=1).any(axis=1)
    d_ret = np.hypot(*(map_poses[retrieved, :2] - query_poses[:, None, :2]).transpose(2, 0, 1)).min(axis=1)
    aliased = nearby & ~ok & (d_ret >= min_distance)
    return {"nearby": nearby, "retrieved_ok": ok, "aliased": aliased, "retrieved": retrieved,
            "nearest_retrieved_m": d_ret}


def find_episodes(aliased: np.ndarray, min_length: int = 3, max_gap: int = 2, context: int = 20) -> list[Episode]:
    """Runs of aliased frames (gaps ≤ ``max_gap`` bridged) spanning ≥ ``min_length`` frames, longest first
    (ties: earliest first); each window is the episode ± ``context`` frames, clipped to the query."""
    idx = np.flatnonzero(np.asarray(aliased, bool))
    out: list[Episode] = []
    if len(idx) == 0:
        return out
    groups = np.split(idx, np.flatnonzero(np.diff(idx) > max_gap + 1) + 1)
    n = len(aliased)
    for g in groups:
        s, e = int(g[0]), int(g[-1])
        if e - s + 1 >= min_length:
            out.append(Episode(s, e, len(g), (max(0, s - context), min(n - 1, e + context))))
    return sorted(out, key=lambda ep: (-ep.length, ep.start))


def window_stats(frames, window: tuple[int, int]) -> dict[str, float]:
    """Median and P90 position error and median yaw error of one run's frames (``frames.csv``) whose
    ``index`` lies in the window (inclusive)."""
    lo, hi = window
    w = frames[(frames["index"] >= lo) & (frames["index"] <= hi)]
    ep, eth = w["e_p"].to_numpy(float), w["e_theta_deg"].to_numpy(float)
    return {"ep_median": float(np.median(ep)), "ep_p90": float(np.percentile(ep, 90)),
            "eth_median": float(np.median(eth)), "frames": int(len(w))}


def plot_window_errors(curves: dict[str, list[tuple[np.ndarray, np.ndarray]]], episode: Episode, path: Path,
                       title: str = "") -> Path:
    """Position error over the window: one line per method (seeded methods: thin per-seed lines and their
    mean), the aliased episode shaded."""
    from topobench.leaderboard.plots import new_figure, save_figure

    plt, fig = new_figure(7.5, 3.2)
    ax = fig.add_subplot(1, 1, 1)
    ax.axvspan(episode.start, episode.end, color="0.85", label="aliased episode (VPR)")
    styles = {"vpr-ff3d": dict(color="black", ls="--"), "ours": dict(color="tab:blue")}
    for k, (name, runs) in enumerate(curves.items()):
        st = styles.get(name, dict(color=f"C{k + 2}"))
        if len(runs) > 1:
            for x, y in runs:
                ax.plot(x, y, lw=0.6, alpha=0.35, color=st["color"])
            x = runs[0][0]
            y = np.mean([r[1] for r in runs if len(r[1]) == len(x)], axis=0)
            ax.plot(x, y, lw=1.8, label=f"{mathtext(name)} (mean of {len(runs)} seeds)", **st)
        else:
            ax.plot(*runs[0], lw=1.5, label=mathtext(name), **st)
    ax.set_xlabel("query frame")
    ax.set_ylabel("$e_p$ [m]")
    ax.set_xlim(*episode.window)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    if title:
        ax.set_title(title, fontsize=9)
    return save_figure(plt, fig, path)


def plot_references(query_image: np.ndarray, rows: dict[str, tuple[list[np.ndarray], list[str]]], path: Path,
                    title: str = "") -> Path:
    """The query image and, per method, the reference images it chose at one frame (captions: distance of
    each reference from the query's true pose)."""
    from topobench.leaderboard.plots import new_figure, save_figure

    ncols = 1 + max((len(v[0]) for v in rows.values()), default=0)
    plt, fig = new_figure(1.6 * ncols, 1.5 * len(rows) + 0.4)
    for r, (name, (imgs, caps)) in enumerate(rows.items()):
        for c in range(ncols):
            ax = fig.add_subplot(len(rows), ncols, r * ncols + c + 1)
            ax.axis("off")
            if c == 0:
                ax.imshow(query_image)
                ax.set_title(f"query — {mathtext(name)}", fontsize=7)
            elif c - 1 < len(imgs):
                ax.imshow(imgs[c - 1])
                ax.set_title(mathtext(caps[c - 1]), fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    return save_figure(plt, fig, path)


def summarise(results: list[Any], episode: Episode) -> list[dict[str, Any]]:
    """One row per method over the window: seeded methods average the per-seed statistics."""
    by: dict[str, list[dict[str, float]]] = {}
    for r in results:
        by.setdefault(r.run["method"], []).append(window_stats(r.frames, episode.window))
    rows = []
    for method, stats in sorted(by.items()):
        row = {"method": method, "runs": len(stats)}
        for key in ("ep_median", "ep_p90", "eth_median"):
            row[key] = float(np.mean([s[key] for s in stats]))
        row["frames"] = stats[0]["frames"]
        rows.append(row)
    return rows
