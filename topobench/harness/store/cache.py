"""Content-keyed artifact caches (DESIGN §7).

An entry lives at ``<root>/<kind>/<key[:2]>/<key>.npz`` (arrays) or ``.../<key>/`` (directories). The key is
stored inside each entry and verified on read, with a content checksum (arrays: ``__sha256__`` over their names,
dtypes, shapes and bytes, checked once per process per entry; directories: each file's size and sha256); a
corrupt or mismatching entry is dropped and recomputed. The root is marked when first written
(:mod:`~topobench.harness.store.ownership`: ``clear`` deletes only what the cache wrote). Writes go to a unique
temporary name and are published with an atomic rename, so concurrent writers of the same key (several
processes) never corrupt each other: the last rename wins with identical content.
"""

from __future__ import annotations

import atexit
import hashlib
import io
import json
import math
import os
import re
import shutil
import stat
import struct
import sys
import tempfile
import zlib
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from topobench import hashing
from topobench.harness.specs import ArtifactStore, default_cache_dir, key_of  # noqa: F401 - re-exported
from topobench.harness.store import integrity, ownership
from topobench.harness.store.integrity import hash_file  # noqa: F401 - re-exported (the cache's historical name)

__all__ = ["Cache", "default_cache_dir", "hash_bytes", "hash_file", "key_of", "KNOWN_KINDS", "FILES_NAME", "MARKER"]

MARKER = ownership.MARKER

#: The kinds of entries topobench itself stores (``bench cache clear --kind`` accepts these and any other
#: kind a plugin has created under the cache root).
KNOWN_KINDS = ("descriptors", "descriptor_fit", "ff3d", "maps", "worlds")
#: Inside a directory entry: every file's size and sha256, verified on read.
FILES_NAME = ".files.json"
#: Prefix of the directories of ``--no-cache`` builds in $TMPDIR; the creating process id follows, so that
#: the next start can remove those of processes that died.
NOCACHE_PREFIX = "topobench-nocache-"
_NOCACHE_DIRS: list[Path] = []
_REPORTED: set[tuple[str, str]] = set()
#: path → stat signature of the array entries whose checksum this process verified
_VERIFIED: dict[str, tuple] = {}


def _unchecked(kind: str) -> None:
    """Say once per process and kind that entries without a content checksum are recomputed (an older
    topobench wrote them, or someone rewrote them without it: either way they cannot be trusted)."""
    if (kind, "") not in _REPORTED:
        _REPORTED.add((kind, ""))
        print(f"warning: cache: recomputing {kind} entries stored without a content checksum (written by an "
              "older topobench, or rewritten)", file=sys.stderr)


def _remove_nocache_dirs() -> None:
    while _NOCACHE_DIRS:
        shutil.rmtree(_NOCACHE_DIRS.pop(), ignore_errors=True)


atexit.register(_remove_nocache_dirs)


def sweep_nocache_dirs() -> list[Path]:
    """Remove ``--no-cache`` build directories in $TMPDIR whose process is gone (killed before its exit
    handler ran); returns what was removed."""
    removed = []
    try:
        entries = list(Path(tempfile.gettempdir()).glob(NOCACHE_PREFIX + "*"))
    except OSError:
        return removed
    for p in entries:
        pid_text = p.name[len(NOCACHE_PREFIX):].split("-", 1)[0]
        if not pid_text.isdigit():
            continue
        try:
            os.kill(int(pid_text), 0)
            continue  # alive
        except ProcessLookupError:
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
        except OSError:  # alive, another user's
            continue
    return removed


def _looks_like_kind(path: Path) -> bool:
    """A directory laid out as a cache kind: its children are the two-hex-digit shards of the keys."""
    try:
        return all(c.is_dir() and len(c.name) == 2 and all(ch in "0123456789abcdef" for ch in c.name)
                   for c in path.iterdir())
    except OSError:
        return False


