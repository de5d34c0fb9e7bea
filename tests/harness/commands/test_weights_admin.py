"""``bench weights`` iterates the registry only: a third-party plugin (a dist-info entry point on ``sys.path``)
that registers a descriptor with its weight files has them listed, checksummed and load-checked like the
built-ins' (``topobench.harness.commands.weights_admin``)."""

import hashlib
import os
import textwrap

import pytest

from tests.conftest import ROOT, run_bench
from topobench.harness.commands import weights_admin as WA
from topobench.harness.errors import UserError
from topobench.harness.host.registry import Registry, build_registry
from topobench.plugins.weights import WeightSpec

CONTENT = b"TOY1 weights of the toy descriptor"

PLUGIN = """
from pathlib import Path

import numpy as np

from topobench import hookimpl
from topobench.harness.errors import UserError
from topobench.harness.specs import Descriptor
from topobench.plugins.weights import WeightSpec

#: a file with a published checksum, and one the plugin checks by loading it
PUBLISHED = WeightSpec("toyweights", "toy.bin", "https://example.org/toy.bin", "MIT", sha256="{sha}")
LOADED = WeightSpec("toyloaded", "toy.npy", "https://example.org/toy.npy", "CC0-1.0")


class Toy(Descriptor):
    name = "toy"
    default_conf = {{"dim": 4}}

    def __init__(self, dim=4):
        self.dim = dim

    def describe(self, images):
        out = np.ones((len(images), self.dim), np.float32)
        return out / np.linalg.norm(out, axis=1, keepdims=True)


class Checked(Toy):
    @classmethod
    def verify_weights(cls, path, spec, conf):
        if Path(path).read_bytes()[:4] != b"TOY1":
            raise UserError(f"{{path}} is not a toy weights file")
        return f"toy load ok ({{conf['dim']}}-d)"


@hookimpl
def topobench_register(registry):
    registry.add_descriptor("toyweights", Toy, conf={{"dim": 8}}, weights=[PUBLISHED])
    registry.add_descriptor("toyloaded", Checked, weights=[LOADED])
"""


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    """The dist-info plugin ``toyweightsplug`` on a fresh site folder (in process and for ``bench``)."""
    site = tmp_path / "site"
    pkg = site / "toyweightsplug"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(textwrap.dedent(PLUGIN.format(sha=hashlib.sha256(CONTENT).hexdigest())))
    info = site / "toyweightsplug-1.2.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: toyweightsplug\nVersion: 1.2.0\n")
    (info / "entry_points.txt").write_text("[topobench]\ntoyweightsplug = toyweightsplug\n")
    monkeypatch.syspath_prepend(str(site))
    weights = tmp_path / "w"
    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(weights))
    env = {"PYTHONPATH": os.pathsep.join([str(site), str(ROOT)]), "TOPOBENCH_WEIGHTS": str(weights),
           "HF_HUB_CACHE": str(tmp_path / "hf"), "TORCH_HOME": str(tmp_path / "torch")}
    return weights, env


def _row(stdout, name):
    return next(line for line in stdout.splitlines() if line.split()[1:2] == [name])


def test_third_party_weights_are_listed_and_verified_by_bench_weights(plugin):
    weights, env = plugin
    listing = run_bench("weights", "list", env=env)
    assert listing.returncode == 0, listing.stderr
    row = _row(listing.stdout, "toyweights")
    assert row.split()[:5] == ["descriptor", "toyweights", "toy.bin", "not", "found"]
    assert "https://example.org/toy.bin" in row and row.rstrip().endswith("MIT")
    assert "cosplace512" in listing.stdout   # the built-ins are still listed beside it
    (weights / "toyweights").mkdir(parents=True)
    (weights / "toyweights" / "toy.bin").write_bytes(CONTENT)
    found = run_bench("weights", "list", "--preset", "toyweights", env=env)
    assert str(weights / "toyweights" / "toy.bin") in _row(found.stdout, "toyweights")
    # the published sha256 matches: ok (the plugin defines no load check, and says so)
    ok = run_bench("weights", "verify", "--preset", "toyweights", env=env)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "published: ok" in _row(ok.stdout, "toyweights") and WA.NO_VERIFIER in ok.stdout
    # a file that is not the published one fails the check
    (weights / "toyweights" / "toy.bin").write_bytes(CONTENT + b"!")
    bad = run_bench("weights", "verify", "--preset", "toyweights", env=env)
    assert bad.returncode == 1 and "published: MISMATCH" in _row(bad.stdout, "toyweights"), bad.stdout


