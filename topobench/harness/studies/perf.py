"""Latency measurements: an FF3D backend's call (paper Table 3), the filter step against N_p
(``fig:particle_count_tradeoff``, replayed on the recorded map), the online time per frame split by stage, and the
machine they ran on. The regression gate that compares two revisions is :mod:`topobench.harness.studies.gate`.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["ff3d_latency", "PAPER_FILTER_MS", "machine_description", "filter_latency", "plot_filter_latency",
           "frame_profile", "FRAME_SPLIT"]


def ff3d_latency(model, images: Sequence[Any], intrinsics: Any = None, *, repeat: int = 5, warmup: int = 1
                 ) -> dict[str, Any]:
    """Backend latency of one FF3D call on ``images`` (one query + references; paper Table 3): images are
    decoded beforehand (excluded), CUDA is synchronised around each call, ``warmup`` calls are discarded. A
    model that memoises per-image work (``clear_cache()``, e.g. opencv-sfm's features) is reset before every
    call, so each one pays its full cost. Failed calls (``FF3DFailure``) are timed and counted."""
    import statistics

    from topobench.harness.specs import FF3DFailure

    try:
        import torch

        cuda = torch.cuda.is_available()
    except ImportError:  # pragma: no cover - torch is a dependency
        torch, cuda = None, False

    def sync() -> None:
        if cuda:
            torch.cuda.synchronize()

    times, failures = [], 0
    for i in range(warmup + repeat):
        if hasattr(model, "clear_cache"):
            model.clear_cache()
        sync()
        t0 = time.perf_counter()
        try:
            model.infer(list(images), intrinsics)
        except FF3DFailure:
            failures += i >= warmup
        sync()
        if i >= warmup:
            times.append(1e3 * (time.perf_counter() - t0))
    device = getattr(model, "device", "cuda" if cuda else "cpu")
    return {"model": getattr(model, "name", type(model).__name__), "views": len(images), "repeat": repeat,
            "median_ms": statistics.median(times), "mean_ms": statistics.fmean(times), "min_ms": min(times),
            "max_ms": max(times), "failures": failures, "device": device,
            "gpu": torch.cuda.get_device_name(0) if cuda else None,
            "dtype": getattr(model, "dtype", "float32"),
            "weights": "random-init" if getattr(model, "random_init", False) else "loaded"}


#: Per-step particle-filter latency of the paper's ``fig:particle_count_tradeoff`` [ms], by N_p (its GPU
#: workstation; read from the figure's coordinates in ``reference/paper.tex``).
PAPER_FILTER_MS: dict[int, float] = {50: 5.60, 100: 10.98, 200: 26.38, 500: 50.21, 1000: 104.29, 2000: 185.08}


def machine_description() -> dict[str, Any]:
    """CPU model, cores, load average and library versions: what a latency figure must be quoted with."""
    import platform

    import numpy as np

    from topobench.localization import kernels

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        load = None
    try:
        import numba

        nb = numba.__version__
    except ImportError:
        nb = None
    return {"cpu": cpu, "cores": os.cpu_count(), "load_1_5_15": load, "python": platform.python_version(),
            "numpy": np.__version__, "numba": nb, "compiled_kernels": kernels.numba_enabled()}


def filter_latency(counts: Sequence[int] = (50, 100, 200, 500, 1000, 2000), *, repeat: int = 3,
                   fixture: Path | None = None, compiled: bool | None = None) -> list[dict[str, Any]]:
    """``fig:particle_count_tradeoff``'s latency axis on this machine: the recorded synthetic-indoor stream
    (:mod:`topobench.harness.studies.replay`) run through ``ours``' own loop at each N_p, ``repeat`` times with seeds
    0, 1, …; the per-frame ``filter`` stage time (propagation, place assignment, belief, appearance and metric
    likelihoods, fusion, weights, mode, resampling; no reference selection, no FF3D), first frame (the
    initialisation) excluded. ``compiled``: force the numba path on or off (default: as configured)."""
    import numpy as np

    from topobench.harness.studies.replay import FilterFixture, replay
    from topobench.localization import kernels

    fx = FilterFixture.load(fixture)
    old = kernels.set_enabled(compiled) if compiled is not None else None
    rows = []
    try:
        replay(fx, n_particles=min(counts))      # JIT / cache load outside the timing
        for n in counts:
            times = np.concatenate([replay(fx, n_particles=int(n), seed=s, appearance=True).filter_s[1:]
                                    for s in range(repeat)]) * 1e3
            paper = PAPER_FILTER_MS.get(int(n))
            med = float(np.median(times))
            rows.append({"n_particles": int(n), "median_ms": med, "p90_ms": float(np.percentile(times, 90)),
                         "frames": int(times.size), "paper_ms": paper,
                         "speedup_vs_paper": (paper / med) if paper else None})
    finally:
        if old is not None:
            kernels.set_enabled(old)
    return rows


def plot_filter_latency(rows: Sequence[dict[str, Any]], path: Path, title: str = "") -> Path:
    """Step latency against N_p, this machine (median, P90 band) beside the paper's figure, log-log."""
    from topobench.leaderboard.plots import new_figure, save_figure

    plt, fig = new_figure(6.0, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    n = [r["n_particles"] for r in rows]
    ax.plot(n, [r["median_ms"] for r in rows], "o-", color="tab:blue", label="topobench, median")
    ax.fill_between(n, [r["median_ms"] for r in rows], [r["p90_ms"] for r in rows], color="tab:blue", alpha=0.2,
                    label="topobench, median–P90")
    pn = [r["n_particles"] for r in rows if r["paper_ms"]]
    ax.plot(pn, [r["paper_ms"] for r in rows if r["paper_ms"]], "s--", color="0.4",
            label="paper (fig:particle_count_tradeoff)")
    for r in rows:
        if r["speedup_vs_paper"]:
            ax.annotate(f"{r['speedup_vs_paper']:.0f}×", (r["n_particles"], r["median_ms"]), textcoords="offset points",
                        xytext=(4, -12), fontsize=8, color="tab:blue")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("particles N_p")
    ax.set_ylabel("particle-filter latency [ms/step]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    return save_figure(plt, fig, path)


class _TimedFF3D:
    """An FF3D model whose ``infer`` calls are timed (the model's own work, without the harness's cache)."""

    def __init__(self, model: Any) -> None:
        self.model = model
        self.name, self.input_size = model.name, model.input_size
        self.frame = -1                              # set by the caller: the query frame being processed
        self.times: list[tuple[int, float]] = []
        self.cpu_times: list[tuple[int, float]] = []

    @property
    def fingerprint(self) -> Any:
        return self.model.fingerprint

    def infer(self, images, intrinsics=None):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            return self.model.infer(images, intrinsics)
        finally:
            self.times.append((self.frame, time.perf_counter() - t0))
            self.cpu_times.append((self.frame, time.process_time() - c0))

    def __getattr__(self, name: str) -> Any:   # clear_cache, device, ... of the wrapped model
        return getattr(self.model, name)


#: The per-frame split of ``bench perf frame``: (column, the stage timers it sums).
FRAME_SPLIT = (("decode", ("decode",)), ("references", ("references",)), ("filter", ("filter",)),
               ("alignment", ("alignment",)))


def frame_profile(methods: Sequence[str], *, descriptor: str, ff3d: str, dataset: str, query: str, seed: int,
                  cache: Any, sets: dict[str, str] | None = None, repeat: int = 1) -> list[dict[str, Any]]:
    """Each method's online time per query frame on one run, split into the FF3D model call, the FF3D cache
    (image hashing, lookup), image decode/resize, references, filter, alignment and the rest (the harness loop
    and whatever no stage times: the wall time of a frame's cycle minus its stages). Medians over the evaluated
    frames [ms]; the FF3D call is 0 on frames the FF3D cache served. ``cpu all but ff3d call`` / ``cpu total``: the
    same in process CPU time (robust on a loaded machine, where a frame's wall time includes waiting for a core).

    ``repeat`` > 1 runs each method that many times, alternating the methods: every column is then the median
    of the runs' medians, and ``spread`` holds each run's ``all but ff3d call`` (a shared or throttled machine
    moves whole runs, not single frames)."""

    import numpy as np

    if repeat > 1:
        runs = [frame_profile(methods, descriptor=descriptor, ff3d=ff3d, dataset=dataset, query=query, seed=seed,
                              cache=cache, sets=sets) for _ in range(repeat)]
        out = []
        for i, first in enumerate(runs[0]):
            rows = [r[i] for r in runs]
            row = {k: (float(np.median([r[k] for r in rows])) if isinstance(v, float) else v)
                   for k, v in first.items()}
            row["spread"] = [r["all but ff3d call"] for r in rows]
            out.append(row)
        return out

    from topobench.harness.host.config import config_hash
    from topobench.harness.host.registry import get_registry
    from topobench.harness.running import runner as R

    reg = get_registry()
    rows = []
    for name in methods:
        entry = reg.get("method", name)
        spec = R.RunSpec(name, descriptor, ff3d, dataset, query,
                         seed if getattr(entry.create(), "stochastic", True) else None, dict(sets or {}))
        res = R.Resolved(spec, reg)
        objects: dict[Any, Any] = {}
        proxy = None
        if "ff3d" in res.entries:
            proxy = _TimedFF3D(res.entries["ff3d"].create(**res.overrides["ff3d"]))
            objects[("ff3d", spec.ff3d, config_hash(res.plugin_conf["ff3d"]))] = proxy
        stamps: list[float] = []
        cpu_stamps: list[float] = []
        orig = R.query_stream

        def stream(*a, _orig=orig, _proxy=proxy, _stamps=stamps, _cpu=cpu_stamps, **k):
            for q in _orig(*a, **k):
                _stamps.append(time.perf_counter())
                _cpu.append(time.process_time())
                if _proxy is not None:
                    _proxy.frame = len(_stamps) - 1
                yield q
            _stamps.append(time.perf_counter())
            _cpu.append(time.process_time())

        R.query_stream = stream
        try:
            with tempfile.TemporaryDirectory() as tmp:
                result = R.execute_run(spec, out_dir=Path(tmp), cache=cache, rerun=True, objects=objects)
        finally:
            R.query_stream = orig
        fr = result.frames
        n = len(fr)
        lat = {c[len("latency_"):-3]: fr[c].fillna(0.0).to_numpy() for c in fr if c.startswith("latency_")}
        zero = np.zeros(n)
        wall = 1e3 * np.diff(np.asarray(stamps))[:n]
        cpu = 1e3 * np.diff(np.asarray(cpu_stamps))[:n]
        model_ms, model_cpu = np.zeros(n), np.zeros(n)
        for i, dt in (proxy.times if proxy is not None else []):
            if 0 <= i < n:
                model_ms[i] += 1e3 * dt
        for i, dt in (proxy.cpu_times if proxy is not None else []):
            if 0 <= i < n:
                model_cpu[i] += 1e3 * dt
        ff3d_stage = lat.get("ff3d", zero)
        split = {"ff3d call": model_ms, "ff3d cache": np.maximum(ff3d_stage - model_ms, 0.0)}
        for col, stages in FRAME_SPLIT:
            split[col] = sum((lat.get(s, zero) for s in stages), zero)
        known = set(lat) - {"ff3d", "descriptor"} - {s for _, st in FRAME_SPLIT for s in st}
        split["other stages"] = sum((lat[s] for s in known), zero)
        timed = sum(split.values(), zero)
        split["rest"] = np.maximum(wall - timed, 0.0)
        ev = np.arange(n) >= 1     # the first frame initialises
        row = {"method": name, "frames": int(ev.sum()), "ff3d_cache_hits": result.timing.get("ff3d_cache_hits"),
               "ff3d_calls": result.timing.get("ff3d_calls")}
        row.update({k: float(np.median(v[ev])) for k, v in split.items()})
        row["all but ff3d call"] = float(np.median((wall - model_ms)[ev]))
        row["total"] = float(np.median(wall[ev]))
        # CPU time of the process (all threads): what a frame costs when the machine is shared (wall medians then
        # include the time the process waited for a core)
        row["cpu all but ff3d call"] = float(np.median((cpu - model_cpu)[ev]))
        row["cpu total"] = float(np.median(cpu[ev]))
        rows.append(row)
    return rows
