"""Content-keyed artifact caches (DESIGN §7).

An entry lives at ``<root>/<kind>/<key[:2]>/<key>.npz`` (arrays) or ``.../<key>/`` (directories). The key is
stored inside each entry and verified on read; a corrupt or mismatching entry is dropped and recomputed.
Writes go to a unique temporary name and are published with an atomic rename, so concurrent writers of
the same key (several processes) never corrupt each other: the last rename wins with identical content.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Cache", "default_cache_dir", "hash_bytes", "hash_file", "key_of"]


def default_cache_dir() -> Path:
    env = os.environ.get("TOPOBENCH_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "topobench"


def hash_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def hash_file(path: str | os.PathLike[str]) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def key_of(*parts: Any) -> str:
    """Content key of JSON-serialisable parts (fingerprints, configs, input hashes)."""
    blob = json.dumps(parts, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


class Cache:
    """A content-keyed store. ``enabled=False`` (``--no-cache``) computes everything and stores nothing;
    ``overwrite=True`` (``--overwrite``) recomputes and replaces existing entries."""

    def __init__(self, root: Path | None = None, *, enabled: bool = True, overwrite: bool = False) -> None:
        self.root = Path(root) if root is not None else default_cache_dir()
        self.enabled = enabled
        self.overwrite = overwrite
        self.hits = 0
        self.misses = 0

    def _path(self, kind: str, key: str, suffix: str = ".npz") -> Path:
        return self.root / kind / key[:2] / f"{key}{suffix}"

    # ------------------------------------------------------------------------------------------ arrays
    def get_arrays(self, kind: str, key: str) -> dict[str, np.ndarray] | None:
        if not self.enabled or self.overwrite:
            return None
        path = self._path(kind, key)
        if not path.exists():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                if str(data["__key__"]) != key:
                    raise ValueError("key mismatch")
                out = {k: data[k] for k in data.files if k != "__key__"}
        except Exception:  # noqa: BLE001 - corrupt entry: drop it and recompute
            path.unlink(missing_ok=True)
            return None
        self.hits += 1
        return out

    def put_arrays(self, kind: str, key: str, arrays: dict[str, np.ndarray]) -> None:
        if not self.enabled:
            return
        path = self._path(kind, key)
        path.parent.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()
        np.savez(buf, __key__=np.array(key), **arrays)
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(buf.getvalue())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def arrays(self, kind: str, key: str, compute: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        """Get the entry or compute, store and return it."""
        hit = self.get_arrays(kind, key)
        if hit is not None:
            return hit
        self.misses += 1
        value = compute()
        self.put_arrays(kind, key, value)
        return value

    # ------------------------------------------------------------------------------------- directories
    def get_dir(self, kind: str, key: str) -> Path | None:
        if not self.enabled or self.overwrite:
            return None
        path = self._path(kind, key, "")
        marker = path / ".key"
        if not marker.exists():
            return None
        if marker.read_text() != key:
            shutil.rmtree(path, ignore_errors=True)
            return None
        self.hits += 1
        return path

    def put_dir(self, kind: str, key: str, fill: Callable[[Path], None]) -> Path:
        """Create a directory entry by calling ``fill(tmpdir)``, then publish it atomically."""
        path = self._path(kind, key, "")
        if not self.enabled:
            tmp = Path(tempfile.mkdtemp(prefix="topobench-nocache-"))
            fill(tmp)
            return tmp
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=path.parent))
        try:
            fill(tmp)
            (tmp / ".key").write_text(key)
            if path.exists():
                shutil.rmtree(path, ignore_errors=True)
            try:
                os.replace(tmp, path)
            except OSError:  # another process published the same key first: keep theirs
                shutil.rmtree(tmp, ignore_errors=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self.misses += 1
        return path

    def info(self) -> dict[str, dict[str, int]]:
        out: dict[str, dict[str, int]] = {}
        if not self.root.exists():
            return out
        for kind in sorted(p for p in self.root.iterdir() if p.is_dir()):
            n, size = 0, 0
            for r, _, files in os.walk(kind):
                for f in files:
                    if f.endswith(".npz") or f == ".key":
                        n += 1
                    size += os.path.getsize(os.path.join(r, f))
            out[kind.name] = {"entries": n, "bytes": size}
        return out

    def clear(self, kind: str | None = None) -> None:
        target = self.root / kind if kind else self.root
        shutil.rmtree(target, ignore_errors=True)
