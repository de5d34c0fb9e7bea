"""Shared by the CLI tests: one ``bench run`` grid on the tiny synthetic world (route_fraction 0.12), made once
per session (``test_run`` reads its results; ``test_perf`` profiles the same runs from the warm cache)."""

import pytest

from tests.conftest import run_bench

TINY = ["--set", "dataset.route_fraction=0.12"]


@pytest.fixture(scope="session")
def tiny_results(tmp_path_factory):
    out = tmp_path_factory.mktemp("e2e") / "results"
    proc = run_bench("run", "--query", "night,blinds", "--seeds", "0", *TINY, "--out", out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, proc
