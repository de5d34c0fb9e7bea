"""The paper's sweeps as a library call: ``sweeps.run(name, ...) -> SweepResult`` (what ``bench ablation`` does).

A config sweep (:data:`SWEEPS`: the particle count of ``fig:particle_count_tradeoff``, the α and
τ_diversity sweeps of ``sec:experiments``, and ``references.d_min``) runs one grid per value; the
``descriptor`` and ``ff3d`` sweeps run every registered plugin of that kind that is ready here, against its
cost (descriptor dimension, or backend latency of one query + 9 references as in the paper's Table 3).
The grid goes through :func:`topobench.harness.running.api.run_grid` (scheduler and caches); the table (markdown) and
figures (PNG and SVG) are written under ``out``.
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

__all__ = ["SWEEPS", "SweepResult", "run", "names"]

SWEEPS: dict[str, tuple[str, list]] = {
    # paper sec:experiments (fig:particle_count_tradeoff, the α and τ_diversity sweeps)
    "particles": ("filter.n_particles", [50, 100, 200, 500, 1000, 2000]),
    "alpha": ("filter.alpha", [round(0.1 * i, 1) for i in range(11)]),
    "diversity": ("map.tau_diversity", [0.0, 0.025, 0.05, 0.075, 0.1, 0.125, 0.15, 0.2, 0.25]),
    # not a paper sweep: alg:reference_selection's lower distance bound (Table 1: 0.10). A classical multi-view
    # backend (opencv-sfm) needs overlapping references, which a large d_min removes
    "references": ("references.d_min", [0.0, 0.025, 0.05, 0.1, 0.15, 0.2]),
}


def names() -> list[str]:
    """Every sweep ``run`` knows: the config sweeps, then the plugin sweeps."""
    return [*SWEEPS, "descriptor", "ff3d"]


@dataclass
class SweepResult:
    """A finished sweep: the swept field, its notes (what was reduced or skipped), the grid's results and
    failures, the markdown written to :attr:`table_path` (:attr:`text`) and the figures."""

    name: str
    field: str
    notes: list[str]
    results: list[RunResult] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)
    text: str = ""
    table_path: Path | None = None
    figures: list[Path] = field(default_factory=list)

    @property
    def exit_code(self) -> int:
        """1 when a run failed or none finished, else 0."""
        return 1 if self.failed or not self.results else 0


def run(name: str, values: str | None = None, options: GridOptions | None = None, *,
        out: str | os.PathLike[str] | None = None, line: Callable[[str], None] | None = None,
        **kw: Any) -> SweepResult:
    """Run sweep ``name`` (see :func:`names`) with ``options`` (default: method ``ours``, seeds 0-2, every
    query; :class:`~topobench.harness.running.api.GridOptions` fields in ``kw`` replace them) into ``out`` (default
    ``results/ablation-<name>``). ``values`` is a comma list replacing the sweep's values or plugins
    (labelled reduced). ``line`` receives the notes before the grid starts and its failures after it
    (``bench ablation``: stderr)."""
    from topobench.harness.host.registry import get_registry
    from topobench.harness.running.api import GridOptions, run_grid

    opts = GridOptions(method="ours", seeds="0,1,2") if options is None else options
    opts = GridOptions.of(opts, **kw)
    if name not in names():
        raise UserError(f"unknown sweep {name!r}; sweeps: {', '.join(names())}")
    out = Path(out or f"results/ablation-{name}")
    emit = line or (lambda _t: None)
    notes = []
    if opts.text("seeds") != "0,1,2" or opts.text("query"):
        notes.append(f"reduced budget: seeds {opts.text('seeds')}, queries {opts.text('query') or 'all'} (the "
                     "paper: every query, seeds 0-2)")
    if name in SWEEPS:
        key, swept = SWEEPS[name]
        if values is not None:
            swept = [v.strip() for v in values.split(",") if v.strip()]
            if not swept:
                raise UserError(f"--values {values!r}: expected a comma list of values for {key}")
            notes.append(f"reduced sweep: {key} in {', '.join(map(str, swept))}")
        variants = [{key: str(v)} for v in swept]
        fld = f"config.core.{key}"
    else:  # descriptor / ff3d: every registered plugin that is ready here
        reg = get_registry()
        kind = name
        ready, skipped = [], []
        for e in reg.entries():
            if e.kind == kind:
                st = e.status_text()
                (ready if st == "ready" else skipped).append((e.name, st))
        if values is not None:
            from topobench.harness.host.validate import check_names
            from topobench.harness.running.grid import split_list

            wanted = split_list(values)
            if not wanted:
                raise UserError(f"--values {values!r}: expected a comma list of {kind} names")
            check_names("--values", wanted, reg.names(kind), f"a registered {kind}")
            ready = [(n, st) for n, st in ready if n in wanted]
        for n, st in skipped:
            notes.append(f"skipped {kind} {n}: {st}")
        if not ready:
            raise UserError(f"no {kind} plugin is ready here; " + "; ".join(notes))
        opts = GridOptions.of(opts, **{kind: ",".join(n for n, _ in ready)})
        variants, fld = [{}], kind
    for n in notes:
        emit(n)
    grid = run_grid(opts, variants=variants, with_table=False, out=str(out))
    for label, msg in grid.failed:
        emit(f"failed: {label}: {msg}")
    result = SweepResult(name, fld, notes, grid.results, grid.failed)
    if grid.results:
        _write(result, out, opts)
    return result


def _write(result: SweepResult, out: Path, opts: GridOptions) -> None:
    """The sweep's table (markdown, with the map-size ratio of the diversity sweep and the cost axis of the
    plugin sweeps) and its figures."""
    from topobench.leaderboard.plots import plot_sweep
    from topobench.leaderboard.table import leaderboard, render, results_frame

    name, fld = result.name, result.field
    df = results_frame(result.results)
    table = leaderboard(df, by=["method", fld], latency=True)
    text = render(table, "markdown", by=["method", fld])
    if name == "diversity" and "map_size_mib" in table:
        base = table[table[fld] == 0.0].set_index("method")["map_size_mib"] if (table[fld] == 0.0).any() else None
        if base is not None:
            rel = [r.map_size_mib / base.get(r.method, float("nan")) for r in table.itertuples()]
            text += "\n\nmap size relative to the unreduced map (τ = 0): " + ", ".join(
                f"{v}: {x:.2f}" for v, x in zip(table[fld], rel, strict=True))
    figs: list[Path] = []
    if name not in SWEEPS:   # descriptor: AUC against dimension; ff3d: AUC against backend latency (Table 3)
        extra, figs = _tradeoff(name, table, fld, out, opts.text("dataset"))
        text += extra
    header = f"# ablation {name} ({fld})\n\n" + "".join(f"> {n}\n" for n in result.notes) + "\n"
    result.table_path = out / f"ablation-{name}.md"
    result.table_path.write_text(header + text + "\n")
    if name in SWEEPS:
        rows = df.to_dict("records")
        for suffix in ("png", "svg"):
            figs.append(plot_sweep(rows, fld, out / f"ablation-{name}.{suffix}", metric="auc"))
            if name == "particles":
                figs.append(plot_sweep(rows, fld, out / f"ablation-{name}-latency.{suffix}", metric="filter_ms"))
    result.text = header + text
    result.figures = figs


def _tradeoff(kind: str, table, fld: str, out: Path, dataset: str) -> tuple[str, list[Path]]:
    """The cost axis of the descriptor / FF3D sweeps and their figure: descriptor dimensions, or each FF3D's
    backend latency for one query + 9 references (``bench perf ff3d``'s measurement, 3 calls)."""
    from topobench.harness.host.registry import get_registry
    from topobench.harness.studies.perf import ff3d_latency
    from topobench.leaderboard.plots import plot_tradeoff

    reg = get_registry()
    auc = table.groupby(fld)["auc"].mean().to_dict()
    cost: dict[str, float] = {}
    if kind == "descriptor":
        for n in auc:
            cost[n] = float(reg.create("descriptor", n).dim)
        xlabel, unit = "descriptor dimension", "dim"
    else:
        from topobench.testing import rendered_view_set

        images, _, K = rendered_view_set(10)
        for n in auc:
            cost[n] = ff3d_latency(reg.create("ff3d", n), images, K, repeat=3)["median_ms"]
        xlabel, unit = "FF3D backend latency, 1 query + 9 references [ms]", "latency [ms]"
    lines = [f"\n\n| {kind} | {unit} | AUC (mean over the sweep's runs) |", "|---|---:|---:|"]
    lines += [f"| {n} | {cost[n]:.0f} | {auc[n]:.3f} |" for n in sorted(auc)]
    points = {n: (cost[n], auc[n]) for n in auc}
    figs = [plot_tradeoff(points, out / f"ablation-{kind}.{sfx}", xlabel, logx=kind == "descriptor",
                          title=f"{kind} sweep on {dataset}") for sfx in ("png", "svg")]
    return "\n".join(lines), figs
