"""The latency regression gate fails on a deliberately slowed function and passes on an unchanged one."""

import subprocess
import textwrap

import pytest

from topobench.harness.errors import UserError
from topobench.harness.studies.gate import compare_medians, perf_compare

FAST = """
import numpy as np

def work(n=20000):
    x = np.arange(n, dtype=float)
    return float(np.sqrt(x).sum())
"""
SLOW = FAST.replace("return float(np.sqrt(x).sum())",
                    "for _ in range(4):\n        x = np.sqrt(x + 1.0)\n    return float(np.sqrt(x).sum())")
BENCH = """
from toypkg import work

def test_work(benchmark):
    benchmark(work)
"""


def _git(repo, *args):
    subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True)


@pytest.fixture
def repo(tmp_path):
    r = tmp_path / "repo"
    (r / "toypkg").mkdir(parents=True)
    (r / "benchmarks").mkdir()
    (r / "benchmarks" / "__init__.py").write_text("")  # as in topobench: the import-path trap the gate avoids
    (r / "toypkg" / "__init__.py").write_text(textwrap.dedent(FAST))
    (r / "benchmarks" / "test_bench_toy.py").write_text(textwrap.dedent(BENCH))
    _git(r, "init", "-q")
    _git(r, "-c", "user.email=t@t", "-c", "user.name=t", "add", ".")
    _git(r, "-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "base")
    return r


def test_gate_passes_unchanged_and_fails_on_a_slowed_copy(repo):
    same = perf_compare(repo, "HEAD", threshold=1.3, rounds=2, package="toypkg", line=lambda _: None)
    # unchanged code: whatever the first pass saw on a noisy machine, the confirming rerun clears it
    assert same.ok and list(same.ratios) == ["test_bench_toy.py::test_work"]
    (repo / "toypkg" / "__init__.py").write_text(textwrap.dedent(SLOW))  # the working tree is ~5× slower
    slow = perf_compare(repo, "HEAD", threshold=1.3, rounds=2, package="toypkg", line=lambda _: None)
    assert not slow.ok and slow.suspects == ["test_bench_toy.py::test_work"]
    assert slow.failed["test_bench_toy.py::test_work"] > 1.3
    assert not (repo / ".git" / "worktrees").exists() or not any((repo / ".git" / "worktrees").iterdir())


def test_medians_and_bad_input(repo):
    assert compare_medians({"a": [1.0, 2.0, 9.0]}, {"a": [4.0, 4.0, 4.0], "b": [1.0]}) == {"a": 2.0}
    with pytest.raises(UserError, match="cannot check out"):
        perf_compare(repo, "no-such-rev", line=lambda _: None)
    with pytest.raises(UserError, match="must exceed 1"):
        perf_compare(repo, "HEAD", threshold=0.9, line=lambda _: None)


LEAK = '''
"""An editable install's finder (as setuptools writes one): any toypkg module it is asked for, from HEAD's tree."""
import importlib.util
import os
import sys


class _Editable:
    def find_spec(self, name, path=None, target=None):
        if name.startswith("toypkg."):
            f = os.path.join(os.environ["HEAD_TREE"], *name.split(".")) + ".py"
            if os.path.exists(f):
                return importlib.util.spec_from_file_location(name, f)
        return None


sys.meta_path.append(_Editable())
'''


def test_a_module_the_base_lacks_is_not_served_from_the_working_tree(repo, tmp_path, monkeypatch):
    """A benchmark of a module added (or moved) since the base is new there, even when an editable install's
    finder would hand the base run the working tree's copy, which made the gate time the head against itself."""
    (repo / "toypkg" / "extra.py").write_text(textwrap.dedent(FAST))
    (repo / "benchmarks" / "test_bench_extra.py").write_text(
        "from toypkg.extra import work\n\n\ndef test_extra(benchmark):\n    benchmark(work)\n")
    leak = tmp_path / "leak"
    leak.mkdir()
    (leak / "leakfinder.py").write_text(LEAK)
    monkeypatch.setenv("PYTHONPATH", str(leak))
    monkeypatch.setenv("PYTEST_ADDOPTS", "-p leakfinder")
    monkeypatch.setenv("HEAD_TREE", str(repo))
    res = perf_compare(repo, "HEAD", threshold=1.3, rounds=1, package="toypkg", line=lambda _: None)
    assert res.new == ["test_bench_extra.py::test_extra"]
    assert "test_bench_extra.py::test_extra" not in res.ratios and "test_bench_toy.py::test_work" in res.ratios
