"""What in a cache root the cache wrote itself, so that ``bench cache clear`` deletes that and nothing else.

A cache root is *marked* by the file :data:`MARKER` when the cache first writes into it. An entry is the cache's
own when its name and place say so, kind by kind:

- ``<kind>/<xx>/<key>.npz`` (arrays; ``key`` 64 hex digits starting ``xx``) and ``<kind>/<xx>/<key>/`` holding a
  ``.key`` file that reads ``key`` (directories); ``.tmp-*`` leftovers of interrupted writes in such a shard;
- ``image_keys/<xx>/<16 hex>.json``, ``stamps/<32 hex>.json``, ``worlds/<family>-<16 hex>/`` (and their ``.tmp-*``);
- anything under a kind the marker lists (a plugin's, handed out by :meth:`Cache.directory`).

Anything else (a symlink included) is *foreign*. ``clear`` on a marked root deletes the own entries and keeps the
foreign ones; an unmarked root (a cache written before the marker existed, or any other folder) is adopted only
if it holds no foreign entry, else ``clear`` refuses in one line and deletes nothing.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

from topobench.harness.errors import UserError

__all__ = ["MARKER", "mark", "marked_kinds", "scan", "clear"]

MARKER = ".topobench-cache"
_HEX2 = re.compile(r"[0-9a-f]{2}")
_LAYOUTS = {"image_keys": re.compile(r"[0-9a-f]{16}\.json"), "stamps": re.compile(r"[0-9a-f]{32}\.json"),
            "worlds": re.compile(r"[a-z0-9]+-[0-9a-f]{16}")}
_MARKED: set[tuple[str, str | None]] = set()


def marked_kinds(root: Path) -> set[str] | None:
    """The plugin kinds the marker of ``root`` lists, or ``None`` when ``root`` is not marked."""
    try:
        data = json.loads((Path(root) / MARKER).read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError, RecursionError):
        return set()
    kinds = data.get("kinds", []) if isinstance(data, dict) else []
    return {k for k in kinds if isinstance(k, str)}


def mark(root: Path, kind: str | None = None) -> None:
    """Mark ``root`` as a cache (once per process), listing ``kind`` when given (a plugin's kind, whose whole
    directory is then the cache's). A root that cannot be written is left as it is."""
    if (os.fspath(root), kind) in _MARKED:
        return
    root = Path(root)
    try:
        kinds = marked_kinds(root)
        if kinds is None or (kind is not None and kind not in kinds):
            root.mkdir(parents=True, exist_ok=True)
            listed = sorted((kinds or set()) | ({kind} if kind else set()))
            tmp = root / f".tmp-marker-{os.getpid()}"
            tmp.write_text(json.dumps({"topobench cache": 1, "kinds": listed}))
            os.replace(tmp, root / MARKER)
    except OSError:
        return
    _MARKED.add((os.fspath(root), kind))


def _own_in_shard(shard: Path, child: os.DirEntry, layout: re.Pattern[str] | None) -> bool:
    name = child.name
    if name.startswith(".tmp-"):
        return True
    if layout is not None:
        return child.is_file(follow_symlinks=False) and layout.fullmatch(name) is not None
    if child.is_file(follow_symlinks=False):
        return re.fullmatch(r"[0-9a-f]{64}\.npz", name) is not None and name.startswith(shard.name)
    if child.is_dir(follow_symlinks=False) and re.fullmatch(r"[0-9a-f]{64}", name) and name.startswith(shard.name):
        try:
            return (Path(child.path) / ".key").read_text() == name
        except OSError:
            return False
    return False


def scan(root: Path, kind: str | None = None) -> tuple[list[Path], list[Path]]:
    """``(own, foreign)`` under ``root`` (or its ``kind``): the entries the cache wrote, to delete as units,
    and the paths it did not."""
    root = Path(root)
    plugin_kinds = marked_kinds(root) or set()
    own: list[Path] = []
    foreign: list[Path] = []
    try:
        tops = [e for e in os.scandir(root) if kind is None or e.name == kind]
    except FileNotFoundError:
        return own, foreign
    for top in sorted(tops, key=lambda e: e.name):
        if top.name == MARKER or top.name.startswith(".tmp-marker-"):
            continue
        if not top.is_dir(follow_symlinks=False):
            foreign.append(Path(top.path))
            continue
        if top.name in plugin_kinds:
            own.extend(Path(c.path) for c in os.scandir(top.path))
            continue
        for child in sorted(os.scandir(top.path), key=lambda e: e.name):
            flat = top.name in ("stamps", "worlds")
            if flat:
                ok = child.name.startswith(".tmp-") or (
                    _LAYOUTS[top.name].fullmatch(child.name) is not None
                    and (child.is_dir if top.name == "worlds" else child.is_file)(follow_symlinks=False))
                (own if ok else foreign).append(Path(child.path))
            elif child.is_dir(follow_symlinks=False) and _HEX2.fullmatch(child.name):
                for entry in os.scandir(child.path):
                    ok = _own_in_shard(Path(child.path), entry, _LAYOUTS.get(top.name))
                    (own if ok else foreign).append(Path(entry.path))
            else:
                foreign.append(Path(child.path))
    return own, foreign


def _files(paths: list[Path]) -> list[Path]:
    out = []
    for p in paths:
        out.extend([p] if p.is_symlink() or not p.is_dir() else [q for q in p.rglob("*") if not q.is_dir()] or [p])
    return out


def clear(root: Path, kind: str | None = None) -> list[Path]:
    """Delete the cache's own entries under ``root`` (or its ``kind``), then the shard and kind directories left
    empty; returns the foreign files kept. An unmarked root with a foreign entry is a :class:`UserError` (nothing
    is deleted); one without is adopted (marked) first."""
    root = Path(root)
    own, foreign = scan(root, kind)
    if marked_kinds(root) is None:
        if foreign:
            rel = _files(foreign[:1])[0].relative_to(root).as_posix()
            raise UserError(f"--cache-dir {root}: not a topobench cache (no {MARKER} marker, and {rel} is not a "
                            f"cache entry); nothing was deleted")
        if not own:
            return []
        _MARKED.discard((os.fspath(root), None))
        mark(root)
    for p in own:
        try:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
        except FileNotFoundError:
            continue
        except OSError as exc:
            raise UserError(f"cannot clear {p}: {exc.strerror or exc}") from None
    parents = {p.parent for p in own} | {p.parent.parent for p in own}
    for d in sorted((d for d in parents if d != root and root in d.parents), key=lambda d: -len(d.parts)):
        try:
            d.rmdir()          # a shard or kind directory, only once it is empty
        except OSError:
            pass
    return _files(foreign)
