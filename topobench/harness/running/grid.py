"""Expansion of comma lists and seeds into a deduplicated, model-ordered list of runs."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

from topobench.harness.host.registry import Registry
from topobench.harness.running.runner import RunSpec

__all__ = ["expand_grid", "split_list"]


def split_list(text: str | None) -> list[str]:
    return [t.strip() for t in (text or "").split(",") if t.strip()]


def expand_grid(registry: Registry, *, methods: Sequence[str], descriptors: Sequence[str],
                ff3ds: Sequence[str], datasets: Sequence[str], queries: Sequence[str] | None,
                seeds: Sequence[int], sets: dict[str, str], dataset_factory=None) -> list[RunSpec]:
    """Every (method, descriptor, FF3D, dataset, query, seed) run, without duplicates.

    A deterministic method runs once (seed None); a method without an FF3D model ignores the FF3D choice
    (ff3d None). Runs are ordered by descriptor, then FF3D, so a worker keeps a loaded model.
    """
    for name in methods:
        registry.get("method", name)
    for name in descriptors:
        registry.get("descriptor", name)
    for name in ff3ds:
        registry.get("ff3d", name)
    for name in datasets:
        registry.get("dataset", name)
    specs: dict[tuple, RunSpec] = {}
    for m, d, f, ds in itertools.product(methods, descriptors, ff3ds, datasets):
        cls = registry.get("method", m).load()
        uses_ff3d = getattr(cls, "uses_ff3d", True)
        stochastic = getattr(cls, "stochastic", True)
        qnames = list(queries) if queries else dataset_factory(ds)
        for q in qnames:
            for s in seeds if stochastic else [None]:
                spec = RunSpec(m, d, f if uses_ff3d else None, ds, q, s, dict(sets))
                specs.setdefault((spec.method, spec.descriptor, spec.ff3d, ds, q, s), spec)
    return sorted(specs.values(), key=lambda r: (r.descriptor, r.ff3d or "", r.dataset, r.method, r.query,
                                                  -1 if r.seed is None else r.seed))
