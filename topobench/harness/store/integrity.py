"""Content verification of input files, cheap enough to run in every process.

The sha256 of a file is memoised per process and, across processes, in a small *stamp file* beside the
files (``.sha256-stamp.json``): each entry records the file's size, mtime, ctime and inode with its hash,
and is reused only while all four are unchanged (copying, truncating or rewriting a file changes its ctime,
which no user-level tool can set back). A dataset load then costs one ``stat`` per image instead of
reading every image (measured on the default indoor world, 2,457 PNGs / 219 MB: hashing all of them
0.68 s, the stamp check 0.03 s).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from topobench import hashing
from topobench.hashing import file_sha256, hash_file, is_memoised  # noqa: F401 - re-exported

__all__ = ["file_sha256", "is_memoised", "json_dict", "verified_hashes", "STAMP_NAME", "code_sha256", "arrays_sha256"]

STAMP_NAME = ".sha256-stamp.json"


def json_dict(path: str | os.PathLike[str]) -> dict:
    """The JSON object stored at ``path``; an empty dict when the file is missing, unreadable, not JSON or
    not an object (a stamp or manifest shard is then rebuilt)."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError, RecursionError):
        return {}
    return data if isinstance(data, dict) else {}


def verified_hashes(root: Path, rels: Iterable[str], stamp: Path | None = None
                    ) -> tuple[dict[str, str], dict[str, str]]:
    """The sha256 of every file ``root/rel``, reusing the stamp file's entries whose stat signature still
    matches (and recording the others in it when its directory is writable). The stamp file is
    ``root/.sha256-stamp.json`` unless ``stamp`` names another (e.g. in the cache, beside read-only data).

    Returns ``(hashes, previous)``: ``previous`` holds, for files whose signature changed since they were
    stamped, the hash they had then (to name what changed). A missing file raises ``FileNotFoundError``."""
    root = Path(root)
    elsewhere = stamp is not None
    stamp_path = Path(stamp) if stamp is not None else root / STAMP_NAME
    stamp = json_dict(stamp_path)
    hashes: dict[str, str] = {}
    previous: dict[str, str] = {}
    changed = False
    for rel in rels:
        p = os.path.join(root, rel)
        st = os.stat(p)
        sig = list(hashing.stat_signature(st))
        entry = stamp.get(rel)
        if isinstance(entry, list) and len(entry) == 5 and entry[:4] == sig and isinstance(entry[4], str):
            h = entry[4]
            hashing.remember(p, sig, h)
        else:
            if isinstance(entry, list) and len(entry) == 5 and isinstance(entry[4], str):
                previous[rel] = entry[4]
            h = file_sha256(p)
            stamp[rel] = [*sig, h]
            changed = True
        hashes[rel] = h
    if changed:
        try:
            if elsewhere:
                stamp_path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=".tmp-stamp-", dir=stamp_path.parent)
            with os.fdopen(fd, "w") as fh:
                json.dump(stamp, fh, separators=(",", ":"))
            os.replace(tmp, stamp_path)
        except OSError:  # a read-only copy of the data: verify every time, store nothing
            Path(locals().get("tmp", stamp_path.parent / ".none")).unlink(missing_ok=True)
    return hashes, previous


def arrays_sha256(arrays: Mapping[str, Any]) -> str:
    """The content checksum of a cache entry's arrays: sha256 over each array's name, dtype, shape and bytes, in
    name order (a rewrite of any value, shape or type changes it)."""
    import numpy as np

    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def forget(root: Path) -> None:
    """Drop the stamp file of ``root`` (the files were replaced)."""
    (Path(root) / STAMP_NAME).unlink(missing_ok=True)


_CODE: list[str] = []


def code_sha256() -> str:
    """The sha256 of topobench's own source (every ``.py`` file of the installed package, by relative path
    and content), once per process (~0.01 s). A run id hashes the resolved configuration only, so a finished
    run is skipped on resume even when the code that produced it has changed since; results record this hash
    so that such runs can be pointed out (``bench run`` does)."""
    if not _CODE:
        root = Path(__file__).resolve().parents[2]
        h = hashlib.sha256()
        for f in sorted(root.rglob("*.py")):
            h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
        _CODE.append(h.hexdigest())
    return _CODE[0]
