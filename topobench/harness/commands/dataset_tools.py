"""Dataset tools as library calls: ``check_dataset(...) -> DatasetCheck`` (``bench datasets check``) and
``preview_world(...)`` (``bench world preview``)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from topobench.harness.errors import UserError

__all__ = ["DatasetCheck", "check_dataset", "preview_world", "init_folder", "export_dataset", "EXPORT_FORMATS"]

#: what ``bench datasets export --to`` writes
EXPORT_FORMATS = ("folder",)


@dataclass
class DatasetCheck:
    """A dataset's layout as a run will read it: one row per sequence (name, role, frames, time span [s],
    trajectory length [m]), the adapter's notes, and every problem found (one line each)."""

    name: str
    tolerances: tuple[float, float]
    query_stride: int
    rows: list[tuple[str, str, int, str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    #: False when problems stop the dataset from loading at all (then :attr:`problems` lists each of them)
    loaded: bool = True


def _create(name: str, sets: Sequence[str], data_root: str | None = None) -> tuple[Any, Any]:
    """The registry entry ``name`` and its dataset with ``dataset.*`` overrides, its values checked."""
    from topobench.harness.host.config import parse_sets, resolve
    from topobench.harness.host.registry import get_registry
    from topobench.harness.host.validate import check_plugin_conf

    entry = get_registry().get("dataset", name)
    overrides = parse_sets(sets)
    if data_root:
        overrides["dataset.data_root"] = data_root
    _, plugin = resolve(overrides, {"dataset": entry.default_conf()})
    check_plugin_conf("dataset", entry.name, entry.load(), {**entry.default_conf(), **plugin["dataset"]})
    return entry, plugin["dataset"]


def check_dataset(name: str, sets: Sequence[str] = (), data_root: str | None = None) -> DatasetCheck:
    """Validate dataset ``name``'s layout: per sequence its role, frames, time span and trajectory length;
    every image decoded as a run does and its size checked; the adapter's skipped-data problems."""
    import numpy as np

    from topobench.harness.running.runner import bound_dataset

    entry, conf = _create(name, sets, data_root)
    try:
        ds = bound_dataset(entry, conf)
        preflight = getattr(ds, "preflight", None)
        blocking = preflight() if callable(preflight) else []
        if blocking:   # what stops it from loading, all at once, before any row is read
            return DatasetCheck(ds.name, (0.0, 0.0), 0, problems=blocking, loaded=False)
        roles = (("map", ds.map_sequences()), ("query", ds.query_sequences()))
    except UserError:
        raise
    except (ValueError, OSError, IndexError, KeyError, TypeError) as exc:  # a malformed file an adapter missed
        raise UserError(f"dataset {name}: cannot be loaded: {type(exc).__name__}: "
                        f"{' '.join(str(exc).split())[:200]}") from None
    image_problems = _check_images(ds, roles)
    out = DatasetCheck(ds.name, tuple(ds.tolerances), ds.query_stride, notes=list(getattr(ds, "notes", [])))
    for role, seqs in roles:
        for s in seqs:
            p = s.poses
            length = float(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1).sum()) if len(p) > 1 else 0.0
            span = s.frames[-1].timestamp - s.frames[0].timestamp if s.frames else 0.0
            out.rows.append((s.name, role, len(s), f"{span:.2f}", f"{length:.2f}"))
    out.problems = ([line for p in getattr(ds, "problems", {}).values() for line in p.lines()] + image_problems
                    + sequence_problems(roles))
    return out


def sequence_problems(roles) -> list[str]:
    """What no run can use, whatever the adapter: frames whose timestamp does not increase (duplicated or
    going back), and a query of fewer than 2 frames (its first frame initialises and is not evaluated)."""
    from topobench.harness.running.api import QUERY_TOO_SHORT

    out: list[str] = []
    for role, seqs in roles:
        for s in seqs:
            t = [f.timestamp for f in s.frames]
            bad = [k for k in range(1, len(t)) if not t[k] > t[k - 1]]
            if bad:
                out.append(f"{s.name}: {len(bad)} frame(s) with a duplicated or non-monotonic timestamp (e.g. frame "
                           f"{bad[0]}: {t[bad[0]]!r} after {t[bad[0] - 1]!r})")
            if role == "query" and len(s) < 2:
                out.append(f"{s.name}: {QUERY_TOO_SHORT.format(n=len(s))}")
    return out



def _check_images(ds, roles) -> list[str]:
    """Decode every image as a run will (``Frame.load_image``) and check its size: one size per dataset (its
    declared ``image_size`` when it has one, else the most common); undecodable or differently sized images
    are problems, one line per sequence and kind."""
    from collections import Counter

    want = getattr(ds, "image_size", None)
    sizes: dict[str, dict] = {}
    out: list[str] = []
    for _, seqs in roles:
        for s in seqs:
            per: dict = {}
            bad: list[str] = []
            for f in s.frames:
                try:
                    img = f.load_image()
                    per[f.image_path] = (int(img.shape[1]), int(img.shape[0]))
                except Exception as exc:  # noqa: BLE001 - any undecodable file is a reported problem
                    bad.append(f"{Path(f.image_path).name} ({type(exc).__name__})")
            if bad:
                out.append(f"{s.name}: {len(bad)} image(s) cannot be decoded (e.g. {bad[0]})")
            sizes[s.name] = per
    counts = Counter(v for per in sizes.values() for v in per.values())
    if want is None and counts:
        want = counts.most_common(1)[0][0]
    for name, per in sizes.items():
        wrong = [(p, v) for p, v in per.items() if v != tuple(want)]
        if wrong:
            p, v = wrong[0]
            out.append(f"{name}: {len(wrong)} image(s) not {want[0]}×{want[1]} (e.g. {Path(p).name}: {v[0]}×{v[1]})")
    return out


def preview_world(dataset: str, output: str | os.PathLike[str], sets: Sequence[str] = ()) -> Path:
    """A synthetic world's top-down map, traversals and sample images as one PNG at ``output``."""
    from topobench.harness.host.validate import output_file
    from topobench.harness.running.runner import bound_dataset

    out = output_file(Path(output))
    entry, conf = _create(dataset, sets)
    try:
        ds = bound_dataset(entry, conf)
    except ValueError as exc:
        raise UserError(f"--dataset {dataset}: {exc}") from None
    if not callable(getattr(ds, "preview", None)):
        raise UserError(f"dataset {dataset!r} is not a synthetic world")
    return ds.preview(out)


def init_folder(directory: str | os.PathLike[str]) -> Path:
    """``bench datasets init DIR``: a commented ``dataset.toml`` template of the folder layout in ``DIR`` (new
    or empty: an existing dataset.toml is never replaced). Returns the file."""
    from topobench.harness.host.registry import get_registry

    template = get_registry().get("dataset", "folder").load().template
    d = Path(directory)
    path = d / "dataset.toml"
    if path.exists():
        raise UserError(f"datasets init: {path} exists; not replaced")
    if d.exists() and not d.is_dir():
        raise UserError(f"datasets init: {d} is not a directory")
    d.mkdir(parents=True, exist_ok=True)
    path.write_text(template.replace("THIS_DIRECTORY", str(d)))
    return path


def export_dataset(name: str, directory: str | os.PathLike[str], to: str = "folder", sets: Sequence[str] = (),
                   data_root: str | None = None, line=None) -> Path:
    """``bench datasets export``: dataset ``name`` (with its ``dataset.*`` overrides) as it is read for a run,
    written in the ``folder`` layout at ``directory`` (:func:`topobench.datasets.folder.write_folder`)."""
    import sys

    from topobench.harness.host.registry import get_registry
    from topobench.harness.running.runner import bound_dataset

    if to not in EXPORT_FORMATS:
        raise UserError(f"datasets export --to {to!r}: expected one of {', '.join(EXPORT_FORMATS)}")
    write = get_registry().get("dataset", to).load().export
    entry, conf = _create(name, sets, data_root)
    try:
        ds = bound_dataset(entry, conf)
        source = {"dataset": entry.name, **{f"dataset.{k}": v for k, v in conf.items() if v not in (None, "")}}
        return write(ds, directory, source=source, line=line or (lambda text: print(text, file=sys.stderr)))
    except (ValueError, OSError) as exc:
        raise UserError(f"datasets export --dataset {name}: {type(exc).__name__}: {exc}") from None
