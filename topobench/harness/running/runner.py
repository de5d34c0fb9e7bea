"""One run: dataset + descriptor + FF3D + method + query + seed → a stored, evaluated result (DESIGN §3)."""

from __future__ import annotations

import datetime as _dt
import hashlib
import platform
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from topobench._version import __version__
from topobench.geometry import se2
from topobench.harness.errors import UserError
from topobench.harness.host.config import DEFAULTS, config_hash, resolve
from topobench.harness.host.registry import Registry, get_registry
from topobench.harness.running import boundary
from topobench.harness.running.evaluation import evaluate
from topobench.harness.running.evaluation import flat_diag as _flat_diag  # noqa: F401 - its old name
from topobench.harness.running.inputs import dataset_digest, frame_key, frame_keys, image_hash  # noqa: F401 - re-exported
from topobench.harness.running.timing import StageTimer
from topobench.harness.specs import (
    ArtifactStore,
    Dataset,
    Descriptor,
    MethodContext,
    PluginContext,
    Progress,
    QueryFrame,
    Sequence,
)
from topobench.harness.store.cache import Cache, key_of
from topobench.harness.store.cached import CachedFF3D
from topobench.harness.store.imagekeys import ImageKeys, LazyQueryFrame
from topobench.harness.store.results import RunResult, find_existing, make_run, read_result, write_result

__all__ = ["RunSpec", "execute_run", "planned_run", "map_dir_of", "compute_descriptors", "query_stream", "Progress",
           "bind_dataset", "bound_dataset", "plugin_objects", "inputs_changed"]


@dataclass
class RunSpec:
    """A fully specified run. ``seed`` is None for deterministic methods, ``ff3d`` None when unused."""

    method: str
    descriptor: str
    ff3d: str | None
    dataset: str
    query: str
    seed: int | None
    sets: dict[str, str] = field(default_factory=dict)

    @classmethod
    def probe(cls, method: str, descriptor: str, ff3d: str | None, dataset: str, sets: dict[str, str],
              seed: int | None = 0) -> RunSpec:
        """A run without a query: what resolves a configuration and creates plugins before the grid (the
        validation pass, ``--show-config``, a map or a dataset on its own)."""
        return cls(method, descriptor, ff3d, dataset, "", seed, sets)

    def label(self) -> str:
        seed = "det" if self.seed is None else f"seed {self.seed}"
        return f"{self.method} / {self.descriptor} / {self.ff3d or '-'} / {self.dataset}:{self.query} / {seed}"


def compute_descriptors(descriptor: Descriptor, seq: Sequence, cache: Cache, *, batch: int = 32,
                        progress: Progress | None = None) -> np.ndarray:
    """Descriptors of every frame of ``seq`` (rows in frame order), cached by descriptor fingerprint and
    the content of the images."""
    key = key_of("descriptors", boundary.code_fingerprint(descriptor), frame_keys(seq))

    def compute() -> dict[str, np.ndarray]:
        out = np.zeros((len(seq.frames), descriptor.dim), np.float32)
        for i in range(0, len(seq.frames), batch):
            imgs = [f.load_image() for f in seq.frames[i:i + batch]]
            out[i:i + len(imgs)] = boundary.described(descriptor, imgs)   # bounded in time, checked
            if progress:
                progress(f"descriptors {descriptor.name} {seq.name}", min(i + batch, len(seq.frames)),
                         len(seq.frames))
        return {"d": out}

    return cache.arrays("descriptors", key, compute)["d"]


def fit_descriptor(descriptor: Descriptor, map_seqs: list[Sequence], cache: Cache, rng_seed: int = 0) -> None:
    """Fit a data-dependent descriptor (e.g. the VLAD vocabulary) on the map images, cached by content."""
    if not descriptor.needs_fit:
        return
    hashes = [k for s in map_seqs for k in frame_keys(s)]
    key = key_of("descriptor-fit", boundary.code_fingerprint(descriptor), hashes, rng_seed)
    state = cache.get_arrays("descriptor_fit", key)
    if state is None:
        images = (f.load_image() for s in map_seqs for f in s.frames)
        descriptor.fit(images, rng=np.random.default_rng(rng_seed))
        cache.put_arrays("descriptor_fit", key, descriptor.get_state())  # type: ignore[attr-defined]
    else:
        descriptor.set_state(state)  # type: ignore[attr-defined]


