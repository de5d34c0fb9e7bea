"""Group 4 of issue 20: every config value, name, seed and sweep value is checked in one pass before any work:
one line naming the key, the value and the allowed range, exit code 2, no world generated, nothing written."""

from __future__ import annotations

import os

import pytest

from tests.conftest import run_bench
from tests.faults.conftest import SMALL, one_line_error
from topobench.harness.errors import UserError
from topobench.harness.host.config import DEFAULTS, flatten, resolve
from topobench.harness.host.validate import CORE_SPECS
from topobench.harness.studies.sweeps import SWEEPS


def _empty(tmp_path) -> None:
    assert sorted(os.listdir(tmp_path)) == [], os.listdir(tmp_path)


BAD_SETS = [
    (["filter.alpha=1.5"], "filter.alpha=1.5", "[0, 1]"),
    (["filter.alpha=nan"], "filter.alpha=nan", "finite"),
    (["filter.alpha=inf"], "filter.alpha=inf", "finite"),
    (["references.d_min=0.6", "references.d_max=0.1"], "references.d_min < references.d_max", "0.6"),
    (["allom.places_min=30", "allom.places_max=10"], "allom.places_min <= allom.places_max", "30"),
    (["allom.n_particles=0"], "allom.n_particles=0", "in [1, 1e+06]"),
    (["allom.n_particles=-5"], "allom.n_particles=-5", "in [1, 1e+06]"),
    (["filter.n_particles=-5"], "filter.n_particles=-5", "in [1, 1e+06]"),
    (["references.k=0"], "references.k=0", "in [1, 256]"),
    (["allom.window=nan"], "allom.window=nan", "finite"),
    (["filter.tau_vpr=0"], "filter.tau_vpr=0", "(0, 1]"),
    (["map.jpeg_quality=101"], "map.jpeg_quality=101", "[1, 100]"),
    (["dataset.width=0"], "dataset.width=0", "[16, 8192]"),
    (["dataset.route_fraction=0"], "dataset.route_fraction=0", "(0, 1]"),
    (["filter.n_particles=1.5"], "filter.n_particles=1.5", "int"),
]


@pytest.mark.parametrize("sets,names,allowed", BAD_SETS, ids=[b[1] for b in BAD_SETS])
def test_bad_config_value_is_one_line_before_any_work(bench, tmp_path, sets, names, allowed):
    args = [a for s in sets for a in ("--set", s)]
    proc = bench("run", "--method", "ours", *args)
    one_line_error(proc, 2, (names, allowed))
    _empty(tmp_path)


BAD_ARGS = [
    (["--seeds=-1"], "--seeds"),
    (["--seeds="], "--seeds"),
    (["--seeds=0,x"], "'x' is not an integer"),
    (["--method="], "--method"),
    (["--method=,,"], "--method"),
    (["--descriptor="], "--descriptor"),
    (["--ff3d="], "--ff3d"),
    (["--query", "nigth"], "Did you mean 'night'"),
    (["--workers", "0"], "--workers"),
    (["--retries", "-1"], "--retries"),
    (["--method", "ourz"], "Did you mean 'ours'"),
]


@pytest.mark.parametrize("args,needle", BAD_ARGS, ids=[" ".join(a[0]) for a in BAD_ARGS])
def test_bad_names_and_seeds_are_one_line_before_any_work(bench, tmp_path, args, needle):
    proc = bench("run", *args)
    one_line_error(proc, 2, needle)
    _empty(tmp_path)


def test_ablation_values_are_checked_up_front(bench, tmp_path):
    one_line_error(bench("ablation", "alpha", "--values", "abc", "--out", "ab"), 2, ("filter.alpha=abc", "float"))
    one_line_error(bench("ablation", "alpha", "--values", "0.5,1.7", "--out", "ab"), 2, "[0, 1]")
    one_line_error(bench("ablation", "particles", "--values", ",", "--out", "ab"), 2, "--values")
    one_line_error(bench("ablation", "descriptor", "--values", "effnet-gen", "--out", "ab"), 2,
                   "Did you mean 'effnet-gem'")
    _empty(tmp_path)


def test_valid_configurations_of_today_still_pass():
    """alpha 0 and 1 are the pure terms of eq:fused_log_lik; every value of every paper sweep is valid."""
    for v in ("0", "1", "0.0", "1.0"):
        resolve({"filter.alpha": v})
    for key, values in SWEEPS.values():
        for v in values:
            resolve({key: str(v)})
    core, _ = resolve({})
    for key, value in flatten(core).items():
        assert CORE_SPECS[key].ok(value), key
    assert set(CORE_SPECS) == set(flatten(DEFAULTS))  # every core key has a declared type and range
    with pytest.raises(UserError):
        resolve({"filter.beta": "-0.1"})


def test_show_config_shows_the_declared_ranges(bench):
    proc = bench("run", "--show-config", *SMALL)
    assert proc.returncode == 0
    lines = dict(ln.split(" = ", 1) for ln in proc.stdout.splitlines() if " = " in ln)
    assert "[0, 1]" in lines["filter.alpha"] and "an integer in [1, 1e+06]" in lines["filter.n_particles"]
    assert "references.d_min < references.d_max" in lines["references.d_max"]
    assert "[16, 8192]" in lines["dataset.width"]


def test_validation_error_through_the_real_entry_point():
    """The console entry too: one line, exit 2, no traceback (and no world: the cache stays untouched)."""
    proc = run_bench("run", "--set", "filter.alpha=1.5", "--out", "/nonexistent-never-created")
    one_line_error(proc, 2, "filter.alpha=1.5")
    assert not os.path.exists("/nonexistent-never-created")
