"""What a finished run was computed from, and whether that still holds (resume, DESIGN §3.3).

A run id hashes the resolved *configuration*, so the same run asked twice is found in ``--out`` and skipped.
The configuration does not name the input *data*: a dataset's files can be replaced, corrupted or extended
and a weights file swapped under the same configuration. A stored result is therefore reused only while the
inputs recorded in its provenance still match the current ones:

- the dataset's **content digest** (:func:`dataset_digest`: the content hash of every image of the map
  sequences and of the run's query, with their poses, odometry, timestamps and intrinsics), recorded as
  ``provenance.inputs.dataset`` since it exists; for older results (no digest) the dataset's ``fingerprint``
  without its data-root path (``provenance.plugins.dataset``: for the synthetic worlds it names the world);
- the **weights checksums** of the descriptor and the FF3D model: the ``*sha256*`` entries of their
  fingerprints (``provenance.plugins.descriptor`` / ``.ff3d``) that hold a digest on both sides. Other
  fingerprint entries are configuration (in the run id) or code versions (``stale_runs`` points those out);
  a state learned during the run (DenseVLAD's vocabulary, from the map images the digest covers) is not
  known before the run and is not compared.

Image hashes are memoised by stat signature (:func:`~topobench.harness.store.integrity.file_sha256`); a file not in
the process memo is looked up in a stamp file in the artifact store (``<cache>/stamps/``), so a warm check
costs one ``stat`` per image, also for a real dataset on a read-only disk.
"""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from topobench.harness.specs import Sequence, key_of
from topobench.harness.store.integrity import file_sha256, is_memoised, verified_hashes

__all__ = ["dataset_digest", "input_changes", "prefill_image_hashes", "weights_hashes", "image_hash", "frame_key",
           "frame_keys"]

_DIGEST = re.compile(r"[0-9a-f]{16,}(\+[0-9a-f]{16,})*")
#: fingerprint entries that name where data lies, not what it is (moving the data keeps the inputs)
_PATH_KEYS = frozenset({"root"})


def prefill_image_hashes(paths: Iterable[Path], stamps: Path | None) -> None:
    """Make the sha256 of every file in ``paths`` known to the process memo
    (:func:`~topobench.harness.store.integrity.file_sha256`) at the cost of a ``stat`` each: files the memo lacks
    are looked up by stat signature in per-directory stamp files under ``stamps`` (hashed and recorded there
    when missing or changed; ``None``: hashed in the process only)."""
    missing: dict[str, list[str]] = {}
    for p in paths:
        if not is_memoised(p):
            d, name = os.path.split(os.fspath(p))
            missing.setdefault(d, []).append(name)
    for d, names in missing.items():
        if stamps is None:
            for n in names:
                file_sha256(os.path.join(d, n))
            continue
        stamp = Path(stamps) / (hashlib.sha256(os.path.realpath(d).encode()).hexdigest()[:32] + ".json")
        verified_hashes(Path(d), names, stamp=stamp)


def image_hash(path: Path) -> str:
    """sha256 of an image file, memoised by (path, size, mtime, ctime, inode) within the process; a dataset
    that verified its images on load (:mod:`topobench.harness.store.integrity`) has filled the memo already."""
    return file_sha256(path)


def frame_key(path: Path, transform: str = "") -> str:
    """Content key of one image: its file's hash, plus the sequence's ``image_transform`` (how ``load_image``
    turns a file into pixels, e.g. RobotCar's demosaicing + undistortion LUT) when it has one."""
    key = image_hash(path)
    return f"{key}|{transform}" if transform else key


def frame_keys(seq: Sequence) -> list[str]:
    """Content keys of a sequence's images (:func:`frame_key` of each frame)."""
    transform = getattr(seq, "image_transform", "")
    return [frame_key(f.image_path, transform) for f in seq.frames]


def _sequence_digest(seq: Sequence) -> str:
    h = hashlib.sha256()
    for arr in (np.array([f.timestamp for f in seq.frames], np.float64), seq.poses,
                np.array([f.odometry for f in seq.frames], np.float64).reshape(-1, 3),
                np.asarray(seq.intrinsics if seq.intrinsics is not None else np.zeros(0), np.float64)):
        h.update(np.ascontiguousarray(arr).tobytes())
    return key_of(seq.name, frame_keys(seq), [f.index for f in seq.frames], h.hexdigest())


