"""README's "Writing a plugin" example is real: its code block, installed as a dist-info plugin, is listed by
``bench plugins``, its weights file by ``bench weights list`` and checked by ``bench weights verify`` (the
published sha256 and its own ``verify_weights``), it passes the descriptor conformance checks, and
``bench run --descriptor tinyproj`` localizes with it — or, without the file, stops before any work naming it."""

from __future__ import annotations

import importlib
import os
import re
import sys

import numpy as np
import pytest

from tests.conftest import ROOT, run_bench

MARK = "<!-- readme-plugin-example -->"


def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    assert MARK in text, "README lost its plugin example"
    m = re.search(re.escape(MARK) + r"\s*```python\n(.*?)```", text, re.S)
    assert m is not None
    return m.group(1)


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    site = tmp_path / "site"
    site.mkdir()
    (site / "tinyproj.py").write_text(readme_example())
    info = site / "tinyproj-0.1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: tinyproj\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text("[topobench]\ntinyproj = tinyproj\n")
    weights = tmp_path / "weights"
    env = {"PYTHONPATH": os.pathsep.join([str(site), str(ROOT)]), "TOPOBENCH_WEIGHTS": str(weights),
           "TORCH_HOME": str(tmp_path / "torch"), "HF_HUB_CACHE": str(tmp_path / "hf")}
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(weights))
    sys.modules.pop("tinyproj", None)
    yield importlib.import_module("tinyproj"), weights, env
    sys.modules.pop("tinyproj", None)


def _row(stdout: str, name: str) -> str:
    return next(line for line in stdout.splitlines() if name in line.split())


def test_the_readme_plugin_is_listed_verified_and_conformant(plugin, tmp_path):
    mod, weights, env = plugin
    listed = run_bench("plugins", "--kind", "descriptor", env=env)
    assert listed.returncode == 0 and "tinyproj" in listed.stdout and "needs weights" in _row(listed.stdout,
                                                                                                "tinyproj")
    missing = run_bench("weights", "list", "--preset", "tinyproj", env=env)
    assert "not found" in _row(missing.stdout, "tinyproj") and "https://example.org/tinyproj-768x128.npy" in \
        missing.stdout
    (weights / "tinyproj").mkdir(parents=True)
    path = mod.make_weights(weights / "tinyproj" / "tinyproj-768x128.npy")
    ok = run_bench("weights", "verify", "--preset", "tinyproj", env=env)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    row = _row(ok.stdout, "tinyproj")
    assert "published: ok" in row and "projection (768, 128) ok" in row   # the README's sha256 is the file's
    # the conformance checks every descriptor must pass, on rendered views
    from topobench.testing import check_descriptor, rendered_view_set

    desc = mod.TinyProj()
    images, _, _ = rendered_view_set(4)
    out = check_descriptor(desc, images)
    assert out.shape[1] == 128 and desc.fingerprint["weights_sha256"] == mod.WEIGHTS.sha256
    # a file that does not load fails verify (rc 1), through the plugin's own check
    np.save(path, np.zeros((3, 3), np.float32))
    bad = run_bench("weights", "verify", "--preset", "tinyproj", env=env)
    assert bad.returncode == 1 and "MISMATCH" in _row(bad.stdout, "tinyproj") and "FAILS" in bad.stdout


def test_bench_run_uses_the_readme_plugin_or_names_its_missing_file(plugin, tmp_path):
    mod, weights, env = plugin
    args = ["run", "--method", "vpr-ff3d", "--descriptor", "tinyproj", "--query", "night", "--seeds", "0",
            "--set", "dataset.route_fraction=0.12", "--workers", "1", "--out", tmp_path / "r",
            "--cache-dir", tmp_path / "c"]
    refused = run_bench(*args, env=env)
    assert refused.returncode == 2 and "tinyproj-768x128.npy" in refused.stderr
    assert not (tmp_path / "r").exists()
    (weights / "tinyproj").mkdir(parents=True)
    mod.make_weights(weights / "tinyproj" / "tinyproj-768x128.npy")
    done = run_bench(*args, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    from topobench.harness.store.results import iter_results

    (run,) = list(iter_results(tmp_path / "r"))
    assert run.run["descriptor"] == "tinyproj" and run.provenance["plugins"]["descriptor"]["weights_sha256"] == \
        mod.WEIGHTS.sha256
    assert 0.0 <= run.metrics["auc"] <= 1.0 and len(run.frames) > 10