def test_a_plugins_own_load_check_is_run_by_verify(plugin):
    weights, env = plugin
    (weights / "toyloaded").mkdir(parents=True)
    (weights / "toyloaded" / "toy.npy").write_bytes(CONTENT)
    ok = run_bench("weights", "verify", "--preset", "toyloaded", env=env)
    assert ok.returncode == 0 and "toy load ok (4-d)" in ok.stdout and "no published checksum" in ok.stdout
    (weights / "toyloaded" / "toy.npy").write_bytes(b"JUNK")
    bad = run_bench("weights", "verify", "--preset", "toyloaded", env=env)
    assert bad.returncode == 1 and "FAILS: " in bad.stdout and "is not a toy weights file" in bad.stdout


def test_library_calls_return_objects_in_registration_order(plugin):
    weights, _ = plugin
    reg = build_registry()
    rows = WA.list_weights(reg)
    names = [r.name for r in rows]
    assert names[:2] == ["cosplace128", "cosplace256"] and names.index("toyweights") < names.index("toyloaded")
    toy = rows[names.index("toyweights")]
    assert toy.kind == "descriptor" and toy.found is None and toy.spec.licence == "MIT"
    (weights / "toyloaded").mkdir(parents=True)
    (weights / "toyloaded" / "toy.npy").write_bytes(CONTENT)
    (check,) = WA.verify_weights(reg, ["toyloaded"])
    assert check.path == weights / "toyloaded" / "toy.npy" and check.checksum == "-" and not check.failed
    assert check.load == "toy load ok (4-d)" and check.sha256 == hashlib.sha256(CONTENT).hexdigest()
    (absent,) = WA.verify_weights(reg, ["toyweights"])
    assert absent.path is None and not absent.failed   # an absent file is reported, not a failure
    (present,) = WA.fetch_weights(reg, ["toyloaded"])   # found already: nothing is downloaded
    assert present.path == check.path and not present.fetched
    with pytest.raises(UserError, match="no such preset; presets: cosplace128"):
        WA.list_weights(reg, ["nosuch"])


def test_the_registry_keeps_the_old_signatures_and_refuses_what_is_not_a_weight_spec():
    reg = Registry()
    reg.add_descriptor("plain", dict, conf={"a": 1}, description="no weights")   # the old call, unchanged
    assert reg.get("descriptor", "plain").weights == ()
    spec = WeightSpec("w", "w.bin", "https://example.org/w.bin", "MIT")
    reg.add_ff3d("withw", dict, weights=[spec])
    assert reg.get("ff3d", "withw").weights == (spec,)
    with pytest.raises(ValueError, match="weights must be WeightSpec"):
        reg.add_method("bad", dict, weights=["w.bin"])


def test_every_builtin_with_weights_registers_them_and_its_load_check():
    """The built-ins' files come from the registry (no table of built-in names in the admin code): every
    official descriptor and learned FF3D preset registers exactly its preset's weights, and its factory says
    how the file is checked to load."""
    from topobench.plugins.descriptors.catalog import PRESETS as DESCRIPTORS
    from topobench.plugins.ff3d.catalog import PRESETS as FF3D
    from topobench.plugins.ff3d.common import FF3DPreset

    assert all(isinstance(p, FF3DPreset) for p in FF3D.values())   # one preset shape for DA3 and the hub families
    reg = build_registry(entry_points=False)
    with_weights = {e.name: e for e in reg.entries() if e.weights}
    assert set(with_weights) == set(DESCRIPTORS) | set(FF3D)
    for name, e in with_weights.items():
        assert e.weights == ((DESCRIPTORS.get(name) or FF3D[name]).weights,)
        assert callable(getattr(e.load(), "verify_weights", None)), name
