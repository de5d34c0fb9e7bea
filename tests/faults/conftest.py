"""Shared pieces of the fault-injection suite: one small generated world (64×48 images, 12 % of the route) and
one finished run on it, made once per session; helpers that run ``bench`` and check its one-line errors."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from tests.conftest import run_bench

#: the small world every case reuses (the world is generated once into the session cache)
SMALL = ["--set", "dataset.route_fraction=0.12", "--set", "dataset.width=64", "--set", "dataset.height=48"]
#: one fast run on it: vpr-ff3d is deterministic and builds its map in about a second
FAST_RUN = ["run", "--method", "vpr-ff3d", "--query", "night", "--seeds", "0", "--workers", "1", *SMALL]


class Proc:
    """``main()``'s outcome in the shape of a CompletedProcess (the in-process cases are fast)."""

    def __init__(self, rc: int, out: str, err: str) -> None:
        self.returncode, self.stdout, self.stderr = rc, out, err


@pytest.fixture
def bench(tmp_path, monkeypatch, capsys):
    """``bench`` in this process, in an empty working directory with an empty cache (a rejected command must
    leave both empty: no world generated, nothing written)."""
    from topobench.cli import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("TOPOBENCH_CACHE", str(tmp_path / "cache"))

    def call(*args) -> Proc:
        rc = main([str(a) for a in args])
        cap = capsys.readouterr()
        return Proc(rc, cap.out, cap.err)

    return call


def one_line_error(proc, rc: int = 2, contains: str | tuple[str, ...] = ()) -> str:
    """Assert exit code ``rc``, no traceback anywhere, and exactly one ``bench: error:`` line on stderr;
    returns that line."""
    err = proc.stderr
    assert proc.returncode == rc, (proc.returncode, err[-3000:])
    assert "Traceback" not in err and "Traceback" not in proc.stdout, err[-3000:]
    lines = [ln for ln in err.splitlines() if ln.startswith("bench: ")]
    assert len(lines) == 1, err[-3000:]
    for c in (contains,) if isinstance(contains, str) else contains:
        assert c in lines[0], lines[0]
    return lines[0]


def no_traceback(proc) -> None:
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout, proc.stderr[-3000:]


@pytest.fixture(scope="session")
def cache_root() -> Path:
    """The session cache (tests/conftest.py points TOPOBENCH_CACHE at it)."""
    return Path(os.environ["TOPOBENCH_CACHE"])


@pytest.fixture(scope="session")
def world(cache_root) -> Path:
    """The small world's directory, generated once (and its baseline run below)."""
    from topobench.datasets.synthetic.dataset import SyntheticDataset

    ds = SyntheticDataset(route_fraction=0.12, width=64, height=48)
    return ds.directory


@pytest.fixture(scope="session")
def baseline(world, tmp_path_factory) -> Path:
    """One finished vpr-ff3d run on the small world (its caches warm for every later case)."""
    out = tmp_path_factory.mktemp("faults-baseline") / "results"
    proc = run_bench(*FAST_RUN, "--out", out, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


@pytest.fixture
def private_world(world, tmp_path) -> Path:
    """A copy of the small world in a private root (``dataset.root``): tampering with it touches no other case."""
    root = tmp_path / "worlds"
    root.mkdir()
    shutil.copytree(world, root / world.name)
    return root


def result_of(out: Path) -> dict:
    runs = [p for p in Path(out).iterdir() if (p / "result.json").exists()]
    assert len(runs) == 1, runs
    return json.loads((runs[0] / "result.json").read_text())


def frames_of(out: Path):
    import pandas as pd

    runs = [p for p in Path(out).iterdir() if (p / "frames.csv").exists()]
    return pd.read_csv(runs[0] / "frames.csv")
