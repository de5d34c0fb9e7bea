"""Planning a grid before anything runs: which runs are already finished (resume), which of those other code
produced, the shared stages the remaining runs need, and the order in which to start them."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from topobench.harness.running.runner import RunSpec

__all__ = ["finished_runs", "changed_line", "stale_runs", "shared_stage_specs", "costliest_first"]


def finished_runs(specs: Sequence[RunSpec], out_dir: Path, rerun: bool, line: Callable[[str], None] = print,
                  store: Any = None, objects: dict[Any, Any] | None = None) -> tuple[list[Any], list[int]]:
    """Resume: the stored results of the runs already finished in ``out_dir`` (same config hash, computed
    from the same inputs) and the indices of the runs still to do; with ``rerun`` nothing counts as finished.

    A stored run whose recorded inputs differ from the current ones (:func:`~topobench.harness.running.runner.
    inputs_changed`: the dataset's content, the descriptor's or FF3D model's weights) is still to do: it is
    recomputed (its directory replaced atomically) and one line says how many and why. ``store``: the cache
    the datasets are bound to (their generated files and the stamps of input hashes; default: the default
    cache); ``objects``: plugins already created (:func:`~topobench.harness.running.runner.plugin_objects`), reused."""
    from topobench.harness.host.registry import get_registry
    from topobench.harness.running.runner import _plan, inputs_changed
    from topobench.harness.store.cache import Cache
    from topobench.harness.store.results import find_existing, read_result

    registry = get_registry()
    store = store if store is not None else Cache()
    objects = objects if objects is not None else {}
    done, todo = [], []
    changed: dict[str, list[str]] = {}
    for i, s in enumerate(specs):
        res, _, _, run = _plan(s, registry)
        existing = None if rerun else find_existing(out_dir, run)
        if existing is not None:
            stored = read_result(existing)
            why = inputs_changed(stored, s, res, store, None, objects)
            if why:
                for w in why:
                    changed.setdefault(w, []).append(stored.run_id)
                todo.append(i)
                continue
            done.append(stored)
        else:
            todo.append(i)
    if done:
        line(f"  {len(done)} run(s) already finished in {out_dir} (resume; --rerun forces)")
        stale = stale_runs(done)
        if stale:
            line(f"  warning: {len(stale)} of them were produced by other topobench code than this "
                 f"({', '.join(sorted(stale)[:3])}{', …' if len(stale) > 3 else ''}): the run id hashes the "
                 "configuration, not the code, so their results may differ from what this code computes "
                 "(--rerun recomputes them)")
    if changed:
        line(changed_line(changed))
    return done, todo


def changed_line(changed: dict[str, list[str]]) -> str:
    """The one line that reports the finished runs recomputed because their inputs changed: ``changed`` maps
    each change (a phrase of :func:`~topobench.harness.running.inputs.input_changes`) to the run ids it concerns."""
    n = len({r for ids in changed.values() for r in ids})
    whys = list(changed)
    return (f"  {n} run(s) recomputed: their inputs changed since they ran ({'; '.join(whys[:3])}"
            f"{f'; {len(whys) - 3} more' if len(whys) > 3 else ''})")


def stale_runs(results: Sequence[Any]) -> dict[str, str]:
    """Run ids of stored results whose provenance records another topobench source than the running one
    (:func:`~topobench.harness.store.integrity.code_sha256`; results from before it was recorded count as other
    code), with the git commit they came from."""
    from topobench.harness.store.integrity import code_sha256

    here = code_sha256()
    out = {}
    for r in results:
        prov = getattr(r, "provenance", None) or {}
        if prov.get("code_sha256") != here:
            out[r.run_id] = str(prov.get("git_sha") or "unknown commit")[:12]
    return out


def shared_stage_specs(specs: Sequence[RunSpec], datasets: dict[str, Any] | None = None
                       ) -> tuple[list[RunSpec], list[tuple[RunSpec, str]], list[RunSpec]]:
    """The shared stages of a grid: one spec per descriptor state to fit (descriptor, dataset, config), one
    (spec, sequence) per descriptor table to compute, one spec per deployable map (method, descriptor, FF3D,
    dataset, config). ``datasets`` maps dataset names to created datasets (for their sequence names)."""
    groups: dict[tuple, RunSpec] = {}
    maps: dict[tuple, RunSpec] = {}
    queried: dict[tuple, set[str]] = {}
    for s in specs:
        conf = tuple(sorted(s.sets.items()))
        groups.setdefault((s.descriptor, s.dataset, conf), s)
        queried.setdefault((s.descriptor, s.dataset, conf), set()).add(s.query)
        maps.setdefault((s.method, s.descriptor, s.ff3d, s.dataset, conf), s)
    seqs = []
    for g, s in groups.items():
        ds = (datasets or {}).get(s.dataset)
        # the map sequences and the queries the grid runs (``--query night`` computes no sunny descriptors)
        names = ([q.name for q in ds.map_sequences()] + [q.name for q in ds.query_sequences() if q.name in queried[g]]
                 if ds is not None else [])
        seqs += [(s, name) for name in names]
    return list(groups.values()), seqs, list(maps.values())


def costliest_first(specs: Sequence[RunSpec], todo: Sequence[int]) -> list[int]:
    """``todo`` ordered by the methods' ``cost_hint``, costliest first (stable: ties keep the grid's order);
    a method that cannot be loaded keeps hint 1 (its run reports the error)."""
    from topobench.harness.host.registry import get_registry

    reg, hint = get_registry(), {}
    for i in todo:
        name = specs[i].method
        if name not in hint:
            try:
                hint[name] = float(getattr(reg.get("method", name).load(), "cost_hint", 1.0))
            except Exception:  # noqa: BLE001 - scheduling must not fail on a broken plugin
                hint[name] = 1.0
    return sorted(todo, key=lambda i: -hint[specs[i].method])
