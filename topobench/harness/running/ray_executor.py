"""The Ray executor (``bench run --executor ray``): the same grid over a Ray cluster (optional extra ``ray``).

Each run is a Ray task with ``max_calls=1``, so every run gets a fresh worker process and GPU memory never
carries over; on a cluster with GPUs a task asks for ``num_gpus=1`` (Ray pins it with
``CUDA_VISIBLE_DEVICES``), on a CPU-only cluster for one CPU only (asking for a GPU there would never be
scheduled). A task executes the run with :func:`~topobench.harness.running.runner.execute_run` into a node-local
directory and ships the result files back; the driver publishes them with the same atomic code path as a
local run, so ``--out`` need not be on storage shared by the nodes. Caches are per node (content-keyed, so
a node only ever recomputes what it has not seen). Shared stages (descriptor state, descriptors, maps) run
as tasks first, exactly as in the local executor.
"""

from __future__ import annotations

import socket
import tempfile
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from topobench.harness.errors import UserError
from topobench.harness.running.progress import ProgressPrinter
from topobench.harness.running.runner import RunSpec
from topobench.harness.running.scheduler import (
    GridReport,
    _store,
    costliest_first,
    finished_runs,
    log_name,
    shared_stage_specs,
)

__all__ = ["run_grid_ray", "check_address"]


def check_address(address: str, timeout: float = 5.0) -> None:
    """Fail fast with a clear error when a ``host:port`` Ray address does not answer (``ray.init`` itself
    would wait for minutes). ``auto`` and ``local`` are left to Ray."""
    if address in ("auto", "local"):
        return
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise UserError(f"--ray-address {address!r}: expected host:port (e.g. 10.0.0.5:6379), 'auto' or "
                        "ray://host:10001")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except OSError as exc:
        raise UserError(f"--ray-address {address}: no Ray cluster answers there ({exc.strerror or exc}); start "
                        "one with 'ray start --head' or check the address") from None


def _stage(kind: str, spec: RunSpec, arg: str | None, cache_kw: dict[str, Any], threads: int) -> None:
    from topobench.harness.running import scheduler

    scheduler._init(cache_kw, threads)
    if kind == "fit":
        scheduler._prepare_fit(spec)
    elif kind == "descriptors":
        scheduler._prepare_descriptors(spec, arg or "")
    else:
        with tempfile.TemporaryDirectory(prefix="topobench-ray-") as tmp:
            scheduler._prepare_map(spec, tmp)


def _task(spec: RunSpec, cache_kw: dict[str, Any], threads: int) -> dict[str, Any]:
    """A run on a Ray worker: executed into a node-local directory, returned as packed files."""
    from topobench.harness.running.runner import execute_run
    from topobench.harness.running.scheduler import _limit_threads
    from topobench.harness.store.cache import Cache
    from topobench.harness.store.results import pack_result

    _limit_threads(threads)
    with tempfile.TemporaryDirectory(prefix="topobench-ray-") as tmp:
        try:
            r = execute_run(spec, out_dir=Path(tmp), cache=Cache(**cache_kw), rerun=True)
            return {"ok": True, "name": r.path.name, "files": pack_result(r.path), "node": socket.gethostname()}
        except BaseException as exc:  # noqa: BLE001 - reported to the driver with its traceback
            return {"ok": False, "error": f"{type(exc).__name__}: {exc}", "log": traceback.format_exc()}


