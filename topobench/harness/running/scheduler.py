"""The local executor: a grid of runs over worker processes (one per GPU, or ``--workers N`` on CPU).

Stages shared between runs are computed once, before the runs: the descriptor state (e.g. the VLAD
vocabulary) per (descriptor, dataset), then the descriptors of every sequence, in parallel across sequences.
Each run executes in a worker process, so a crash or an out-of-memory kill fails that run alone: the pool
is rebuilt and the run retried up to ``retries`` times; its traceback is kept in ``<out>/.logs/``.
"""

from __future__ import annotations

import os
import time
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from topobench.harness.errors import UserError
from topobench.harness.running.plan import costliest_first, finished_runs, shared_stage_specs, stale_runs  # noqa: F401
from topobench.harness.running.progress import ProgressPrinter
from topobench.harness.running.runner import RunSpec
from topobench.harness.specs import PluginContext

__all__ = ["GridReport", "run_grid", "parse_gpus", "log_name", "shared_stage_specs", "costliest_first", "finished_runs",
           "stale_runs"]


@dataclass
class GridReport:
    done: list[Any] = field(default_factory=list)
    failed: list[tuple[RunSpec, str, Path | None]] = field(default_factory=list)


def parse_gpus(text: str | None) -> list[str]:
    """``0,1,2`` or ``auto`` → device ids, checked against the devices torch sees."""
    if not text:
        return []
    try:
        import torch

        n = torch.cuda.device_count()
    except ImportError:
        n = 0
    if text == "auto":
        return [str(i) for i in range(n)]
    ids = [t.strip() for t in text.split(",") if t.strip()]
    for i in ids:
        if not i.isdigit() or int(i) >= n:
            raise UserError(f"--gpus {text}: GPU {i} does not exist (this machine has {n} CUDA device(s))")
    return ids


_STATE: dict[str, Any] = {}


def _init(cache_kw: dict[str, Any], threads: int = 1, parent: int | None = None) -> None:
    """Initialiser of the shared-stage pool's processes (they die with the parent; Ctrl-C is the parent's)."""
    from topobench.harness.running.lifecycle import child_setup

    child_setup(parent)
    _limit_threads(threads)
    _STATE["cache_kw"] = cache_kw


def _cache():
    return _store(_STATE["cache_kw"])


def _store(cache_kw: dict[str, Any]):
    """The cache of a grid's keyword arguments (the datasets' artifact store too)."""
    from topobench.harness.store.cache import Cache

    return Cache(**cache_kw)


def _prepare_fit(spec: RunSpec) -> None:
    from topobench.harness.host.registry import get_registry
    from topobench.harness.running.runner import Resolved, bind_dataset, fit_descriptor

    res = Resolved(spec, get_registry())
    cache = _cache()
    ds = bind_dataset(res.entries["dataset"].create(**res.overrides["dataset"]), PluginContext(store=cache))
    desc = res.entries["descriptor"].create(**res.overrides["descriptor"])
    fit_descriptor(desc, ds.map_sequences(), cache)


def _prepare_descriptors(spec: RunSpec, seq_name: str) -> None:
    from topobench.harness.host.registry import get_registry
    from topobench.harness.running.runner import Resolved, bind_dataset, compute_descriptors, fit_descriptor

    res = Resolved(spec, get_registry())
    cache = _cache()
    ds = bind_dataset(res.entries["dataset"].create(**res.overrides["dataset"]), PluginContext(store=cache))
    desc = res.entries["descriptor"].create(**res.overrides["descriptor"])
    fit_descriptor(desc, ds.map_sequences(), cache)
    seq = next(s for s in ds.map_sequences() + ds.query_sequences() if s.name == seq_name)
    compute_descriptors(desc, seq, cache)


def _prepare_map(spec: RunSpec, out_dir: str) -> None:
    from topobench.harness.running.runner import execute_run

    execute_run(spec, out_dir=Path(out_dir), cache=_cache(), map_only=True)


