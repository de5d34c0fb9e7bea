"""The plugin host: entry-point discovery, lazy presets, did-you-mean, broken plugins."""

import textwrap

import pytest

from tests.conftest import run_bench
from topobench.harness.errors import PluginNotFound, UserError
from topobench.harness.host.registry import PluginLoadWarning, Registry, build_registry


def _write_dist(site, name, module_src, version="0.3.1"):
    pkg = site / name
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(textwrap.dedent(module_src))
    info = site / f"{name}-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(f"[topobench]\n{name} = {name}\n")


GOOD = """
import numpy as np
from topobench import hookimpl
from topobench.harness.specs import Descriptor

class Toy(Descriptor):
    name = "toy"
    default_conf = {"dim": 4}
    def __init__(self, dim):
        self.dim = dim
    def describe(self, images):
        out = np.ones((len(images), self.dim), np.float32)
        return out / np.linalg.norm(out, axis=1, keepdims=True)

@hookimpl
def topobench_register(registry):
    registry.add_descriptor("toydesc", Toy, conf={"dim": 8})
"""


@pytest.fixture
def site(tmp_path, monkeypatch):
    s = tmp_path / "site"
    s.mkdir()
    monkeypatch.syspath_prepend(str(s))
    return s


def test_third_party_plugin_discovered_in_process(site):
    _write_dist(site, "toyplug", GOOD)
    reg = build_registry()
    entry = reg.get("descriptor", "toydesc")
    assert (entry.package, entry.version) == ("toyplug", "0.3.1")
    desc = reg.create("descriptor", "toydesc")
    assert desc.dim == 8  # the preset's conf reached the factory
    assert desc.describe([None, None]).shape == (2, 8)


def test_third_party_plugin_listed_by_bench_plugins(site):
    _write_dist(site, "toyplug", GOOD)
    proc = run_bench("plugins", env={"PYTHONPATH": str(site)})
    assert proc.returncode == 0, proc.stderr
    line = next(line for line in proc.stdout.splitlines() if "toydesc" in line)
    assert "descriptor" in line and "toyplug" in line and "0.3.1" in line


def test_broken_plugin_is_skipped_with_warning(site, monkeypatch):
    _write_dist(site, "badplug", "raise ImportError('no such backend')\n")
    with pytest.warns(PluginLoadWarning, match="badplug"):
        reg = build_registry()
    assert any("badplug" in label for label, _ in reg.broken)
    proc = run_bench("plugins", env={"PYTHONPATH": str(site)})
    assert proc.returncode == 0
    assert "broken plugin badplug" in proc.stdout
    monkeypatch.setenv("TOPOBENCH_STRICT_PLUGINS", "1")
    with pytest.raises(UserError, match="badplug"):
        build_registry()


def test_plugin_whose_hook_raises_is_skipped(site):
    _write_dist(site, "hookfail", "from topobench import hookimpl\n@hookimpl\ndef topobench_register(registry):\n"
                "    raise RuntimeError('boom')\n")
    with pytest.warns(PluginLoadWarning, match="boom"):
        reg = build_registry()
    assert reg.broken


def test_did_you_mean():
    reg = Registry()
    reg.add_descriptor("mixvpr512", "nowhere:Nothing")
    reg.add_descriptor("mixvpr128", "nowhere:Nothing")
    with pytest.raises(PluginNotFound, match="Did you mean 'mixvpr512'"):
        reg.get("descriptor", "mixvpr521")


def test_lazy_placeholder_not_imported_until_used():
    reg = Registry()
    reg.add_method("ghost", "module_that_does_not_exist:Thing")
    assert reg.names("method") == ["ghost"]  # registering imports nothing
    with pytest.raises(ModuleNotFoundError):
        reg.get("method", "ghost").load()
