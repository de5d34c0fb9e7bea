"""User errors are one line on stderr with exit code 2, never a traceback."""

import json

import pytest

from tests.conftest import run_bench


def _one_line_error(proc):
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    err = proc.stderr.strip()
    assert "Traceback" not in err
    assert len(err.splitlines()) == 1 and err.startswith("bench: error:")
    return err


def test_help_everywhere():
    for args in (["--help"], ["run", "--help"], ["leaderboard", "--help"], ["plugins", "--help"],
                 ["cache", "--help"], ["world", "preview", "--help"]):
        proc = run_bench(*args)
        assert proc.returncode == 0 and "usage:" in proc.stdout


def test_unknown_plugin_name():
    err = _one_line_error(run_bench("run", "--method", "ourz"))
    assert "unknown method 'ourz'" in err


def test_malformed_set():
    err = _one_line_error(run_bench("run", "--set", "filter.n_particles"))
    assert "malformed --set" in err


def test_unknown_config_key():
    err = _one_line_error(run_bench("run", "--set", "filter.particles=3"))
    assert "unknown config key 'filter.particles'" in err and "filter.n_particles" in err


def test_badly_typed_value():
    err = _one_line_error(run_bench("run", "--set", "filter.n_particles=many"))
    assert "expected a value of type int" in err


def test_bad_choice():
    err = _one_line_error(run_bench("run", "--set", "appearance.density=gaussian"))
    assert "distance1d" in err


@pytest.mark.parametrize("content", ["{not json", json.dumps({"schema": 99, "run": {}})])
def test_unreadable_result_file(tmp_path, content):
    run = tmp_path / "results" / "somerun"
    run.mkdir(parents=True)
    (run / "result.json").write_text(content)
    err = _one_line_error(run_bench("leaderboard", tmp_path / "results"))
    assert "result" in err


def test_missing_results_dir(tmp_path):
    _one_line_error(run_bench("leaderboard", tmp_path / "nothing"))


def test_empty_results_dir(tmp_path):
    (tmp_path / "r").mkdir()
    err = _one_line_error(run_bench("leaderboard", tmp_path / "r"))
    assert "no finished runs" in err