def _files_of(root: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    for r, _, files in os.walk(root):
        for f in files:
            p = Path(r) / f
            rel = p.relative_to(root).as_posix()
            if rel in (".key", FILES_NAME) or rel.startswith(".sha256-stamp"):
                continue
            out[rel] = [p.stat().st_size, hash_file(p)]
    return out


def hash_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


_NPY_HEADER = re.compile(r"^\{'descr': '([<>|=][A-Za-z]\d*)', 'fortran_order': False, 'shape': \(([\d, ]*)\), \}\s*$")


_HEADERS: dict[bytes, tuple[np.dtype, tuple[int, ...]] | None] = {}


def _npy_header(header: bytes) -> tuple[np.dtype, tuple[int, ...]] | None:
    """(dtype, shape) of an ``.npy`` header in the plain layout ``np.save`` writes, else None; memoised (the
    FF3D cache's entries repeat a handful of headers)."""
    if header in _HEADERS:
        return _HEADERS[header]
    m = _NPY_HEADER.match(header.decode("latin1"))
    parsed = None
    if m is not None:
        dtype = np.dtype(m.group(1))
        if not dtype.hasobject:
            parsed = dtype, tuple(int(v) for v in m.group(2).replace(" ", "").split(",") if v)
    if len(_HEADERS) > 4096:
        _HEADERS.clear()
    _HEADERS[header] = parsed
    return parsed


def _read_npz(blob: bytes) -> dict[str, np.ndarray] | None:
    """The arrays of an ``np.savez`` archive (stored, not compressed; CRC-checked), read without ``zipfile`` and
    ``ast`` (an FF3D cache hit per frame: 0.26 → ~0.03 ms). Anything else in the archive (compression, a data
    descriptor, a Fortran-order or object array, another header layout) returns None: numpy's reader then
    decides. A failed CRC raises ``ValueError`` (a corrupt entry)."""
    out: dict[str, np.ndarray] = {}
    pos, n = 0, len(blob)
    while pos + 30 <= n and blob[pos:pos + 4] == b"PK\x03\x04":
        _, flag, comp, _, _, crc, csize, _, nlen, elen = struct.unpack_from("<HHHHHIIIHH", blob, pos + 4)
        if comp != 0 or flag & 0x08:
            return None
        name = blob[pos + 30:pos + 30 + nlen].decode()
        extra = blob[pos + 30 + nlen:pos + 30 + nlen + elen]
        if csize == 0xFFFFFFFF:            # the real sizes are in the zip64 extra field
            if len(extra) < 20 or struct.unpack_from("<H", extra, 0)[0] != 1:
                return None
            _, csize = struct.unpack_from("<QQ", extra, 4)
        start = pos + 30 + nlen + elen
        data = blob[start:start + csize]
        if len(data) != csize or zlib.crc32(data) & 0xFFFFFFFF != crc:
            raise ValueError(f"{name}: CRC or size mismatch")
        if not name.endswith(".npy") or data[:6] != b"\x93NUMPY" or data[6] not in (1, 2, 3):
            return None
        off = 10 if data[6] == 1 else 12
        hl = struct.unpack_from("<H" if data[6] == 1 else "<I", data, 8)[0]
        parsed = _npy_header(data[off:off + hl])
        if parsed is None:
            return None
        dtype, shape = parsed
        arr = np.frombuffer(data, dtype, offset=off + hl, count=math.prod(shape)).reshape(shape)
        out[name[:-4]] = arr.copy()       # writable, as np.load's
        pos = start + csize
    return out if out and blob[pos:pos + 4] == b"PK\x01\x02" else None


def _check_inflated_size(blob: bytes) -> None:
    """``ValueError`` when an archive's members declare more than ``2 × its size + 1 MiB`` uncompressed: the cache
    writes stored (uncompressed) archives, so that is a foreign entry, and possibly a zip bomb."""
    import zipfile

    with zipfile.ZipFile(io.BytesIO(blob)) as z:
        declared = sum(i.file_size for i in z.infolist())
    if declared > 2 * len(blob) + 2**20:
        raise ValueError(f"declares {declared} bytes uncompressed in {len(blob)}")


class Cache(ArtifactStore):
    """A content-keyed store. ``enabled=False`` (``--no-cache``) computes everything and stores nothing;
    ``overwrite=True`` (``--overwrite``) recomputes and replaces existing entries. As the
    :class:`~topobench.harness.specs.ArtifactStore` of a run's plugin context it also holds what plugins
    generate (the synthetic worlds, under ``worlds/``), whatever ``enabled`` and ``overwrite`` say."""

    def __init__(self, root: Path | None = None, *, enabled: bool = True, overwrite: bool = False) -> None:
        self.root = Path(root) if root is not None else default_cache_dir()
        self.enabled = enabled
        self.overwrite = overwrite
        self.hits = 0
        self.kept: list[Path] = []
        self.misses = 0

    def directory(self, kind: str) -> Path:
        """The directory of the entries of ``kind`` (not created); the root is marked as a cache and the kind
        listed as the cache's own (:func:`~topobench.harness.store.ownership.mark`)."""
        ownership.mark(self.root, kind)
        return self.root / kind

    def verified_hashes(self, directory: Path, files: Iterable[str]) -> tuple[dict[str, str], dict[str, str]]:
        """:func:`~topobench.harness.store.integrity.verified_hashes`: each file's sha256, reused from the
        directory's stamp file while its stat signature holds, and the hashes of the previous check of the files
        that changed since."""
        return integrity.verified_hashes(directory, files)

    def forget(self, directory: Path) -> None:
        """Drop the stamp file of ``directory`` (its files were removed or replaced)."""
        integrity.forget(directory)

    def _path(self, kind: str, key: str, suffix: str = ".npz") -> Path:
        return Path(self._path_str(kind, key, suffix))

    def _path_str(self, kind: str, key: str, suffix: str = ".npz") -> str:
        """:meth:`_path` as a string (no pathlib on an FF3D cache hit, one per frame)."""
        return os.path.join(os.fspath(self.root), kind, key[:2], f"{key}{suffix}")

    # ------------------------------------------------------------------------------------------ arrays
    def get_arrays(self, kind: str, key: str) -> dict[str, np.ndarray] | None:
        if not self.enabled or self.overwrite:
            return None
        path = self._path_str(kind, key)
        try:   # non-blocking: a FIFO in an entry's place must not hang the run
            with open(os.open(path, os.O_RDONLY | os.O_NONBLOCK), "rb", buffering=0) as fh:
                st = os.fstat(fh.fileno())
                blob = fh.readall() if stat.S_ISREG(st.st_mode) else None
        except OSError:
            return None
        sig = hashing.stat_signature(st)
        try:
            if blob is None:
                raise ValueError("not a regular file")
            out = _read_npz(blob)
            if out is None:    # not the plain layout np.savez writes: numpy's reader, sizes checked first
                _check_inflated_size(blob)
                with np.load(io.BytesIO(blob), allow_pickle=False) as data:
                    out = {k: data[k] for k in data.files}
            if str(out.get("__key__", "")) != key:
                raise ValueError("key mismatch")
            want = str(out.pop("__sha256__", ""))
            if _VERIFIED.get(path) != sig:   # once per process per entry (while its file is unchanged)
                if not want:
                    Path(path).unlink(missing_ok=True)
                    _unchecked(kind)
                    return None
                if integrity.arrays_sha256(out) != want:
                    raise ValueError("content checksum mismatch: rewritten under its key")
                _VERIFIED[path] = sig
            del out["__key__"]
        except Exception as exc:  # noqa: BLE001 - corrupt entry: drop it and recompute
            Path(path).unlink(missing_ok=True)
            self.report(kind, key, f"{type(exc).__name__}: {exc}")
            return None
        self.hits += 1
        return out

    def put_arrays(self, kind: str, key: str, arrays: dict[str, np.ndarray]) -> None:
        if not self.enabled:
            return
        path = self._path(kind, key)
        ownership.mark(self.root)
        path.parent.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()
        stored = {"__key__": np.array(key), **arrays}
        np.savez(buf, __sha256__=np.array(integrity.arrays_sha256(stored)), **stored)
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
    @staticmethod
    def report(kind: str, key: str, reason: str) -> None:
        """Say once per process that a corrupt entry was dropped (it is recomputed)."""
        if (kind, key) in _REPORTED:
            return
        _REPORTED.add((kind, key))
        reason = " ".join(str(reason).split())[:160]
        print(f"warning: cache: dropped a corrupt {kind} entry {key[:16]} ({reason}); recomputing it",
              file=sys.stderr)

    def drop_dir(self, kind: str, key: str, reason: str) -> None:
        """Remove a directory entry found corrupt by its reader (e.g. a map that does not load)."""
        path = self._path(kind, key, "")
        if path.exists():
            shutil.rmtree(path, ignore_errors=True)
        self.report(kind, key, reason)

    def get_dir(self, kind: str, key: str) -> Path | None:
        """The entry's directory after checking its key and every file's size and sha256 (a stamp file makes
        later checks one ``stat`` per file); a corrupt entry is dropped, reported and ``None`` returned."""
        if not self.enabled or self.overwrite:
            return None
        path = self._path(kind, key, "")
        marker = path / ".key"
        if not marker.exists():
            return None
        problem = None
        try:
            if marker.read_text() != key:
                problem = "key mismatch"
            elif (path / FILES_NAME).exists():
                want = json.loads((path / FILES_NAME).read_text())
                got, _ = integrity.verified_hashes(path, list(want))
                for rel, (size, sha) in want.items():
                    if (path / rel).stat().st_size != size or got[rel] != sha:
                        problem = f"{rel} changed or truncated"
                        break
        except (OSError, ValueError, TypeError, KeyError, RecursionError) as exc:
            problem = f"{type(exc).__name__}: {exc}"
        if problem is not None:
            self.drop_dir(kind, key, problem)
            return None
        self.hits += 1
        return path

    def put_dir(self, kind: str, key: str, fill: Callable[[Path], None]) -> Path:
        """Create a directory entry by calling ``fill(tmpdir)``, then publish it atomically. With the cache
        disabled the directory is temporary: removed at exit (or, after a kill, by the next start)."""
        path = self._path(kind, key, "")
        if not self.enabled:
            tmp = Path(tempfile.mkdtemp(prefix=f"{NOCACHE_PREFIX}{os.getpid()}-"))
            _NOCACHE_DIRS.append(tmp)
            fill(tmp)
            return tmp
        ownership.mark(self.root)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=path.parent))
        try:
            fill(tmp)
            (tmp / FILES_NAME).write_text(json.dumps(_files_of(tmp)))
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

    @staticmethod
    def release(path: Path) -> None:
        """Remove a ``--no-cache`` build directory once its reader is done with it (cache entries stay)."""
        p = Path(path)
        if p in _NOCACHE_DIRS:
            _NOCACHE_DIRS.remove(p)
            shutil.rmtree(p, ignore_errors=True)

    def info(self) -> dict[str, dict[str, int]]:
        out: dict[str, dict[str, int]] = {}
        if not self.root.exists():
            return out
        if not self.root.is_dir():
            from topobench.harness.errors import UserError

            raise UserError(f"cache directory {self.root} is not a directory")
        try:
            kinds = sorted(p for p in self.root.iterdir() if p.is_dir())
        except OSError as exc:
            from topobench.harness.errors import UserError

            raise UserError(f"cannot read the cache directory {self.root}: {exc.strerror or exc}") from None
        for kind in kinds:
            n, size = 0, 0
            for r, _, files in os.walk(kind):
                for f in files:
                    if f.endswith(".npz") or f == ".key":
                        n += 1
                    try:
                        size += os.path.getsize(os.path.join(r, f))
                    except OSError:
                        pass
            out[kind.name] = {"entries": n, "bytes": size}
        return out

    def kinds(self) -> list[str]:
        """The kinds ``clear`` accepts: :data:`KNOWN_KINDS` and the kinds present under the root."""
        present = []
        if self.root.is_dir():
            for p in self.root.iterdir():
                if p.is_dir() and not p.is_symlink() and not p.name.startswith(".") and _looks_like_kind(p):
                    present.append(p.name)
        return sorted(set(KNOWN_KINDS) | set(present))

    def clear(self, kind: str | None = None) -> Path:
        """Delete every entry the cache wrote (:mod:`~topobench.harness.store.ownership`), or those of one
        ``kind`` (a name from :meth:`kinds`, never a path); returns what was cleared, and keeps in ``kept`` the
        files found there that the cache did not write (left in place). An unmarked folder holding such files is
        refused (:class:`UserError`), nothing deleted."""
        from topobench.harness.errors import UserError

        if self.root.exists() and not self.root.is_dir():
            raise UserError(f"cache directory {self.root} is not a directory")
        if kind is not None:
            kinds = self.kinds()
            if kind not in kinds:
                import difflib

                close = difflib.get_close_matches(kind, kinds, n=2, cutoff=0.5)
                hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
                raise UserError(f"--kind {kind!r}: not a cache kind.{hint} Kinds: {', '.join(kinds)}.")
        self.kept = ownership.clear(self.root, kind)
        return self.root / kind if kind else self.root
