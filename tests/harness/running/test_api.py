"""The library calls behind the CLI: ``topobench.run_grid`` and the stored-results calls of
:mod:`topobench.harness.commands.outputs`, as a notebook uses them (no subprocess, no world generated)."""

import argparse
import contextlib
import io

import pytest

import topobench
from tests.leaderboard.test_leaderboard import _write
from topobench.harness.commands import outputs
from topobench.harness.errors import UserError
from topobench.harness.running.api import GridOptions, GridReport


def test_run_grid_show_config_is_what_bench_run_prints():
    report = topobench.run_grid(show_config=True, sets={"filter.n_particles": "300"})
    assert isinstance(report, GridReport) and report.results == [] and report.exit_code == 0
    assert "filter.n_particles = 300" in report.config and "references.k = 9" in report.config
    from topobench.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["run", "--show-config", "--set", "filter.n_particles=300"]) == 0
    assert buf.getvalue() == report.config + "\n"


def test_run_grid_validates_before_any_work(tmp_path):
    with pytest.raises(UserError, match="unknown method 'ourz'"):
        topobench.run_grid(method="ourz", out=tmp_path / "r")
    with pytest.raises(UserError, match="--workers '0'"):
        topobench.run_grid(workers=0, out=tmp_path / "r")
    assert not (tmp_path / "r").exists()


def test_grid_options_from_a_namespace_and_lists():
    ns = argparse.Namespace(method="ours", seeds="0", set=["filter.alpha=0.5"], quiet=True, k=9, out="x")
    opts = GridOptions.of(ns, out="y")
    assert (opts.method, opts.seeds, opts.quiet, opts.out, opts.sets) == ("ours", "0", True, "y",
                                                                            ["filter.alpha=0.5"])
    assert opts.descriptor == "effnet-gem" and opts.retries == 1        # the rest: bench run's defaults
    listed = GridOptions(method=["ours", "allom"], seeds=[0, 1], sets={"filter.alpha": 0.5})
    assert listed.text("method") == "ours,allom" and listed.text("seeds") == "0,1"
    assert listed.set_items() == ["filter.alpha=0.5"]


@pytest.fixture
def stored(tmp_path):
    out = tmp_path / "results"
    _write(out, "ours", "night", 0, 0.5, 0.10, 50.0)
    _write(out, "ours", "night", 1, 0.7, 0.30, 50.0)
    _write(out, "vpr-ff3d", "night", None, 0.4, 0.05, 100.0)
    return out


def test_matching_runs_is_select_runs_with_the_cli_messages(stored, tmp_path):
    assert len(outputs.matching_runs([stored])) == 3
    # a deterministic run (seed None) matches any seed; strings and a mapping select alike
    assert sorted(r.run["method"] for r in outputs.matching_runs([stored], ["seed=1"])) == ["ours", "vpr-ff3d"]
    assert len(outputs.matching_runs([stored], {"method": "ours", "seed": 0})) == 1
    with pytest.raises(UserError, match=r"^--where methd: no such field; fields: "):
        outputs.matching_runs([stored], ["methd=ours"])
    with pytest.raises(UserError, match="malformed --where 'method'"):
        outputs.matching_runs([stored], ["method"])
    with pytest.raises(UserError, match="no runs match the filter"):
        outputs.matching_runs([stored], ["method=allom"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="no results found in"):
        outputs.matching_runs([tmp_path / "empty"])
    from topobench.notebook import select_runs

    with pytest.raises(UserError, match=r"^where 'methd': no such field"):   # the notebook's own wording
        select_runs(outputs.matching_runs([stored]), {"methd": "ours"})


def test_leaderboard_call_returns_the_table_and_its_text(stored):
    board = outputs.leaderboard([stored], where=["query=night"])
    assert set(board.table["method"]) == {"ours", "vpr-ff3d"}
    assert "| ours" in board.text and board.matrices is None
    with pytest.raises(UserError, match="--matrix 'descriptor': expected two fields"):
        outputs.leaderboard([stored], matrix="descriptor")
    with pytest.raises(UserError, match="--ci 100: expected a confidence level"):
        outputs.leaderboard([stored], ci=100)
