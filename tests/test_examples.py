"""Every experiment file in ``examples/`` runs, in the reduced form its own ``# reduced:`` line documents
(fewer seeds, one query, a small world: flags that override the file), and names its full form on its
``# run:`` line."""

from __future__ import annotations

import shlex
import tomllib
from pathlib import Path

import pytest

from tests.conftest import ROOT, run_bench

EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))


def _line(path: Path, tag: str) -> list[str]:
    lines = [ln.split(":", 1)[1] for ln in path.read_text().splitlines() if ln.startswith(f"# {tag}:")]
    assert len(lines) == 1, f"{path.name}: one '# {tag}:' line expected"
    argv = shlex.split(lines[0])
    assert argv[0] == "bench" and "--config" in argv and argv[argv.index("--config") + 1] == f"examples/{path.name}"
    return argv[1:]


def test_there_is_a_file_per_experiment_of_the_paper():
    names = {p.stem for p in EXAMPLES}
    assert {"main-table", "paper-overall", "aliasing"} | {f"ablation-{s}" for s in
                                                          ("alpha", "particles", "diversity", "descriptor",
                                                           "ff3d")} <= names
    for p in EXAMPLES:
        tomllib.loads(p.read_text())
        _line(p, "run")


@pytest.mark.slow
@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_each_example_runs_in_its_reduced_form(path, tmp_path):
    argv = [str(ROOT / a) if a.startswith("examples/") else a for a in _line(path, "reduced")]
    out = tmp_path / "out"
    proc = run_bench(*argv, "--out", out, cwd=tmp_path, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (out / "experiment.toml").exists(), "the resolved experiment is stored beside the results"
    stored = tomllib.loads((out / "experiment.toml").read_text())
    assert stored["seeds"] == [0]
    assert not (tmp_path / "results").exists()     # --out overrides the file's out
