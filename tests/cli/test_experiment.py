"""Experiment files (``--config exp.toml``): the file holds the grid, flags override it, a bad file is one line
with the file, the key and a did-you-mean (exit 2), ``--show-config --format toml`` writes a complete file that
reads back to itself, and the resolved file stored beside the results reruns the grid."""

from __future__ import annotations

import tomllib

import pytest

from tests.conftest import run_bench
from tests.faults.conftest import SMALL

TINY = """method = "vpr-ff3d"
query = ["night"]
seeds = [0]
workers = 1

[set.dataset]
route_fraction = 0.12
width = 64
height = 48
"""


def _one_line(proc, *needles: str) -> str:
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("bench: ")]
    assert len(lines) == 1, proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def _show(tmp_path, *args) -> dict:
    proc = run_bench("run", *args, "--show-config", "--format", "toml", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    return tomllib.loads(proc.stdout)


def test_show_config_toml_is_complete_and_reads_back_to_itself(tmp_path):
    from topobench.harness.host.config import DEFAULTS, flatten

    proc = run_bench("run", "--show-config", "--format", "toml", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = tomllib.loads(proc.stdout)
    assert data["method"] == ["ours", "ours-headings", "allom", "vpr-ff3d"] and data["seeds"] == [0, 1, 2]
    assert {f"{s}.{k}" for s, t in data["set"].items() for k in t} == set(flatten(DEFAULTS))
    assert data["set"]["filter"]["n_particles"] == 200 and data["set"]["references"]["k"] == 9
    assert "# a finite number in (0, 1e+06]; Table 1's value; it cancels exactly" in proc.stdout  # the comments
    (tmp_path / "full.toml").write_text(proc.stdout)
    again = run_bench("run", "--config", "full.toml", "--show-config", "--format", "toml", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert tomllib.loads(again.stdout) == data


def test_flags_override_the_file_and_sets_apply_after_it(tmp_path):
    (tmp_path / "exp.toml").write_text('method = ["allom"]\nseeds = [4, 5]\n[set.filter]\nn_particles = 500\n'
                                       'alpha = 0.5\n')
    data = _show(tmp_path, "--config", "exp.toml", "--method", "vpr-ff3d", "--set", "filter.n_particles=300")
    assert data["method"] == ["vpr-ff3d"] and data["seeds"] == [4, 5]
    assert data["set"]["filter"]["n_particles"] == 300 and data["set"]["filter"]["alpha"] == 0.5


@pytest.mark.parametrize("text, needles", [
    ('metod = "ours"\n', ("bad.toml: unknown key 'metod' for bench run; did you mean 'method'?",)),
    ("seeds = true\n", ("bad.toml: seeds = True: expected a list",)),
    ("workers = 1.5\n", ("bad.toml: workers = 1.5: expected an integer ≥ 1",)),
    ("retries = \"x\"\n", ("bad.toml: retries = 'x': expected an integer",)),
    ('executor = "rey"\n', ("bad.toml: executor = 'rey': expected one of local, ray; did you mean 'ray'?",)),
    ("[set.filter]\nn_particle = 3\n", ("bad.toml: unknown key set.filter.n_particle; did you mean "
                                        "'filter.n_particles'?",)),
    ("[set.filtre]\nalpha = 3\n", ("bad.toml: unknown section [set.filtre]; did you mean 'filter'?",)),
    ("[set.filter]\nalpha = 3.0\n", ("bad.toml: [set]", "filter.alpha")),
    ("method = [\n", ("--config bad.toml: not a TOML file",)),
])
def test_a_bad_file_is_one_line_with_file_key_and_did_you_mean(tmp_path, text, needles):
    (tmp_path / "bad.toml").write_text(text)
    _one_line(run_bench("run", "--config", "bad.toml", cwd=tmp_path), *needles)
    assert not (tmp_path / "results").exists()


def test_ablation_and_aliasing_take_config_too(tmp_path):
    (tmp_path / "bad.toml").write_text('valeus = "0.0"\n')
    _one_line(run_bench("ablation", "alpha", "--config", "bad.toml", cwd=tmp_path),
              "bad.toml: unknown key 'valeus' for bench ablation; did you mean 'values'?")
    (tmp_path / "al.toml").write_text('seeds = [0]\ncontext = "5"\n')
    _one_line(run_bench("aliasing", "--config", "al.toml", cwd=tmp_path), "al.toml: context = '5': expected an integer")
    (tmp_path / "al.toml").write_text('seeds = [0]\n')
    _one_line(run_bench("aliasing", "--config", "al.toml", cwd=tmp_path), "--query is required")


def test_the_resolved_file_beside_a_result_reruns_its_grid(tmp_path):
    import json

    (tmp_path / "exp.toml").write_text('out = "res"\n' + TINY)
    first = run_bench("run", "--config", "exp.toml", cwd=tmp_path, timeout=1800)
    assert first.returncode == 0, first.stderr[-3000:]
    (run_dir,) = [p for p in (tmp_path / "res").iterdir() if p.is_dir() and not p.name.startswith(".")]
    assert "_night_" in run_dir.name
    stored = tomllib.loads((run_dir / "experiment.toml").read_text())
    assert stored["method"] == ["vpr-ff3d"] and stored["out"] == "res" and stored["set"]["dataset"]["width"] == 64
    assert (tmp_path / "res" / "experiment.toml").read_text() == (run_dir / "experiment.toml").read_text()
    before = (run_dir / "result.json").stat().st_mtime_ns
    again = run_bench("run", "--config", run_dir / "experiment.toml", cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    assert (run_dir / "result.json").stat().st_mtime_ns == before          # resumed: the same run, not another
    assert json.loads((run_dir / "result.json").read_text())["run"]["query"] == "night"
    # and it is the same grid the flags give
    flags = run_bench("run", "--method", "vpr-ff3d", "--query", "night", "--seeds", "0", "--workers", "1", *SMALL,
                      "--out", "res", cwd=tmp_path)
    assert flags.returncode == 0 and (run_dir / "result.json").stat().st_mtime_ns == before


def test_format_toml_needs_show_config(tmp_path):
    _one_line(run_bench("run", "--format", "toml", cwd=tmp_path), "--format toml is the format of --show-config")


def test_a_plugin_command_with_its_own_config_flag_is_left_alone():
    """Only the commands that declare experiment files read ``--config`` as one."""
    import argparse

    from topobench.cli.experiment import parse_args

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    sub.add_parser("mine").add_argument("--config")
    args = parse_args(parser, ["mine", "--config", "not-a-toml-file.yaml"])
    assert args.config == "not-a-toml-file.yaml" and not hasattr(args, "experiment")
