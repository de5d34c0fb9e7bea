"""The latency regression gate (``bench perf compare --base REV``).

Absolute timings on shared CI machines are noise, so the gate is relative and same-job: REV is checked out
into a temporary ``git worktree``, and the *same* benchmark files (this checkout's ``benchmarks/``) run
against both revisions' code (``PYTHONPATH`` points at each tree), interleaved base/head/base/head so slow
phases of the machine hit both; each tree's modules load from that tree only (a module the base lacks is missing
there, not served from the working tree by an editable install), so a benchmark of new or moved code counts as new
instead of timing the head against itself. A benchmark fails when the ratio of its medians (head / base, pooled over
the rounds) exceeds ``threshold`` **and** confirming reruns of just that benchmark agree (the median of
:data:`CONFIRM_PAIRS` pairs, base first and head first in turn, exceeds it too: measured here, identical code gave a
"confirmed" 1.33× from a single pair, and 1.65× from three pairs that all ran the head second, because this VM's
noise hits whole processes and its slow phases last minutes). Each sample
lasts at least ``min_time`` seconds (pytest-benchmark batches sub-millisecond calls to reach it).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from topobench.harness.errors import UserError

#: pairs of a confirming rerun, in alternating order (base first, then head first: ABBA); the median pair ratio
#: must exceed the threshold
CONFIRM_PAIRS = 4

__all__ = ["run_suite", "compare_medians", "perf_compare", "GateResult"]


@dataclass
class GateResult:
    ratios: dict[str, float] = field(default_factory=dict)        # head / base median, pooled over rounds
    base_ms: dict[str, float] = field(default_factory=dict)
    head_ms: dict[str, float] = field(default_factory=dict)
    suspects: list[str] = field(default_factory=list)              # over the threshold in the first pass
    failed: dict[str, float] = field(default_factory=dict)          # confirmed by the rerun
    new: list[str] = field(default_factory=list)                    # no base measurement (new benchmark)

    @property
    def ok(self) -> bool:
        return not self.failed


#: a pytest plugin written for each suite run: ``package``'s modules come from ``code_root`` only
_GUARD = '''"""Written by topobench's latency gate: modules of {package!r} load from {roots!r} only."""
import importlib.machinery
import sys


class _FromRootOnly:
    def find_spec(self, name, path=None, target=None):
        if name != {package!r} and not name.startswith({package!r} + "."):
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or not (spec.origin or "").startswith({roots!r}):
            raise ModuleNotFoundError(f"No module named {{name!r}} in {roots[0]}", name=name)
        return spec