def query_stream(seq: Sequence, descriptors: np.ndarray, stride: int = 1, keys: ImageKeys | None = None
                 ) -> Iterator[QueryFrame]:
    """The query frames a method sees (no ground truth). With ``stride`` k > 1 only every k-th frame is
    yielded and its odometry is the composition of the k skipped increments (DESIGN §6, RobotCar).

    Each frame's image is decoded on first access (:class:`~topobench.harness.store.imagekeys.LazyQueryFrame`); its
    ``lazy_image`` is named by the file's content key (:func:`frame_keys`), with the shape ``keys`` knows."""
    # stride 1: each frame's odometry is ``identity ⊕ u_i`` (frame 0: the identity), composed for the whole
    # sequence at once before the first frame (the same numbers: cos 0 = 1, sin 0 = 0 exactly)
    odometry = None
    if stride == 1 and len(seq.frames):
        odometry = se2.compose(se2.identity((len(seq.frames),)), np.array([f.odometry for f in seq.frames], float))
        odometry[0] = se2.identity()
    return _query_frames(seq, descriptors, stride, keys, odometry)


def _query_frames(seq: Sequence, descriptors: np.ndarray, stride: int, keys: ImageKeys | None,
                  odometry: np.ndarray | None) -> Iterator[QueryFrame]:
    from topobench.localization.images import LazyImage

    acc = se2.identity()
    transform = getattr(seq, "image_transform", "")
    for i, f in enumerate(seq.frames):
        if odometry is not None:
            u = odometry[i].copy()
        else:   # the increments since the last yielded frame, one composition each
            acc = se2.compose(acc, f.odometry) if i else se2.identity()
            if i % stride:
                continue
            u, acc = acc, se2.identity()
        source = frame_key(f.image_path, transform)
        lazy = LazyImage(source, f.load_image, keys.shape(source) if keys is not None else None)
        yield LazyQueryFrame(f.index, f.timestamp, lazy, u, seq.intrinsics, descriptors[i])


def _timed(stream: Iterator[QueryFrame], timer: StageTimer, stage: str) -> Iterator[QueryFrame]:
    """``stream`` with the time to produce each item (the query image's decode) counted in ``stage``."""
    it = iter(stream)
    while True:
        with timer(stage):
            q = next(it, None)
        if q is None:
            return
        yield q


def _git_sha() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=5)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _provenance(plugins: Mapping[str, Any], inputs: Mapping[str, Any] | None = None) -> dict[str, Any]:
    torch = sys.modules.get("torch")
    device = "cpu"
    if torch is not None and torch.cuda.is_available():
        device = torch.cuda.get_device_name(0)
    from topobench.harness.store.integrity import code_sha256

    return {"topobench_version": __version__, "git_sha": _git_sha(), "code_sha256": code_sha256(),
            "python": platform.python_version(),
            "torch": getattr(torch, "__version__", None), "device": device, "plugins": dict(plugins),
            **({"inputs": dict(inputs)} if inputs is not None else {}),
            "started": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "host": socket.gethostname()}


class Resolved:
    """The plugins and configuration of a run, instantiated once (a grid reuses it across seeds)."""

    def __init__(self, spec: RunSpec, registry: Registry) -> None:
        self.spec = spec
        reg = registry
        self.entries = {"method": reg.get("method", spec.method), "descriptor": reg.get("descriptor", spec.descriptor),
                        "dataset": reg.get("dataset", spec.dataset)}
        if spec.ff3d is not None:
            self.entries["ff3d"] = reg.get("ff3d", spec.ff3d)
        confs = {k: e.default_conf() for k, e in self.entries.items()}
        self.core, self.overrides = resolve(spec.sets, confs)
        boundary.configure(self.core.get("timeout"))   # this process's per-call limits of plugin calls
        self.plugin_conf = {k: {**confs[k], **self.overrides[k]} for k in confs}


def _plan(spec: RunSpec, registry: Registry) -> tuple[Resolved, Any, dict[str, Any], dict[str, Any]]:
    res = Resolved(spec, registry)
    method = res.entries["method"].create(**res.overrides["method"])
    sections = getattr(method, "config_sections", tuple(s for s in res.core if s != "timeout"))  # not a result's
    run_config = {"core": {s: res.core[s] for s in sections if s in res.core}, **{
        k: v for k, v in res.plugin_conf.items()}}
    if res.core["evaluation"] != DEFAULTS["evaluation"]:   # not the paper's protocol: another run (not the map's key)
        run_config["evaluation"] = dict(res.core["evaluation"])
    run = make_run(spec.method, spec.descriptor, spec.ff3d, spec.dataset, spec.query, spec.seed, run_config)
    return res, method, run_config, run


