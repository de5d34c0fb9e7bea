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


# ------------------------------------------------------------------ commands added by a plugin (topobench_add_commands)
COMMAND_PLUGIN = """
from topobench import hookimpl
from topobench.harness.errors import UserError

def hello(args):
    if args.name == "nobody":
        raise UserError("hello: nobody to greet")
    print(f"hello {args.name} from a plugin")
    return 3 if args.name == "three" else 0

@hookimpl
def topobench_add_commands(subparsers):
    p = subparsers.add_parser("hello", help="greet from a third-party plugin")
    p.add_argument("--name", default="world")
    p.set_defaults(func=hello)
"""


def _write_dist(site, name, module_src, version="0.2.0"):
    """A plugin installed the way pip leaves it: its package and a dist-info with the entry point."""
    pkg = site / name
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(module_src)
    info = site / f"{name}-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(f"[topobench]\n{name} = {name}\n")
    return {"PYTHONPATH": str(site)}


def test_a_plugin_adds_a_command(tmp_path):
    env = _write_dist(tmp_path / "site", "helloplug", COMMAND_PLUGIN)
    top = run_bench("--help", env=env)
    assert top.returncode == 0, top.stderr
    line = next(ln for ln in top.stdout.splitlines() if ln.strip().startswith("hello"))
    assert "greet from a third-party plugin" in line
    proc = run_bench("hello", "--name", "Ada", env=env)
    assert (proc.returncode, proc.stdout) == (0, "hello Ada from a plugin\n"), proc.stderr
    assert run_bench("hello", "--name", "three", env=env).returncode == 3   # the handler's exit status
    err = _one_line_error(run_bench("hello", "--name", "nobody", env=env))  # its UserError: one line, exit 2
    assert err == "bench: error: hello: nobody to greet"
    assert "hello" not in run_bench("--help").stdout.split("COMMAND")[-1]   # not installed: no such command


BROKEN_COMMAND = """
from topobench import hookimpl

@hookimpl
def topobench_add_commands(subparsers):
    subparsers.add_parser("run", help="a name that is taken")
"""


def test_a_broken_plugin_command_does_not_break_bench(tmp_path):
    env = _write_dist(tmp_path / "site", "clashplug", BROKEN_COMMAND)
    proc = run_bench("--help", env=env)
    assert proc.returncode == 0 and "run a grid of localization runs" in proc.stdout
    assert "PluginLoadWarning" in proc.stderr and "clashplug" in proc.stderr
    shown = run_bench("plugins", "--kind", "method", env=env)
    assert shown.returncode == 0 and "broken plugin clashplug" in shown.stdout
    assert run_bench("run", "--show-config", env=env).returncode == 0   # the built-in command still works
    err = _one_line_error(run_bench("--help", env={**env, "TOPOBENCH_STRICT_PLUGINS": "1"}))
    assert "plugin clashplug" in err and "failed to load" in err


def test_the_parser_calls_the_hook_once_per_plugin(tmp_path, monkeypatch):
    """In process: the hook fires for every build of the parser, and a broken command is reported once."""
    import warnings

    from topobench.cli import build_parser
    from topobench.harness.host import registry as R

    site = tmp_path / "site"
    _write_dist(site, "helloplug2", COMMAND_PLUGIN.replace('"hello"', '"hello2"'))
    _write_dist(site, "clashplug2", BROKEN_COMMAND)
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setattr(R, "_REGISTRY", None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", R.PluginLoadWarning)
        for _ in range(2):
            args = build_parser().parse_args(["hello2", "--name", "x"])
            assert args.func(args) == 0
    broken = [label for label, _ in R.get_registry().broken if "clashplug2" in label]
    assert len(broken) == 1
