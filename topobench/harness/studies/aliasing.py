"""The perceptual-aliasing case study as a library call: ``study(...) -> AliasingStudy`` (``bench aliasing``).

Paper ``sec:experiments:pa``: episodes are selected from ground truth and global VPR only — frames with a
map image within tolerance of the true pose but none among the K globally retrieved
(:func:`topobench.leaderboard.aliasing.aliased_frames`) — without running any localization method; then ours
and vpr-ff3d run on the whole query (:func:`topobench.harness.running.api.run_grid`) and are compared over the
episode's window.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from topobench.harness.errors import UserError

if TYPE_CHECKING:
    from topobench.harness.running.api import GridOptions
    from topobench.harness.store.results import RunResult
    from topobench.leaderboard.aliasing import Episode

__all__ = ["AliasingStudy", "study"]


@dataclass
class AliasingStudy:
    """The study's outcome: the episodes found (longest first), the one analysed, the per-method summary
    over its window, the runs, the markdown written to :attr:`path` (:attr:`text`), the figures and the
    worst frame of vpr-ff3d inside the episode."""

    dataset: str
    query: str
    episodes: list[Episode]
    text: str
    path: Path
    episode: Episode | None = None
    rows: list[dict[str, Any]] = field(default_factory=list)
    results: list[RunResult] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)
    worst: int | None = None

    @property
    def exit_code(self) -> int:
        """1 when no episode was found or a run failed, else 0."""
        return 1 if not self.episodes or self.failed else 0


def study(dataset: str, query: str, *, k: int | None = None, min_length: int = 3, max_gap: int = 2,
          context: int = 20, min_distance: float = 0.0, episode: int = 0,
          out: str | os.PathLike[str] | None = None, options: GridOptions | None = None,
          line: Callable[[str], None] | None = None, **kw: Any) -> AliasingStudy:
    """Find the aliasing episodes of ``query`` and compare ours and vpr-ff3d over episode number ``episode``.

    ``k`` retrieved references (default: the config's ``references.k``); an episode has at least
    ``min_length`` frames, bridges ``max_gap`` non-aliased ones and is compared over ``context`` frames each
    side; ``min_distance`` > 0 also requires every retrieved image that far from the true pose. The runs
    take ``options`` (:class:`~topobench.harness.running.api.GridOptions` fields in ``kw`` replace them: descriptor,
    ff3d, seeds, sets, workers, …) and go to ``out/runs`` (``out`` default
    ``results/aliasing-<dataset>-<query>``). ``line`` receives the progress notes and the runs' failures."""
    import numpy as np
    from tabulate import tabulate

    from topobench.harness.host.config import parse_sets
    from topobench.harness.host.registry import get_registry
    from topobench.harness.running.api import GridOptions, run_grid
    from topobench.harness.running.runner import Resolved, RunSpec, bound_dataset, compute_descriptors, fit_descriptor
    from topobench.harness.store.cache import Cache
    from topobench.leaderboard import aliasing as A

    opts = GridOptions.of(options or GridOptions(), **kw)
    emit = line or (lambda _t: None)
    registry = get_registry()
    descriptor, ff3d = opts.text("descriptor"), opts.text("ff3d")
    sets = parse_sets(opts.set_items())
    if opts.data_root:
        sets.setdefault("dataset.data_root", opts.data_root)
    res = Resolved(RunSpec.probe("vpr-ff3d", descriptor, ff3d, dataset, sets, seed=None), registry)
    cache = Cache(Path(opts.cache_dir) if opts.cache_dir else None)
    ds = bound_dataset(res.entries["dataset"], res.overrides["dataset"], cache)
    queries = {q.name: q for q in ds.query_sequences()}
    if query not in queries:
        raise UserError(f"--query {query!r}: {dataset} has queries {', '.join(queries)}")
    seq = queries[query]
    k = int(k or res.core["references"]["k"])
    tol = tuple(ds.tolerances)
    desc = res.entries["descriptor"].create(**res.overrides["descriptor"])
    maps = ds.map_sequences()
    emit(f"aliasing: {dataset} query {query} ({len(seq)} frames) vs map {'+'.join(m.name for m in maps)}; "
         f"{descriptor} top-{k}; tolerance {tol[0]:g} m / {tol[1]:g}°")
    fit_descriptor(desc, maps, cache)
    map_desc = np.concatenate([compute_descriptors(desc, m, cache) for m in maps])
    q_desc = compute_descriptors(desc, seq, cache)
    map_poses = np.concatenate([m.poses for m in maps])
    flags = A.aliased_frames(map_poses, map_desc, seq.poses, q_desc, k, tol, min_distance)
    episodes = A.find_episodes(flags["aliased"], min_length, max_gap, context)
    out = Path(out or f"results/aliasing-{dataset}-{query}")
    out.mkdir(parents=True, exist_ok=True)
    n_alias = int(flags["aliased"].sum())
    lines = [f"# perceptual aliasing: {dataset}, query {query}", "",
             f"Selected from ground truth and global VPR only ({descriptor}, top-{k} over the complete map, "
             f"tolerance {tol[0]:g} m / {tol[1]:g}°): {n_alias} of {len(seq)} frames have a map image within "
             f"tolerance but none among the retrieved"
             + (f" (and every retrieved image ≥ {min_distance:g} m away)" if min_distance > 0 else "")
             + f"; {len(episodes)} episode(s) of ≥ {min_length} frames (gaps ≤ {max_gap} bridged).", ""]
    if episodes:
        lines += [tabulate([(e.start, e.end, e.length, e.n_aliased, f"{e.window[0]}–{e.window[1]}")
                            for e in episodes], headers=["start", "end", "span", "aliased frames", "window"],
                           tablefmt="github"), ""]
    path = out / "aliasing.md"
    if not episodes:
        path.write_text("\n".join(lines) + "\n")
        return AliasingStudy(dataset, query, episodes, "\n".join(lines), path)
    if not 0 <= episode < len(episodes):
        raise UserError(f"--episode {episode}: {len(episodes)} episode(s) found, numbered 0–{len(episodes) - 1}")
    ep = episodes[episode]
    grid = run_grid(opts, with_table=False, method="ours,vpr-ff3d", dataset=dataset, query=query,
                    out=str(out / "runs"), show_config=False, no_cache=False, overwrite=False, rerun=False,
                    retries=1, executor="local")
    for label, msg in grid.failed:
        emit(f"failed: {label}: {msg}")
    results = [r for r in grid.results if r.run["query"] == query and r.run["dataset"] == dataset]
    if not any(r.run["method"] == "ours" for r in results) or not any(r.run["method"] == "vpr-ff3d" for r in results):
        raise UserError("aliasing: the ours and vpr-ff3d runs did not both finish; see the messages above")
    rows = A.summarise(results, ep)
    lines += [f"## episode {ep.start}–{ep.end}, window {ep.window[0]}–{ep.window[1]}", "",
              tabulate([(r["method"], r["runs"], r["frames"], f"{r['ep_median']:.3f}", f"{r['ep_p90']:.3f}",
                         f"{r['eth_median']:.2f}") for r in rows],
                       headers=["method", "runs", "frames", "e_p median [m]", "e_p P90 [m]", "e_θ median [°]"],
                       tablefmt="github"),
              "", "ours: the mean of the per-seed statistics.", ""]
    figs, worst = _figures(A, results, ep, seq, maps, map_poses, out, f"{dataset} {query}")
    lines += [f"worst frame (largest vpr-ff3d error in the episode): {worst}", "",
              "figures: " + ", ".join(str(p) for p in figs)]
    path.write_text("\n".join(lines) + "\n")
    return AliasingStudy(dataset, query, episodes, "\n".join(lines), path, ep, rows, results, grid.failed, figs,
                         worst)


def _figures(A, results: list, ep, seq, maps, map_poses, out: Path, name: str) -> tuple[list[Path], int]:
    """The error curves over the episode window, and the references each method chose at the frame where
    vpr-ff3d's error is largest inside the episode."""
    import numpy as np

    curves: dict[str, list] = {}
    for r in sorted(results, key=lambda r: (r.run["method"], r.run["seed"] or 0)):
        f = r.frames
        w = f[(f["index"] >= ep.window[0]) & (f["index"] <= ep.window[1])]
        curves.setdefault(r.run["method"], []).append((w["index"].to_numpy(), w["e_p"].to_numpy(float)))
    figs = [A.plot_window_errors(curves, ep, out / f"aliasing-errors.{sfx}",
                                 title=f"{name}: position error over the episode window") for sfx in ("png", "svg")]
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
        caps = [f"{np.hypot(*(map_poses[j, :2] - seq.poses[worst, :2])):.1f} m" for j in refs]
        e = float(row["e_p"].iloc[0]) if not row.empty else float("nan")
        panel[f"{label} (e_p {e:.2f} m)"] = ([frames_all[j].load_image() for j in refs], caps)
    figs.append(A.plot_references(seq.frames[worst].load_image(), panel, out / "aliasing-references.png",
                                  title=f"frame {worst}: references (distance from the query's true pose)"))
    return figs, worst