def _limit_threads(threads: int) -> None:
    """Give each of the parallel workers its share of the cores (oversubscribed BLAS / OpenCV thread pools
    spin against each other and made parallel runs several times slower)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(threads)
    from threadpoolctl import threadpool_limits

    threadpool_limits(threads)
    import cv2

    cv2.setNumThreads(threads)


def _child(spec: RunSpec, out_dir: str, cache_kw: dict[str, Any], rerun: bool, log: str, gpu: str | None,
           threads: int = 1, parent: int | None = None) -> None:
    """Entry point of a run's own process: output to its log file, status to ``<log>.json``."""
    import json
    import sys

    from topobench.harness.running.lifecycle import child_setup

    child_setup(parent)
    _limit_threads(threads)
    if gpu is not None:
        os.environ["CUDA_VISIBLE_DEVICES"] = gpu
    fh = open(log, "w", buffering=1)  # noqa: SIM115 - lives as long as the process
    os.dup2(fh.fileno(), 1)
    os.dup2(fh.fileno(), 2)
    sys.stdout = sys.stderr = fh
    from topobench.harness.running.runner import execute_run
    from topobench.harness.store.cache import Cache

    status: dict[str, Any]
    try:
        r = execute_run(spec, out_dir=Path(out_dir), cache=Cache(**cache_kw), rerun=rerun)
        status = {"ok": True, "path": str(r.path)}
    except BaseException as exc:  # noqa: BLE001 - reported to the parent
        traceback.print_exc()
        from topobench.harness.running.boundary import PluginTimeout

        # a plugin call past its timeout is retried like a crash (--retries); a raised error is not
        status = {"ok": False, "error": f"{type(exc).__name__}: {exc}", "crash": isinstance(exc, PluginTimeout)}
    Path(log + ".json").write_text(json.dumps(status))


def log_name(spec: RunSpec) -> str:
    """The file name (without suffix) of a run's log in ``<out>/.logs/``."""
    return spec.label().replace(" / ", "_").replace(" ", "-").replace(":", "-")