def run_grid_ray(specs: Sequence[RunSpec], *, out_dir: Path, cache_kw: dict[str, Any], address: str | None = None,
                 num_cpus: int | None = None, retries: int = 1, rerun: bool = False,
                 line: Callable[[str], None] = print, datasets: dict[str, Any] | None = None,
                 progress: ProgressPrinter | None = None, objects: dict[Any, Any] | None = None) -> GridReport:
    """Run the grid on Ray: ``address`` None starts a local Ray (``num_cpus`` CPUs), otherwise connects to
    the cluster there. Finished runs (same config hash in ``out_dir``) are skipped unless ``rerun``.
    ``progress`` and ``objects``: as for :func:`topobench.harness.running.scheduler.run_grid`."""
    try:
        import ray
    except ImportError:
        raise UserError("--executor ray needs the optional extra: pip install 'topobench[ray]'") from None
    from topobench.harness.store.results import publish_result

    if address:
        check_address(address)
    progress = progress or ProgressPrinter(sink=line)
    line = progress.line
    report = GridReport()
    logs = Path(out_dir) / ".logs"
    logs.mkdir(parents=True, exist_ok=True)
    report.done, todo_idx = finished_runs(specs, out_dir, rerun, line, store=_store(cache_kw),
                                                objects=objects)
    progress.grid_start(len(specs), skipped=len(report.done))
    todo = [specs[i] for i in costliest_first(specs, todo_idx)]
    if not todo:
        progress.close()
        return report

    started_here = not ray.is_initialized()
    if started_here:
        # a local Ray inherits this process's environment (PYTHONPATH, plugins); a remote cluster's nodes
        # must have topobench and the plugins installed, as any Ray job's dependencies
        ray.init(address=address, num_cpus=None if address else num_cpus, include_dashboard=False,
                 log_to_driver=False, configure_logging=False)
    try:
        resources = ray.cluster_resources()
        gpus = int(resources.get("GPU", 0))
        cpus = int(resources.get("CPU", 1))
        per_run = {"num_cpus": 1, "num_gpus": 1 if gpus else 0}
        slots = gpus if gpus else cpus
        threads = 1 if gpus == 0 else max(1, cpus // max(gpus, 1))
        line(f"  ray: {cpus} CPU(s), {gpus} GPU(s); each run a fresh worker with {per_run}")
        stage = ray.remote(max_calls=1, num_cpus=1)(_stage)
        t0 = time.perf_counter()
        fits, seqs, maps = shared_stage_specs(todo, datasets)
        ray.get([stage.remote("fit", s, None, cache_kw, 1) for s in fits])
        ray.get([stage.remote("descriptors", s, name, cache_kw, 1) for s, name in seqs])
        for ref in [stage.remote("map", s, None, cache_kw, 1) for s in maps]:
            try:
                ray.get(ref)
            except Exception as exc:  # noqa: BLE001 - the run itself will fail with its own log
                line(f"  map stage failed ({type(exc).__name__}); its runs will report it")
        line(f"  shared stages ready in {time.perf_counter() - t0:.1f} s")

        task = ray.remote(max_calls=1, max_retries=retries, **per_run)(_task)
        pending = {task.remote(s, cache_kw, threads): s for s in todo}
        started = time.perf_counter()
        line(f"  {len(pending)} run(s) submitted ({slots} at a time)")
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            ref = ready[0]
            s = pending.pop(ref)
            log = logs / f"{log_name(s)}.log"
            try:
                status = ray.get(ref)
            except Exception as exc:  # noqa: BLE001 - the worker died (crash, OOM) after its retries
                status = {"ok": False, "error": f"the run's worker died ({type(exc).__name__})", "log": str(exc)}
            if status["ok"]:
                r = publish_result(Path(out_dir), status["name"], status["files"])
                report.done.append(r)
                k = len(report.done) + len(report.failed)
                el = time.perf_counter() - started
                n_new = len(todo) - len(pending)
                eta = el / max(n_new, 1) * len(pending)
                progress.run_done("ok", f"[{k}/{len(specs)}] {s.label()}: AUC {r.metrics['auc']:.3f}, e_p median "
                                  f"{r.metrics['ep_median']:.3f} m ({r.timing['total_s']:.1f} s on "
                                  f"{status['node']}; ETA {eta:.0f} s)")
            else:
                log.write_text(status.get("log", ""))
                report.failed.append((s, status["error"], log))
                progress.run_done("failed", f"  FAILED {s.label()}: {status['error']} (log: {log})")
    finally:
        progress.close()
        if started_here:
            ray.shutdown()
    return report