sys.meta_path.insert(0, _FromRootOnly())
'''
GUARD_PLUGIN = "topobench_perf_guard"


def run_suite(code_root: Path, bench_dir: Path, out_json: Path, *, select: str | None = None,
              min_time: float = 1e-3, max_time: float = 0.5, min_rounds: int = 5, extra: Sequence[str] = (),
              package: str | None = None) -> dict[str, list[float]]:
    """Run the benchmarks in ``bench_dir`` against the code in ``code_root``; → {name: per-round seconds}.

    With ``package``, its modules load from ``code_root`` only (a pytest plugin, :data:`_GUARD`, first on
    ``sys.meta_path``): a module the tree lacks is missing there, so a benchmark of a module that is new, or that
    moved since the base revision, fails to collect on the base and counts as new. Without the guard an editable
    install's finder would serve that module from the working tree, and both sides would time the same code."""
    env = dict(os.environ)
    paths = [str(code_root)]
    if package:
        guard_dir = Path(tempfile.mkdtemp(prefix="guard-", dir=out_json.parent))
        roots = tuple(dict.fromkeys(os.path.join(str(p), "") for p in (code_root, Path(code_root).resolve())))
        (guard_dir / f"{GUARD_PLUGIN}.py").write_text(_GUARD.format(package=package, roots=roots))
        paths.append(str(guard_dir))
        extra = ("-p", GUARD_PLUGIN, *extra)
    env["PYTHONPATH"] = os.pathsep.join([*paths, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    # --import-mode=importlib: pytest must not prepend the benchmarks' package root to sys.path, or every
    # revision would import the checkout that holds the benchmark files instead of its own tree
    cmd = [sys.executable, "-m", "pytest", "-q", str(bench_dir), "--import-mode=importlib", "--benchmark-only",
           "--benchmark-enable",
           f"--benchmark-json={out_json}", f"--benchmark-min-time={min_time}", f"--benchmark-max-time={max_time}",
           f"--benchmark-min-rounds={min_rounds}", "--continue-on-collection-errors", "-p", "no:cacheprovider",
           "-o", "addopts=", "--rootdir", str(bench_dir), *extra]
    if select:
        cmd += ["-k", select]
    _check_imports_from(code_root, env, package)
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=code_root)
    if not out_json.exists():
        raise UserError(f"benchmarks against {code_root} produced no results (exit {proc.returncode}):\n"
                        f"{(proc.stdout + proc.stderr)[-2000:]}")
    data = json.loads(out_json.read_text())
    return {b["fullname"]: list(b["stats"]["data"]) for b in data["benchmarks"]}


def _check_imports_from(code_root: Path, env: dict[str, str], package: str | None) -> None:
    """Make sure ``package`` resolves inside ``code_root`` under ``env`` (else both runs would time one tree)."""
    if not package:
        return
    proc = subprocess.run([sys.executable, "-c", f"import {package}, os; print(os.path.realpath({package}.__file__))"],
                          capture_output=True, text=True, env=env, cwd=code_root)
    where = proc.stdout.strip()
    if proc.returncode != 0 or not where.startswith(str(Path(code_root).resolve())):
        raise UserError(f"with PYTHONPATH={code_root}, '{package}' imports from {where or proc.stderr.strip()[-300:]}, "
                        "not from that tree; the comparison would be meaningless")


def _median(xs: Sequence[float]) -> float:
    s = sorted(xs)
    n = len(s)
    return 0.5 * (s[(n - 1) // 2] + s[n // 2])


def compare_medians(base: dict[str, list[float]], head: dict[str, list[float]]) -> dict[str, float]:
    return {k: _median(head[k]) / _median(base[k]) for k in head if k in base and _median(base[k]) > 0}


def _worktree(repo: Path, rev: str, into: Path) -> Path:
    proc = subprocess.run(["git", "-C", str(repo), "worktree", "add", "--detach", str(into), rev],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise UserError(f"cannot check out {rev!r} of {repo}: {proc.stderr.strip()}")
    return into


def perf_compare(repo: Path, base_rev: str, *, bench_dir: Path | None = None, threshold: float = 1.30,
                 rounds: int = 2, min_time: float = 1e-3, max_time: float = 0.5, select: str | None = None,
                 package: str | None = "topobench", line: Callable[[str], None] = print) -> GateResult:
    """Compare the working tree at ``repo`` against ``base_rev`` (see the module docstring)."""
    repo = Path(repo).resolve()
    bench_dir = Path(bench_dir or repo / "benchmarks").resolve()
    if not bench_dir.is_dir():
        raise UserError(f"no benchmarks directory {bench_dir}")
    if threshold <= 1.0:
        raise UserError(f"--threshold {threshold}: must exceed 1 (a ratio of medians, head / base)")
    res = GateResult()
    with tempfile.TemporaryDirectory(prefix="topobench-perf-") as tmp:
        base_tree = _worktree(repo, base_rev, Path(tmp) / "base")
        try:
            pooled: dict[str, dict[str, list[float]]] = {"base": defaultdict(list), "head": defaultdict(list)}
            for r in range(rounds):
                for name, root in (("base", base_tree), ("head", repo)):
                    line(f"  round {r + 1}/{rounds}: {name} ({base_rev if name == 'base' else 'working tree'})")
                    got = run_suite(root, bench_dir, Path(tmp) / f"{name}{r}.json", select=select,
                                    min_time=min_time, max_time=max_time, package=package)
                    for k, v in got.items():
                        pooled[name][k] += v
            res.ratios = compare_medians(pooled["base"], pooled["head"])
            res.base_ms = {k: 1e3 * _median(v) for k, v in pooled["base"].items()}
            res.head_ms = {k: 1e3 * _median(v) for k, v in pooled["head"].items()}
            res.new = sorted(k for k in pooled["head"] if k not in pooled["base"])
            res.suspects = sorted(k for k, v in res.ratios.items() if v > threshold)
            for k in res.suspects:  # confirming reruns, again interleaved: CONFIRM_PAIRS base/head pairs
                line(f"  confirming {k} (ratio {res.ratios[k]:.2f})")
                pair_ratios = []
                for c in range(CONFIRM_PAIRS):
                    # counterbalanced: a machine that drifts slower over the pairs (this VM's slow phases set in
                    # and last for minutes) must not always penalise the side that runs second
                    sides = (("base", base_tree), ("head", repo))
                    sides = sides if c % 2 == 0 else sides[::-1]
                    again = {name: run_suite(root, bench_dir, Path(tmp) / f"confirm{c}-{name}.json",
                                             select=k.split("::")[-1].split("[")[0], min_time=min_time,
                                             max_time=max_time, min_rounds=10, package=package)
                             for name, root in sides}
                    ratio = compare_medians({k: again["base"].get(k, [])} if k in again["base"] else {},
                                            {k: again["head"].get(k, [])} if k in again["head"] else {}).get(k)
                    if ratio is not None:
                        pair_ratios.append(ratio)
                # a regression slows every pair; this VM's noise is per process (a whole run lands in a slow
                # phase), so one pair alone confirmed noise: the median pair must exceed the threshold
                if pair_ratios and _median(pair_ratios) > threshold:
                    res.failed[k] = _median(pair_ratios)
        finally:
            subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force", str(base_tree)],
                           capture_output=True)
    return res
