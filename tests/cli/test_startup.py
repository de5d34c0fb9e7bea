"""``bench --version``, ``--help`` and a built-in command's parsing do not build the plugin registry (which imports
every plugin, numpy and pluggy: most of the start-up time); a third-party plugin's command still parses."""

import subprocess
import sys

from topobench.cli import PLUGIN_GROUP
from topobench.harness.host.registry import ENTRY_POINT_GROUP

PROBE = """
import sys
from topobench.cli import main
try:
    code = main(sys.argv[1:])
except SystemExit as exc:
    code = exc.code
heavy = sorted(m for m in ("numpy", "pluggy", "topobench.harness.host.registry") if m in sys.modules)
print("HEAVY=" + ",".join(heavy))
"""


def _heavy(*argv: str) -> list[str]:
    out = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True, check=True).stdout
    line = next(ln for ln in out.splitlines() if ln.startswith("HEAVY="))
    return [m for m in line[len("HEAVY="):].split(",") if m]


def test_the_entry_point_group_is_the_registrys():
    assert PLUGIN_GROUP == ENTRY_POINT_GROUP


def test_version_and_help_load_no_registry():
    assert _heavy("--version") == []
    assert _heavy("--help") == []          # no third-party plugin is installed in the test environment


def test_a_builtin_command_is_parsed_without_the_registry():
    # `bench cache --help` parses and exits in argparse: the registry would only be built by a handler
    assert "topobench.harness.host.registry" not in _heavy("cache", "--help")


def test_an_unknown_command_builds_the_registry_to_look_for_plugins():
    assert "topobench.harness.host.registry" in _heavy("no-such-command")
