"""The evaluation loop of one run: a method localises the query from one or more start frames and every start's
frames are scored (``evaluation.starts``; the paper's protocol is one start, at frame 0).

With K starts, start k begins at query frame ``⌊k n / K⌋`` of the n frames the method sees (after the dataset's
stride): a fresh filter that globally localises from that frame on, exactly as at frame 0. The start frame
initialises and is not scored, nor is any frame before it (``sec:experiments:datasets``). A method without state
across frames (class attribute ``stateless = True``, e.g. ``vpr-ff3d``) gives the same estimate of a frame from
every start, so it localises the query once and each start scores its own frames of that one pass.

The run's metrics are the equal-weight mean over its starts of each start's summary (the first level of the
aggregation run → start → seed → query; ``n_frames`` is the sum); with K > 1 the result also keeps each start's
summary as ``start<k>.<metric>`` and its first frame as ``start<k>.frame``. ``frames.csv`` has a ``start``
column: one row per start and frame it scores or initialises.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import numpy as np
import pandas as pd

from topobench.harness.errors import UserError
from topobench.harness.running import boundary
from topobench.harness.specs import MethodContext, QueryFrame, Sequence
from topobench.metrics import SUMMARY_KEYS, pose_errors, summarize

__all__ = ["start_frames", "evaluate", "flat_diag"]


def flat_diag(diag: Mapping[str, Any]) -> dict[str, Any]:
    """A method's per-frame diagnostics as frames-table cells: a flat list of ints or of floats joined by
    ``;``, other sequences flattened and joined likewise, scalars kept, anything else its ``str``."""
    row: dict[str, Any] = {}
    for k, v in diag.items():
        if type(v) is list and (all(type(x) is int for x in v) or all(type(x) is float for x in v)):
            row[k] = ";".join(map(str, v))   # what the general case gives for a flat list of ints or of floats
        elif isinstance(v, (list, tuple, np.ndarray)):
            row[k] = ";".join(str(x) for x in np.asarray(v).ravel().tolist())
        elif isinstance(v, (bool, int, float, str, np.generic)) or v is None:
            row[k] = v
        else:
            row[k] = str(v)
    return row


def start_frames(n: int, starts: int) -> list[int]:
    """The first frame (0-based position among the ``n`` frames a method sees) of each of ``starts`` evenly
    spread starts: ``⌊k n / K⌋`` for k = 0 … K − 1. Every start needs its initialising frame and one scored
    frame (the last start has the fewest frames); more starts than that allows is a :class:`UserError`."""
    def fits(k: int) -> bool:
        return n - (k - 1) * n // k >= 2

    if starts < 1:
        raise UserError(f"--set evaluation.starts={starts}: expected an integer >= 1")
    if not fits(starts):
        most = max([k for k in range(1, starts) if fits(k)], default=1)
        raise UserError(f"--set evaluation.starts={starts}: the query has {n} frames, enough for at most {most} "
                        "start(s) (each needs an initialising and a scored frame)")
    return [k * n // starts for k in range(starts)]


def _rows(method: Any, deployable: Any, stream: Iterator[QueryFrame], context: MethodContext, timer: Any,
          truth: dict[int, Any], progress: Callable[[int], None], name: str, indices: list[int]
          ) -> list[dict[str, Any]]:
    """One pass of ``method`` (registry ``name``) over ``stream`` (query frames ``indices``): a frames-table row
    per estimate (pose, ground truth, the frame's stage latencies, the method's flattened diagnostics), each
    checked at the plugin boundary (:func:`~topobench.harness.running.boundary.checked_estimates`)."""
    rows: list[dict[str, Any]] = []
    timer.new_frame()
    for est in boundary.checked_estimates(method.localize(deployable, stream, context), name, indices):
        lat = timer.new_frame()
        ts, gt = truth[est.index]
        row = {"index": est.index, "timestamp": ts, "x": est.pose[0], "y": est.pose[1], "yaw": est.pose[2],
               "gt_x": gt[0], "gt_y": gt[1], "gt_yaw": gt[2]}
        row.update({f"latency_{s}_ms": 1e3 * v for s, v in lat.items()})
        row.update(flat_diag(est.diagnostics))
        rows.append(row)
        progress(len(rows))
    return rows


def evaluate(method: Any, deployable: Any, query: Sequence, stream_of: Callable[[Sequence, int], Iterator[QueryFrame]],
             context: MethodContext, timer: Any, *, starts: int, stride: int, tolerances: tuple[float, float],
             seed: int | None, progress: Callable[[int, int], None] | None = None, name: str = ""
             ) -> tuple[pd.DataFrame, dict[str, Any], int]:
    """Localise ``query`` from ``starts`` evenly spread start frames and score each start's frames.

    ``stream_of(sub_query, first)`` is the method's query stream of ``sub_query`` (the query from raw frame
    ``first`` on). Start 0 uses ``context`` (its generator: with one start the run is the paper's protocol,
    number for number); start k > 0 a copy with the generator ``default_rng([seed, k])``. Returns the frames
    table (with ``start``, ``e_p``, ``e_theta_deg``, ``evaluated``), the metrics and the number of frames the
    method localised (the latency denominator)."""
    n = (len(query) + stride - 1) // stride
    firsts = start_frames(n, starts)
    truth = {f.index: (f.timestamp, f.pose) for f in query.frames}
    total = n if getattr(method, "stateless", False) else sum(n - f for f in firsts)
    done = [0]

    def tick(k: int) -> None:
        if progress is not None:
            progress(done[0] + k, total)

    def pass_from(k: int, first: int) -> list[dict[str, Any]]:
        sub = query if first == 0 else dataclasses.replace(query, frames=query.frames[first * stride:])
        ctx = context if k == 0 else dataclasses.replace(
            context, rng=np.random.default_rng([seed if seed is not None else 0, k]))
        rows = _rows(method, deployable, stream_of(sub, first * stride), ctx, timer, truth, tick,
                     name or getattr(method, "name", type(method).__name__),
                     [f.index for f in sub.frames[::stride]])
        done[0] += len(rows)
        return rows

    if getattr(method, "stateless", False):
        once = pass_from(0, 0)
        per_start = [once[f:] for f in firsts]
    else:
        per_start = [pass_from(k, f) for k, f in enumerate(firsts)]
    localised = done[0]
    tables = []
    for k, rows in enumerate(per_start):
        if not rows:
            raise UserError(f"method {getattr(method, 'name', method)!r} produced no estimates for start {k} of "
                            f"{query.name!r}")
        t = pd.DataFrame(rows)
        t["start"] = k
        tables.append(t)
    frames = pd.concat(tables, ignore_index=True) if len(tables) > 1 else tables[0]
    e_p, e_th = pose_errors(frames[["x", "y", "yaw"]].to_numpy(), frames[["gt_x", "gt_y", "gt_yaw"]].to_numpy())
    frames["e_p"], frames["e_theta_deg"] = e_p, e_th
    # each start's first frame initialises the filter (sec:experiments:datasets) and is not scored
    start = frames["start"].to_numpy()
    frames["evaluated"] = np.r_[False, start[1:] == start[:-1]]
    r, delta = tolerances
    summaries = []
    for k in range(len(per_start)):
        sel = ((frames["start"] == k) & frames["evaluated"]).to_numpy()
        summaries.append(summarize(e_p[sel], e_th[sel], r, delta))
    metrics: dict[str, Any] = {key: float(np.mean([s[key] for s in summaries])) for key in SUMMARY_KEYS}
    metrics["n_frames"] = int(sum(s["n_frames"] for s in summaries))
    if len(summaries) == 1:
        metrics = summaries[0]
    else:
        metrics["starts"] = len(summaries)
        for k, s in enumerate(summaries):
            metrics[f"start{k}.frame"] = int(per_start[k][0]["index"])
            metrics.update({f"start{k}.{key}": v for key, v in s.items()})
    return frames, metrics, localised
