"""README's "Your own data" worked example is real: its bash block runs as written (``bench`` is this
checkout's CLI) in an empty directory — export the synthetic world to ``folder``, check it, ``bench run
--config`` on it, ``bench leaderboard`` — and each step says what the README says it does."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

from tests.conftest import ROOT

MARK = "<!-- readme-own-data-example -->"


def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    assert MARK in text, "README lost its 'Your own data' example"
    m = re.search(re.escape(MARK) + r"\s*```bash\n(.*?)```", text, re.S)
    assert m is not None
    return m.group(1)


def test_the_example_names_the_four_steps():
    script = readme_example()
    for step in ("bench datasets export --dataset synthetic-indoor --to folder", "bench datasets check --dataset "
                 "folder", "bench run --config", "bench leaderboard"):
        assert step in script, step


@pytest.mark.slow
def test_the_worked_example_runs_as_written(tmp_path):
    prelude = f'set -euo pipefail\nbench() {{ "{sys.executable}" -m topobench.cli "$@"; }}\n'
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)}
    proc = subprocess.run(["bash", "-c", prelude + readme_example()], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = proc.stdout
    assert "wrote synthetic-indoor to my-data" in out
    assert "night       query         28" in out and "problems: none" in out      # datasets check on the export
    board = [ln for ln in out.splitlines() if ln.startswith("| folder")]
    assert len(board) == 4 and {ln.split("|")[2].strip() for ln in board} == {"ours", "vpr-ff3d"}  # run + leaderboard
    assert (tmp_path / "results-mine" / "experiment.toml").exists()
    runs = [p for p in (tmp_path / "results-mine").iterdir() if (p / "result.json").exists()]
    assert len(runs) == 2 and all((p / "experiment.toml").exists() for p in runs)