def planned_run(spec: RunSpec, registry: Registry | None = None) -> dict[str, Any]:
    """The stored ``run`` record (fields + resolved config + its hash) that ``spec`` will produce: its
    :func:`~topobench.harness.store.results.run_id` names the result directory, so a scheduler can skip finished
    runs without executing anything."""
    return _plan(spec, registry or get_registry())[3]


def map_dir_of(spec: RunSpec, cache: Cache, registry: Registry | None = None, out_dir: Path | None = None,
               progress: Progress | None = None) -> Path:
    """The cache directory of ``spec``'s deployable map, built first if the cache lacks it (reporting to
    ``progress``)."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = execute_run(spec, out_dir=Path(out_dir or tmp), cache=cache, registry=registry, rerun=True,
                           map_only=True, progress=progress)
    assert isinstance(path, Path)
    return path


def bind_dataset(dataset: Any, context: PluginContext) -> Any:
    """Hand a created dataset the run's progress and artifact store (:meth:`Dataset.bind`; a dataset that
    does not derive from :class:`Dataset` and has no ``bind`` keeps the defaults); returns the dataset."""
    bind = getattr(dataset, "bind", None)
    if callable(bind):
        bind(context)
    return dataset


def bound_dataset(entry: Any, conf: Mapping[str, Any], store: ArtifactStore | None = None,
                  progress: Progress | None = None) -> Any:
    """The dataset of registry ``entry`` with configuration ``conf``, bound as a run binds it
    (:func:`bind_dataset`): to ``store`` (default: the default cache, whose stamp files make the content check of
    a generated world one ``stat`` per file) and ``progress`` (default: the process's printer). Every command
    that reads a dataset outside a run goes through this, so a world renders with progress, is checked against
    its stamps and names the file that changed."""
    from topobench.harness.running.progress import current

    context = PluginContext(current() if progress is None else progress, Cache() if store is None else store)
    return bind_dataset(entry.create(**conf), context)


def plugin_objects(spec: RunSpec, res: Resolved, cache: Cache, progress: Progress | None,
                   objects: dict[str, Any]) -> tuple[Dataset, Descriptor, Any]:
    """The run's dataset (bound to ``cache`` and ``progress``), descriptor and FF3D model (None when the run
    has none), created once per configuration and kept in ``objects`` (a grid reuses them across runs)."""
    dkey = ("dataset", spec.dataset, config_hash(res.plugin_conf["dataset"]))
    if dkey not in objects:
        objects[dkey] = bind_dataset(res.entries["dataset"].create(**res.overrides["dataset"]),
                                     PluginContext(progress, cache))
    desc_key = ("descriptor", spec.descriptor, config_hash(res.plugin_conf["descriptor"]), spec.dataset)
    if desc_key not in objects:
        objects[desc_key] = res.entries["descriptor"].create(**res.overrides["descriptor"])
    ff3d = None
    if spec.ff3d is not None:
        fkey = ("ff3d", spec.ff3d, config_hash(res.plugin_conf["ff3d"]))
        if fkey not in objects:
            objects[fkey] = boundary.checked_ff3d(res.entries["ff3d"].create(**res.overrides["ff3d"]), spec.ff3d)
        ff3d = objects[fkey]
    return objects[dkey], objects[desc_key], ff3d


def stamp_dir(store: Any) -> Path | None:
    """Where the stat-signature stamps of input files are kept (:func:`~topobench.harness.running.inputs.
    prefill_image_hashes`): ``<cache>/stamps``; None for a store without a root."""
    root = getattr(store, "root", None)
    return Path(root) / "stamps" if root is not None else None


def inputs_changed(stored: RunResult, spec: RunSpec, res: Resolved, cache: Cache, progress: Progress | None = None,
                   objects: dict[str, Any] | None = None) -> list[str]:
    """What of a stored result's inputs differs from the current ones (:func:`topobench.harness.running.inputs.
    input_changes`: the dataset's content digest, the descriptor's and FF3D model's weights checksums); empty
    when it can be reused. A part that cannot be determined now (a plugin that fails to load or to name its
    weights; the run itself will report that) is not compared. ``objects`` as for :func:`plugin_objects`; it
    also memoises the map sequences' digests (key ``"inputs-memo"``)."""
    from topobench.harness.running.inputs import dataset_digest, input_changes

    objects = objects if objects is not None else {}
    try:
        dataset, descriptor, ff3d = plugin_objects(spec, res, cache, progress, objects)
    except Exception:  # noqa: BLE001 - executing the run reports the error in full
        return []
    memo = objects.setdefault("inputs-memo", {})
    parts: dict[str, Any] = {}
    for name, obj, get in (
            ("digest", dataset,
             lambda: dataset_digest(dataset.map_sequences(), dataset.query(spec.query), stamp_dir(cache), memo)),
            ("dataset_fp", dataset, lambda: dataset.fingerprint),   # a world's fingerprint hashes its code: ~30 ms
            ("descriptor_fp", descriptor, lambda: descriptor.fingerprint),
            ("ff3d_fp", ff3d, lambda: ff3d.fingerprint if ff3d is not None else None)):
        key = (name, id(obj), spec.query if name == "digest" else "")
        if key not in memo:   # once per object (``objects`` keeps them alive, so the ids stay theirs)
            try:
                memo[key] = get()
            except Exception:  # noqa: BLE001 - e.g. weights missing now: not compared (the run would fail)
                memo[key] = None
        parts[name] = memo[key]
    return input_changes(stored.provenance, dataset_name=spec.dataset, **parts)


def execute_run(spec: RunSpec, *, out_dir: Path, cache: Cache, registry: Registry | None = None,
                rerun: bool = False, progress: Progress | None = None,
                objects: dict[str, Any] | None = None, map_only: bool = False) -> RunResult | Path | None:
    """Execute one run and store it, or return the stored result of the identical configuration when it was
    computed from the same inputs (:func:`inputs_changed`; ``rerun`` recomputes regardless). A run whose
    inputs changed is recomputed and its directory replaced atomically.

    ``map_only``: stop once the run's deployable map is in the cache (a scheduler's shared stage) and return
    its directory (see :func:`map_dir_of`)."""
    registry = registry or get_registry()
    res, method, run_config, run = _plan(spec, registry)
    objects = objects if objects is not None else {}
    t_start = time.perf_counter()
    existing = find_existing(out_dir, run)
    if existing is not None and not rerun:
        stored = read_result(existing)
        if not inputs_changed(stored, spec, res, cache, progress, objects):
            return stored  # resume: the same configuration, computed from the same inputs

    dataset, descriptor, ff3d = plugin_objects(spec, res, cache, progress, objects)
    timer = StageTimer()
    map_seqs = dataset.map_sequences()
    if not map_seqs or sum(len(s) for s in map_seqs) == 0:
        raise UserError(f"dataset {spec.dataset!r} has no map frames")
    query = dataset.query(spec.query) if not map_only else Sequence("", [])
    if len(query) < 2 and not map_only:
        raise UserError(f"query {spec.query!r} of {spec.dataset!r} has {len(query)} frame(s); at least 2 are "
                        "needed (the first initialises and is not evaluated)")

    # what the run reads of its dataset (recorded for resume); this also makes every image's hash known
    # from the stamp files at a stat each, so the content keys below cost no second read of the images
    digests: dict[int, str] = {}
    map_inputs = dataset_digest(map_seqs, None, stamp_dir(cache), digests)   # the map's own, for its cache key
    inputs = {"dataset": dataset_digest(map_seqs, query if not map_only else None, stamp_dir(cache), digests)}
    fit_descriptor(descriptor, map_seqs, cache)
    t0 = time.perf_counter()
    map_desc = np.concatenate([compute_descriptors(descriptor, s, cache, progress=progress) for s in map_seqs])
    map_descriptor_s = time.perf_counter() - t0
    with timer("descriptor"):
        q_desc = compute_descriptors(descriptor, query, cache, progress=progress) if not map_only else None
    boundary.check_descriptor_dims(descriptor, map_desc, q_desc)

    rng = np.random.default_rng(spec.seed if spec.seed is not None else 0)
    image_keys = ImageKeys(cache)
    ff3d_run = None if ff3d is None else boundary.checked_ff3d(CachedFF3D(ff3d, cache, image_keys, timer), spec.ff3d)
    context = MethodContext(descriptor=descriptor, ff3d=ff3d_run, rng=rng, config=res.core, cache=cache, timer=timer,
                            dataset=dataset, map_intrinsics=dataset.intrinsics)
    map_key = key_of("map", spec.method, res.plugin_conf["method"], run_config["core"],
                     boundary.code_fingerprint(descriptor),
                     ff3d.fingerprint if ff3d is not None else None, dataset.fingerprint,
                     [k for s in map_seqs for k in frame_keys(s)],
                     hashlib.sha256(np.ascontiguousarray(map_desc).tobytes()).hexdigest(),
                     # poses, odometry, timestamps, intrinsics of the map sequences: a corrected pose file
                     # under the same images is another map (the image keys above do not see it)
                     map_inputs, *boundary.code_parts(method))   # a third-party method's code: another map
    t0 = time.perf_counter()

    def build() -> Path:
        map_context = MethodContext(descriptor=descriptor, ff3d=ff3d, rng=np.random.default_rng(0),
                                    config=res.core, cache=cache, timer=StageTimer(), dataset=dataset,
                                    map_intrinsics=dataset.intrinsics)
        built = method.build_map(map_seqs, map_desc, map_context)
        return cache.put_dir("maps", map_key, built.save)

    map_dir = cache.get_dir("maps", map_key)
    if map_dir is None:
        map_dir = build()
    map_build_s = time.perf_counter() - t0
    if map_only:
        return map_dir
    try:  # an entry that passes the file check but does not load (e.g. written by an older topobench) heals too
        size, deployable = method.map_type.size_bytes(map_dir), method.map_type.load(map_dir)
    except Exception as exc:  # noqa: BLE001 - a corrupt cache entry: drop, report once, rebuild
        if not cache.enabled:
            raise
        cache.drop_dir("maps", map_key, f"{type(exc).__name__}: {exc}")
        map_dir = build()
        size, deployable = method.map_type.size_bytes(map_dir), method.map_type.load(map_dir)

    image_keys.preload()   # the shards' reads happen here, once, not in the frames' decode and FF3D-cache stages
    frames, metrics, n_localised = evaluate(
        method, deployable, query, lambda sub, first: _timed(query_stream(sub, q_desc[first:], dataset.query_stride,
                                                                          keys=image_keys), timer, "decode"),
        context, timer, starts=int(res.core["evaluation"]["starts"]), stride=dataset.query_stride,
        tolerances=dataset.tolerances, seed=spec.seed, name=spec.method,
        progress=(lambda k, n: progress(f"localize {spec.method} {spec.query}", k, n)) if progress else None)
    image_keys.flush()
    Cache.release(map_dir)  # a --no-cache build is not kept
    r, delta = dataset.tolerances
    metrics["map_size_mib"] = size / 2**20
    metrics["tolerance_r"], metrics["tolerance_delta"] = r, delta
    for extra in getattr(method, "summary_keys", ()):
        if extra in frames:
            metrics[extra] = float(pd.to_numeric(frames[extra], errors="coerce").fillna(0).sum())
    tot = dict(timer.totals)
    timing = {"descriptor_s": tot.pop("descriptor", 0.0), "references_s": tot.pop("references", 0.0),
              "ff3d_s": tot.pop("ff3d", 0.0), "filter_s": tot.pop("filter", 0.0),
              **{f"{k}_s": v for k, v in tot.items()}, "map_descriptors_s": map_descriptor_s,
              "ff3d_calls": ff3d_run.calls if ff3d_run else 0, "ff3d_cache_hits": ff3d_run.hits if ff3d_run else 0,
              "map_build_s": map_build_s, "total_s": time.perf_counter() - t_start,
              "n_query_frames": n_localised}
    plugins = {"descriptor": descriptor.fingerprint, "ff3d": ff3d.fingerprint if ff3d else None,
               "dataset": dataset.fingerprint, "method": {"name": spec.method, **res.plugin_conf["method"]},
               "packages": {k: e.code_identity() for k, e in res.entries.items()}}   # distribution, version
    result = RunResult(run, metrics, timing, _provenance(plugins, inputs))
    write_result(out_dir, result, frames)
    return result
