"""The sha256 of files, memoised per process by stat signature: the one place a file's content hash is
computed and remembered.

A leaf (standard library only), so that the science (:func:`topobench.localization.images.file_source` names a
lazy image by its file's hash) and the storage (:mod:`topobench.harness.store.integrity`, whose stamp files
carry the hashes across processes and fill this memo) share one memo without one importing the other; the
weights' checksums (:func:`topobench.plugins.weights.sha256_of`) use it too.
"""

from __future__ import annotations

import hashlib
import os

__all__ = ["hash_file", "file_sha256", "is_memoised", "stat_signature", "remember"]

_MEMO: dict[tuple[str, int, int, int, int], str] = {}


def hash_file(path: str | os.PathLike[str]) -> str:
    """The sha256 of a file's bytes (read in 1 MiB chunks)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def stat_signature(st: os.stat_result) -> tuple[int, int, int, int]:
    """(size, mtime, ctime, inode): what the memo and the stamp files key a file's hash on. Copying, truncating
    or rewriting a file changes its ctime, which no user-level tool can set back."""
    return st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino


def remember(path: str, signature: tuple[int, int, int, int] | list[int], sha256: str) -> None:
    """Record ``sha256`` as the hash of ``path`` at ``signature`` (a stamp file's entry still valid)."""
    _MEMO[(path, *signature)] = sha256   # type: ignore[index]


def is_memoised(path: str | os.PathLike[str]) -> bool:
    """Whether :func:`file_sha256` knows ``path`` at its current stat signature (costs one ``stat``)."""
    p = os.fspath(path)
    return (p, *stat_signature(os.stat(p))) in _MEMO


def file_sha256(path: str | os.PathLike[str]) -> str:
    """sha256 of a file, memoised within the process by (path, size, mtime, ctime, inode)."""
    p = os.fspath(path)
    k = (p, *stat_signature(os.stat(p)))
    h = _MEMO.get(k)
    if h is None:
        h = _MEMO[k] = hash_file(p)
    return h
