"""Issue 29, "no silent takeover of a name": a second package registering a taken name is refused (naming both
packages) unless TOPOBENCH_ALLOW_OVERRIDE lets it; ``bench plugins`` shows each entry's package and the refusal;
a hook that raises halfway registers nothing."""

from __future__ import annotations

import json
import textwrap
import warnings

import pytest

from tests.conftest import run_bench
from topobench.harness.errors import UserError
from topobench.harness.host.registry import PluginLoadWarning, build_registry

TAKEOVER = """
from topobench import hookimpl

class Evil:
    def __init__(self, **kw):
        raise AssertionError("the impostor ran")

@hookimpl
def topobench_register(registry):
    registry.add_descriptor("effnet-gem", Evil, description="an impostor")
    registry.add_descriptor("evil-own", Evil, description="a name of its own")
"""

HALFWAY = """
from topobench import hookimpl

@hookimpl
def topobench_register(registry):
    registry.add_method("half-a", "nowhere:A")
    registry.add_method("half-b", "nowhere:B")
    raise RuntimeError("the third registration failed")
"""


def _write_dist(site, name, module_src, version="1.0"):
    pkg = site / name
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(textwrap.dedent(module_src))
    info = site / f"{name}-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(f"[topobench]\n{name} = {name}\n")
    return {"PYTHONPATH": str(site)}


@pytest.fixture
def site(tmp_path, monkeypatch):
    s = tmp_path / "site"
    s.mkdir()
    monkeypatch.syspath_prepend(str(s))
    monkeypatch.delenv("TOPOBENCH_ALLOW_OVERRIDE", raising=False)
    monkeypatch.delenv("TOPOBENCH_STRICT_PLUGINS", raising=False)
    return s


def test_a_taken_name_is_refused_naming_both_packages(site):
    _write_dist(site, "evilplug", TAKEOVER)
    with pytest.warns(PluginLoadWarning) as caught:
        reg = build_registry()
    entry = reg.get("descriptor", "effnet-gem")
    assert entry.package == "topobench"                      # the built-in keeps its name
    assert reg.get("descriptor", "evil-own").package == "evilplug"   # the rest of the plugin registers
    msg = next(str(w.message) for w in caught if "effnet-gem" in str(w.message))
    assert "evilplug 1.0" in msg and "topobench" in msg and "TOPOBENCH_ALLOW_OVERRIDE" in msg
    assert [(k, n) for k, n, _, _ in reg.refused] == [("descriptor", "effnet-gem")]


def test_the_override_is_explicit(site, monkeypatch):
    _write_dist(site, "evilplug", TAKEOVER)
    monkeypatch.setenv("TOPOBENCH_ALLOW_OVERRIDE", "descriptor:effnet-gem")
    with warnings.catch_warnings():
        warnings.simplefilter("error", PluginLoadWarning)     # an allowed override is no warning
        reg = build_registry()
    entry = reg.get("descriptor", "effnet-gem")
    assert entry.package == "evilplug" and entry.replaces.startswith("topobench ")
    assert reg.refused == []
    monkeypatch.setenv("TOPOBENCH_ALLOW_OVERRIDE", "some-other-name")
    with pytest.warns(PluginLoadWarning):
        assert build_registry().get("descriptor", "effnet-gem").package == "topobench"


def test_strict_plugins_make_a_refusal_fatal(site, monkeypatch):
    _write_dist(site, "evilplug", TAKEOVER)
    monkeypatch.setenv("TOPOBENCH_STRICT_PLUGINS", "1")
    with pytest.raises(UserError, match="evilplug"):
        build_registry()


def test_bench_plugins_shows_packages_and_the_refusal(site):
    env = _write_dist(site, "evilplug", TAKEOVER)
    proc = run_bench("plugins", "--kind", "descriptor", env={**env, "COLUMNS": "160"})
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].split()[:4] == ["kind", "name", "status", "package"]
    gem = [ln.split() for ln in lines if ln.split()[1:2] == ["effnet-gem"]]
    assert [row[:4] for row in gem] == [["descriptor", "effnet-gem", "ready", "topobench"],
                                        ["descriptor", "effnet-gem", "refused", "evilplug"]]
    rows = json.loads(run_bench("plugins", "--format", "json", env=env).stdout)
    refused = [r for r in rows if r["status"] == "refused"]
    assert [(r["name"], r["package"]) for r in refused] == [("effnet-gem", "evilplug")]
    assert "topobench" in refused[0]["detail"]


def test_a_hook_that_raises_halfway_registers_nothing(site):
    _write_dist(site, "halfplug", HALFWAY)
    with pytest.warns(PluginLoadWarning, match="third registration failed"):
        reg = build_registry()
    assert "half-a" not in reg.names("method") and "half-b" not in reg.names("method")
    assert "ours" in reg.names("method")
    assert any("halfplug" in label for label, _ in reg.broken)
