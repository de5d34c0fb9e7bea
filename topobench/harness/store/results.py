"""The run-result store (DESIGN §3.3): one directory per run, written atomically, validated on read."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import stat
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from topobench.harness.errors import UserError
from topobench.harness.host.config import config_hash

__all__ = ["SCHEMA_VERSION", "RunResult", "run_id", "write_result", "read_result", "iter_results", "pack_result",
           "publish_result", "read_frames", "FRAME_COLUMNS",
           "RUN_FIELDS", "METRIC_KEYS"]

SCHEMA_VERSION = 1
RUN_FIELDS = ("method", "descriptor", "ff3d", "dataset", "query", "seed", "config", "config_hash")
METRIC_KEYS = ("ep_mean", "ep_median", "ep_p90", "eth_mean", "eth_median", "eth_p90", "auc", "map_size_mib",
               "n_frames")


def _slug(text: Any) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "-", str(text)).strip("-") or "none"


#: The readable part of a run id is cut to this many characters (the hash after it identifies the run), so that
#: long names still give a directory name that fits every file system (255 bytes)
MAX_PREFIX = 160


def run_id(run: Mapping[str, Any]) -> str:
    """Readable prefix (at most :data:`MAX_PREFIX` characters) + content hash of the resolved run configuration."""
    prefix = "_".join(_slug(run.get(k)) for k in ("method", "descriptor", "ff3d", "dataset", "query"))
    seed = run.get("seed")
    prefix = prefix[:MAX_PREFIX] + (f"_s{seed}" if seed is not None else "_det")
    return f"{prefix}_{run['config_hash']}"


@dataclass
class RunResult:
    """A stored run (evo-style result object): metadata, metrics, timings, provenance and the frames table."""

    run: dict[str, Any]
    metrics: dict[str, Any]
    timing: dict[str, float]
    provenance: dict[str, Any]
    status: str = "ok"
    notes: list[str] = field(default_factory=list)
    path: Path | None = None
    _frames: pd.DataFrame | None = None

    @property
    def run_id(self) -> str:
        return run_id(self.run)

    @property
    def frames(self) -> pd.DataFrame:
        """The per-frame table, validated: readable CSV with the numeric columns every reader uses (any other
        file is a :class:`UserError` naming it)."""
        if self._frames is None:
            if self.path is None or not (self.path / "frames.csv").exists():
                raise UserError(f"run {self.run_id} has no frames.csv")
            self._frames = read_frames(self.path / "frames.csv")
        return self._frames

    def to_json(self) -> dict[str, Any]:
        return {"schema": SCHEMA_VERSION, "run": self.run, "metrics": self.metrics, "timing": self.timing,
                "provenance": self.provenance, "status": self.status, "notes": self.notes}

    def flat(self) -> dict[str, Any]:
        """One flat row: run fields, config keys as ``config.<section>.<key>``, metrics, ``timing.*``."""
        from topobench.harness.host.config import flatten

        row = {k: self.run.get(k) for k in RUN_FIELDS if k != "config"}
        row.update({f"config.{k}": v for k, v in flatten(self.run.get("config", {})).items()})
        row.update(self.metrics)
        row.update({f"timing.{k}": v for k, v in self.timing.items()})
        row["status"] = self.status
        row["run_id"] = self.run_id
        return row


def _publish(out_dir: Path, name: str, fill) -> Path:
    """Create ``out_dir/name/`` atomically: ``fill(tmpdir)`` writes a temporary sibling, a rename publishes it.
    A failure (a crash, a full disk) removes the temporary directory and leaves any previous entry intact."""
    out_dir = Path(out_dir)
    final = out_dir / name
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{name}-", dir=out_dir))
    except OSError as exc:
        raise UserError(f"cannot write the result {name} into {out_dir}: {exc.strerror or exc}") from exc
    try:
        fill(tmp)
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise UserError(f"cannot write the result {name} into {out_dir}: {exc.strerror or exc}; nothing was "
                        "written (free some space or choose another --out, then rerun: finished runs are kept)"
                        ) from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def write_result(out_dir: Path, result: RunResult, frames: pd.DataFrame,
                 extra_files: Mapping[str, Path] | None = None) -> Path:
    """Write ``out_dir/<run_id>/`` atomically: a temporary sibling directory, then a rename.

    A crash (or a full disk: :class:`UserError` naming the cause) leaves at most a ``.tmp-*`` directory,
    never a finished-looking partial run.
    """

    def fill(tmp: Path) -> None:
        frames.to_csv(tmp / "frames.csv", index=False)
        for name, src in (extra_files or {}).items():
            shutil.copy2(src, tmp / name)
        with open(tmp / "result.json", "w") as fh:
            json.dump(result.to_json(), fh, indent=1, default=_json_default)
            fh.flush()
            os.fsync(fh.fileno())

    final = _publish(Path(out_dir), result.run_id, fill)
    result.path = final
    result._frames = frames
    return final


def pack_result(path: Path) -> dict[str, bytes]:
    """The files of a result directory as bytes (to ship a result from a remote worker to the driver)."""
    return {p.name: p.read_bytes() for p in sorted(Path(path).iterdir()) if p.is_file()}


def publish_result(out_dir: Path, name: str, files: Mapping[str, bytes]) -> RunResult:
    """Write a packed result (:func:`pack_result`) as ``out_dir/name/``, atomically like :func:`write_result`."""

    def fill(tmp: Path) -> None:
        for fname, data in files.items():
            (tmp / fname).write_bytes(data)

    return read_result(_publish(Path(out_dir), name, fill))


def _json_default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")


FRAME_COLUMNS = ("index", "x", "y", "yaw", "gt_x", "gt_y", "gt_yaw", "e_p", "e_theta_deg")


def _regular(file: Path, limit: int | None = None) -> None:
    """:class:`UserError` unless ``file`` is a regular file (a FIFO or ``/dev/zero`` would hang the reader) of at
    most ``limit`` bytes; a missing file passes (its reader names it)."""
    try:
        st = os.stat(file)
    except OSError:
        return
    if not stat.S_ISREG(st.st_mode):
        raise UserError(f"cannot read {file}: not a regular file")
    if limit is not None and st.st_size > limit:
        raise UserError(f"cannot read {file}: {st.st_size} bytes, over the {limit >> 20} MiB a result file may have")


def read_frames(file: Path) -> pd.DataFrame:
    """Read a run's ``frames.csv``; a binary, truncated or malformed table is one :class:`UserError`."""
    _regular(file)
    try:
        df = pd.read_csv(file)
    except (OSError, ValueError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise UserError(f"cannot read {file}: {type(exc).__name__}: {' '.join(str(exc).split())[:160]}") from None
    for c in FRAME_COLUMNS:
        if c in df.columns and not pd.api.types.is_numeric_dtype(df[c]):
            raise UserError(f"{file}: malformed frames table, column {c!r} is not numeric")
    return df


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


#: The closed range of each stored metric (paper ``sec:experiments:metrics``: errors are distances and absolute
#: angles, the AUC a fraction); a value outside it is a malformed file. ``tolerance_*`` must also be above 0.
METRIC_RANGES = {**{k: (0.0, math.inf) for k in ("ep_mean", "ep_median", "ep_p90", "map_size_mib", "tolerance_r")},
                 **{k: (0.0, 180.0) for k in ("eth_mean", "eth_median", "eth_p90", "tolerance_delta")},
                 "auc": (0.0, 1.0), "n_frames": (0, 10**9), "fallback": (0, 10**9), "metric_failed": (0, 10**9)}
#: The counts among them (whole numbers)
COUNT_KEYS = ("n_frames", "fallback", "metric_failed")
#: No stored number (any metric, any timing, the seed) is larger than this in magnitude: a 400-digit integer
#: is a forged or corrupt file, and would overflow every float conversion of the readers
MAX_MAGNITUDE = 1e15


def _check_ranges(file: Path, data: dict[str, Any]) -> None:
    """Out-of-range values are malformed files: each metric within :data:`METRIC_RANGES` (finite where it has a
    range), counts whole, timings finite and not negative, nothing over :data:`MAX_MAGNITUDE`."""
    seed = data["run"]["seed"]
    if seed is not None and not 0 <= seed < 2**63:
        raise UserError(f"{file}: malformed result, run.seed is {_short(seed)}, expected an integer in [0, 2^63)")
    for section in ("metrics", "timing"):
        for k, v in data[section].items():
            if v is None:
                continue
            if (isinstance(v, int) or math.isfinite(v)) and abs(v) > MAX_MAGNITUDE:
                raise UserError(f"{file}: malformed result, {section}.{k} is {_short(v)}, out of any plausible range")
            lo, hi = METRIC_RANGES.get(k, (-math.inf, math.inf)) if section == "metrics" else (0.0, math.inf)
            if section == "timing" or k in METRIC_RANGES:
                if not math.isfinite(v) or not lo <= v <= hi or (k.startswith("tolerance") and v == 0):
                    raise UserError(f"{file}: malformed result, {section}.{k} is {_short(v)}, expected "
                                    f"{'a whole number' if k in COUNT_KEYS else 'a number'} in [{lo:g}, {hi:g}]"
                                    f"{' and above 0' if k.startswith('tolerance') else ''}")
                if k in COUNT_KEYS and not float(v).is_integer():
                    raise UserError(f"{file}: malformed result, {section}.{k} is {v!r}, expected a whole number")


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 24 else f"{text[:12]}…({len(text)} digits)"


def _check_types(file: Path, data: dict[str, Any]) -> None:
    """Wrong types and non-finite metrics are malformed files, named with the offending key."""
    run = data["run"]
    for k in ("method", "descriptor", "dataset", "query"):
        if not isinstance(run[k], str):
            raise UserError(f"{file}: malformed result, run.{k} is {type(run[k]).__name__}, expected a string")
    if run["ff3d"] is not None and not isinstance(run["ff3d"], str):
        raise UserError(f"{file}: malformed result, run.ff3d is {type(run['ff3d']).__name__}, expected a string")
    if run["seed"] is not None and (not isinstance(run["seed"], int) or isinstance(run["seed"], bool)):
        raise UserError(f"{file}: malformed result, run.seed is {run['seed']!r}, expected an integer or null")
    if not isinstance(run["config"], dict) or not isinstance(run["config_hash"], str):
        raise UserError(f"{file}: malformed result, run.config must be an object and run.config_hash a string")
    for k, v in data["metrics"].items():
        if v is None:
            continue
        if not _number(v):
            raise UserError(f"{file}: malformed result, metrics.{k} is {v!r}, expected a number")
        if k in METRIC_KEYS and not isinstance(v, int) and not math.isfinite(v):
            raise UserError(f"{file}: malformed result, metrics.{k} is {v!r}, expected a finite number")
    for k, v in data["timing"].items():
        if v is not None and not _number(v):
            raise UserError(f"{file}: malformed result, timing.{k} is {v!r}, expected a number")
    if not isinstance(data.get("status", "ok"), str) or not isinstance(data.get("notes", []), list):
        raise UserError(f"{file}: malformed result, status must be a string and notes a list")


#: A result.json is a few kB (its configuration and provenance); a larger one than this is refused unread
MAX_RESULT_BYTES = 64 << 20


class _DuplicateKey(ValueError):
    pass


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object whose keys are all different (json keeps the last of a repeated key without a word)."""
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKey(k)
        out[k] = v
    return out


def read_result(path: Path) -> RunResult:
    """Read and validate ``path/result.json`` (or a ``result.json`` path); errors are :class:`UserError`:
    unreadable, binary, too deeply nested, wrong types, non-finite metrics."""
    path = Path(path)
    file = path if path.name == "result.json" else path / "result.json"
    _regular(file, MAX_RESULT_BYTES)
    try:
        data = json.loads(file.read_bytes().decode("utf-8"), object_pairs_hook=_unique_keys)
    except FileNotFoundError:
        raise UserError(f"no result.json in {file.parent}") from None
    except IsADirectoryError:
        raise UserError(f"cannot read result file {file}: it is a directory") from None
    except UnicodeDecodeError:
        raise UserError(f"cannot read result file {file}: not UTF-8 text (a binary file?)") from None
    except RecursionError:
        raise UserError(f"cannot read result file {file}: nested too deeply to be a result") from None
    except _DuplicateKey as exc:
        raise UserError(f"cannot read result file {file}: the key {str(exc)[:40]!r} appears twice in one object "
                        "(which value is meant?)") from None
    except (OSError, ValueError) as exc:
        raise UserError(f"cannot read result file {file}: {' '.join(str(exc).split())[:160]}") from None
    if not isinstance(data, dict) or data.get("schema") != SCHEMA_VERSION:
        got = data.get("schema") if isinstance(data, dict) else None
        raise UserError(f"{file}: unsupported result schema {got!r} (this topobench reads schema {SCHEMA_VERSION})")
    for key in ("run", "metrics", "timing", "provenance"):
        if not isinstance(data.get(key), dict):
            raise UserError(f"{file}: malformed result, missing the {key!r} object")
    missing = [k for k in RUN_FIELDS if k not in data["run"]]
    if missing:
        raise UserError(f"{file}: malformed result, run lacks {', '.join(missing)}")
    _check_types(file, data)
    _check_ranges(file, data)
    return RunResult(data["run"], data["metrics"], data["timing"], data["provenance"],
                     data.get("status", "ok"), list(data.get("notes", [])), file.parent)


def iter_results(*roots: Path) -> Iterator[RunResult]:
    """Every run under the given result directories (a run directory itself is accepted too)."""
    for root in roots:
        root = Path(root)
        if not root.exists():
            raise UserError(f"results directory {root} does not exist")
        if root.is_file():
            if root.name == "result.json":
                yield read_result(root)
                continue
            raise UserError(f"{root} is a file; give a results directory, a run directory or a result.json")
        if (root / "result.json").exists():
            yield read_result(root)
            continue
        try:
            children = sorted(root.iterdir())
        except OSError as exc:
            raise UserError(f"cannot read the results directory {root}: {exc.strerror or exc}") from None
        for child in children:
            if child.is_dir() and not child.name.startswith(".") and (child / "result.json").exists():
                yield read_result(child)


def find_existing(out_dir: Path, run: Mapping[str, Any]) -> Path | None:
    """The finished result directory of this exact run configuration, if any (resume)."""
    path = Path(out_dir) / run_id(run)
    return path if (path / "result.json").exists() else None


def make_run(method: str, descriptor: str, ff3d: str | None, dataset: str, query: str, seed: int | None,
             config: Mapping[str, Any]) -> dict[str, Any]:
    run = {"method": method, "descriptor": descriptor, "ff3d": ff3d, "dataset": dataset, "query": query,
           "seed": seed, "config": dict(config)}
    run["config_hash"] = config_hash({k: v for k, v in run.items()})
    return run