def run_grid(specs: Sequence[RunSpec], *, out_dir: Path, cache_kw: dict[str, Any], workers: int = 1,
             gpus: Sequence[str] = (), retries: int = 1, rerun: bool = False,
             line: Callable[[str], None] = print, datasets: dict[str, Any] | None = None,
             progress: ProgressPrinter | None = None, objects: dict[Any, Any] | None = None) -> GridReport:
    """Run the grid, each run in a process of its own (a crash fails that run alone, then it is retried up
    to ``retries`` times); at most one run per GPU (``gpus``, pinned with ``CUDA_VISIBLE_DEVICES``) or
    ``workers`` runs at once. Returns the finished results and the failures with their log files.

    ``progress``: where the shared stages and the runs are reported (live bars on a terminal); default the
    plain lines, to ``line``. ``objects``: plugins the caller created already (resume's input check reuses
    them: :func:`~topobench.harness.running.plan.finished_runs`)."""
    import multiprocessing as mp

    progress = progress or ProgressPrinter(sink=line)
    line = progress.line

    n = len(gpus) if gpus else max(1, workers)
    threads = max(1, (os.cpu_count() or 1) // n)
    ctx = mp.get_context("spawn")
    report = GridReport()
    logs = Path(out_dir) / ".logs"
    logs.mkdir(parents=True, exist_ok=True)

    # resume: finished runs (same config hash) are skipped here, without starting a process for them
    report.done, todo = finished_runs(specs, out_dir, rerun, line, store=_store(cache_kw), objects=objects)
    n_skipped = len(report.done)
    progress.grid_start(len(specs), skipped=n_skipped)

    # shared stages: descriptor state per (descriptor, dataset), then descriptors per sequence, then the
    # deployable maps, in parallel; a task whose worker process died is retried like a run (``retries``)
    fits, seqs, maps = shared_stage_specs([specs[i] for i in todo], datasets)
    t0 = time.perf_counter()
    if fits:
        pool_args = {"mp_context": ctx, "initializer": _init, "initargs": (cache_kw, threads, os.getpid())}
        stages = [("descriptor state", [(_prepare_fit, (s,), f"{s.descriptor} on {s.dataset}") for s in fits]),
                  ("descriptors", [(_prepare_descriptors, (s, name), f"{s.descriptor} {name}") for s, name in seqs]),
                  ("map", [(_prepare_map, (s, str(out_dir)), f"{s.method} / {s.descriptor} / {s.ff3d or '-'}")
                           for s in maps])]
        pool = _Pool(n, pool_args)
        try:
            for stage, tasks in stages:
                run_shared_stage(stage, tasks, pool, retries, line, t0, progress)
        finally:
            pool.close()
        line(f"  shared stages (descriptor state, descriptors, maps) ready in {time.perf_counter() - t0:.1f} s")

    queue = costliest_first(specs, todo)
    attempts = [0] * len(specs)
    free_gpus = list(gpus)
    running: dict[int, tuple[Any, str, str | None]] = {}
    started = time.perf_counter()
    try:
        _run_queue(specs, queue, running, attempts, free_gpus, gpus, n, logs, ctx, out_dir, cache_kw, rerun, threads,
                   retries, line, report, n_skipped, started, progress)
    except BaseException:  # Ctrl-C or an error here: no run process outlives the grid
        for proc, _, _ in running.values():
            proc.kill()
        for proc, _, _ in running.values():
            proc.join(5)
        raise
    finally:
        progress.close()
    return report


def _run_queue(specs, queue, running, attempts, free_gpus, gpus, n, logs, ctx, out_dir, cache_kw, rerun, threads,
               retries, line, report, n_skipped, started, progress) -> None:
    """The run loop of :func:`run_grid`: start up to ``n`` run processes, collect them, retry the crashed."""
    import json

    from topobench.harness.running.lifecycle import sigint_blocked
    from topobench.harness.store.results import read_result

    while queue or running:
        while queue and len(running) < n:
            i = queue.pop(0)
            s = specs[i]
            gpu = free_gpus.pop(0) if gpus else None
            log = str(logs / f"{log_name(s)}.log")
            Path(log + ".json").unlink(missing_ok=True)
            proc = ctx.Process(target=_child, args=(s, str(out_dir), cache_kw, rerun, log, gpu, threads,
                                                    os.getpid()), daemon=False)
            with sigint_blocked():
                proc.start()
            running[i] = (proc, log, gpu)
        time.sleep(0.05)
        for i in [i for i, (p, _, _) in running.items() if not p.is_alive()]:
            proc, log, gpu = running.pop(i)
            proc.join()
            if gpu is not None:
                free_gpus.append(gpu)
            s = specs[i]
            status_file = Path(log + ".json")
            status = json.loads(status_file.read_text()) if status_file.exists() else \
                {"ok": False, "error": f"the run's process died (exit code {proc.exitcode}: crash or out of memory)",
                 "crash": True}
            if status.get("ok"):
                r = read_result(Path(status["path"]))
                report.done.append(r)
                k = len(report.done) + len(report.failed)
                el = time.perf_counter() - started
                eta = el / max(k - n_skipped, 1) * (len(specs) - k)
                progress.run_done("ok", f"[{k}/{len(specs)}] {s.label()}: AUC {r.metrics['auc']:.3f}, e_p median "
                                  f"{r.metrics['ep_median']:.3f} m ({r.timing['total_s']:.1f} s; ETA {eta:.0f} s)")
                continue
            attempts[i] += 1
            if status.get("crash") and attempts[i] <= retries:
                line(f"  retrying {s.label()}: {status['error']}")
                queue.append(i)
                continue
            report.failed.append((s, status["error"], Path(log)))
            progress.run_done("failed", f"  FAILED {s.label()}: {status['error']} (log: {log})")


class _Pool:
    """One process pool for the shared stages, rebuilt after a worker died (a broken pool)."""

    def __init__(self, workers: int, kwargs: dict[str, Any]) -> None:
        self.workers, self.kwargs, self.ex = workers, kwargs, None

    def get(self) -> ProcessPoolExecutor:
        if self.ex is None:
            self.ex = ProcessPoolExecutor(self.workers, **self.kwargs)
        return self.ex

    def kill(self) -> None:
        if self.ex is not None:
            _kill_pool(self.ex)
            self.ex = None

    def close(self) -> None:
        if self.ex is not None:
            self.ex.shutdown(wait=True)
            self.ex = None


def run_shared_stage(stage: str, tasks: Sequence[tuple[Callable[..., None], tuple, str]], pool: _Pool,
                     retries: int, line: Callable[[str], None], t0: float,
                     progress: ProgressPrinter | None = None) -> list[str]:
    """Run one shared stage's tasks ``(function, args, label)`` in the process pool. When a worker dies
    (killed, out of memory) the pool breaks and every task in it fails; those tasks are then run one at a time,
    so that a death is charged to the task that caused it, which is retried up to ``retries`` times. A task
    that raises is reported and left to its runs (they fail with their own log). Returns the failed labels."""
    from concurrent.futures.process import BrokenProcessPool

    failed: list[str] = []
    done = 0

    def finished(i: int) -> None:
        nonlocal done
        done += 1
        text = f"  shared stage: {stage} of {tasks[i][2]} ready ({done}/{len(tasks)}, {time.perf_counter() - t0:.0f} s)"
        if progress is not None:
            progress.step(f"shared stage: {stage}", done, len(tasks), text)
        else:
            line(text)

    def raised(i: int, exc: BaseException) -> None:
        failed.append(tasks[i][2])
        line(f"  shared stage: {stage} of {tasks[i][2]} failed ({type(exc).__name__}: {exc}); its runs will "
             "report it")

    from topobench.harness.running.lifecycle import sigint_blocked

    crashed: list[int] = []
    try:
        with sigint_blocked():   # workers start with SIGINT blocked: no traceback from a half-started child
            jobs = {pool.get().submit(tasks[i][0], *tasks[i][1]): i for i in range(len(tasks))}
        for j in as_completed(jobs):
            try:
                j.result()
                finished(jobs[j])
            except BrokenProcessPool:
                crashed.append(jobs[j])
            except Exception as exc:  # noqa: BLE001 - the runs themselves will fail with their own log
                raised(jobs[j], exc)
    except BaseException:  # Ctrl-C: stop the pool's workers now, not after their tasks
        pool.kill()
        raise
    if not crashed:
        return failed
    pool.kill()
    line(f"  shared stage: a worker process died; retrying its {len(crashed)} {stage} task(s) one at a time")
    for i in sorted(crashed):   # isolated: a death now is this task's own
        deaths = 0
        while True:
            try:
                with sigint_blocked():
                    future = pool.get().submit(tasks[i][0], *tasks[i][1])
                future.result()
                finished(i)
                break
            except BrokenProcessPool:
                pool.kill()
                deaths += 1
                if deaths > retries:
                    failed.append(tasks[i][2])
                    line(f"  shared stage: {stage} of {tasks[i][2]} failed: its worker process died {deaths} time(s) "
                         f"(--retries {retries}); its runs will report it")
                    break
                line(f"  retrying shared stage {stage} of {tasks[i][2]}: its worker process died")
            except Exception as exc:  # noqa: BLE001
                raised(i, exc)
                break
            except BaseException:
                pool.kill()
                raise
    return failed


def _kill_pool(ex: ProcessPoolExecutor) -> None:
    procs = list(getattr(ex, "_processes", {}).values())
    for p in procs:
        try:
            p.kill()
        except (OSError, AttributeError):
            pass
    ex.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        try:
            p.join(5)
        except (OSError, AssertionError, AttributeError):
            pass