def dataset_digest(map_seqs: Iterable[Sequence], query: Sequence | None, stamps: Path | None = None,
                   memo: dict[int, str] | None = None) -> str:
    """Content digest of what a run reads of its dataset: for each map sequence and the query (in order), its
    name, the content key of each image (:func:`~topobench.harness.running.runner.frame_key`: file hash plus the
    sequence's ``image_transform``), frame indices, timestamps, ground-truth poses, odometry and intrinsics.
    ``stamps``: see :func:`prefill_image_hashes`; ``memo`` (by sequence object) saves recomputing the map
    sequences' digests for the several queries of one dataset within one check."""
    seqs = list(map_seqs) + ([query] if query is not None else [])
    todo = [s for s in seqs if memo is None or id(s) not in memo]
    prefill_image_hashes((f.image_path for s in todo for f in s.frames), stamps)
    parts = []
    for s in seqs:
        if memo is not None and id(s) in memo:
            parts.append(memo[id(s)])
            continue
        d = _sequence_digest(s)
        if memo is not None:
            memo[id(s)] = d
        parts.append(d)
    return key_of("dataset-inputs", parts)


def weights_hashes(fingerprint: Mapping[str, Any] | None) -> dict[str, str]:
    """The weights checksums in a plugin fingerprint: its entries named ``*sha256*`` whose value is a hex
    digest (``a+b`` for several files); "random-init" or a path (a not yet loaded custom file) is none."""
    if not isinstance(fingerprint, Mapping):
        return {}
    return {k: v for k, v in fingerprint.items()
            if "sha256" in str(k) and isinstance(v, str) and _DIGEST.fullmatch(v)}


def _short(v: Any) -> str:
    s = str(v)
    return s[:8] + "…" if _DIGEST.fullmatch(s) else s


def input_changes(provenance: Mapping[str, Any], *, dataset_name: str, digest: str | None,
                  dataset_fp: Mapping[str, Any] | None, descriptor_fp: Mapping[str, Any] | None,
                  ff3d_fp: Mapping[str, Any] | None) -> list[str]:
    """What differs between the inputs a stored result records (its ``provenance``) and the current ones, one
    phrase each (empty: the result still matches its inputs). A current value that is ``None`` could not be
    determined and is not compared."""
    plugins = provenance.get("plugins") or {}
    out: list[str] = []
    stored_digest = (provenance.get("inputs") or {}).get("dataset")
    if isinstance(stored_digest, str) and digest is not None:
        if stored_digest != digest:
            out.append(f"dataset {dataset_name} content (images, poses or odometry) {_short(stored_digest)} → "
                       f"{_short(digest)}")
    elif dataset_fp is not None and isinstance(plugins.get("dataset"), Mapping):
        old = {k: v for k, v in plugins["dataset"].items() if k not in _PATH_KEYS}
        new = {k: v for k, v in dict(dataset_fp).items() if k not in _PATH_KEYS}
        if _jsonable(old) != _jsonable(new):
            diff = sorted(k for k in old.keys() | new.keys() if old.get(k) != new.get(k))
            out.append(f"dataset {dataset_name} fingerprint " + ", ".join(
                f"{k} {_short(old.get(k))} → {_short(new.get(k))}" for k in diff))
    for kind, fp in (("descriptor", descriptor_fp), ("ff3d", ff3d_fp)):
        if fp is None:
            continue
        old_w, new_w = weights_hashes(plugins.get(kind)), weights_hashes(fp)
        for k in sorted(old_w.keys() & new_w.keys()):
            if old_w[k] != new_w[k]:
                out.append(f"{kind} {fp.get('name', '?')} {k} {_short(old_w[k])} → {_short(new_w[k])}")
    return out


def _jsonable(obj: Any) -> str:
    """A canonical text of a fingerprint (a stored one went through JSON: tuples became lists)."""
    return key_of(obj)
