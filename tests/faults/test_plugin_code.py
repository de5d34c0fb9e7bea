"""Issue 29, "caches and results that follow plugin code": provenance.plugins records every plugin's distribution
and version, and the descriptor / FF3D caches key on them; an edited plugin from an editable install (keyed on its
source's hash) is recomputed by --rerun instead of being served its old outputs. Built-ins stay keyed as before."""

from __future__ import annotations

import json
import os
import textwrap
from pathlib import Path

import pytest

from tests.conftest import ROOT, run_bench
from tests.faults.conftest import SMALL

PLUGIN = """
from topobench import hookimpl
from tests.faults.hostile import HostileDescriptor, HostileFF3D

class Desc(HostileDescriptor):
    pass

class Model(HostileFF3D):
    pass

@hookimpl
def topobench_register(registry):
    registry.add_descriptor("editable-desc", Desc)
    registry.add_ff3d("editable-ff3d", Model)
"""


def _install(site: Path, *, editable: bool, version: str = "0.1") -> dict[str, str]:
    pkg = site / "editplug"
    pkg.mkdir(parents=True, exist_ok=True)
    (pkg / "__init__.py").write_text(textwrap.dedent(PLUGIN))
    for old in site.glob("editplug-*.dist-info"):
        for f in old.iterdir():
            f.unlink()
        old.rmdir()
    info = site / f"editplug-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: editplug\nVersion: {version}\n")
    (info / "entry_points.txt").write_text("[topobench]\neditplug = editplug\n")
    if editable:
        (info / "direct_url.json").write_text(json.dumps({"url": pkg.as_uri(), "dir_info": {"editable": True}}))
    return {"PYTHONPATH": f"{site}{os.pathsep}{ROOT}"}


def _run(env, out, *extra):
    proc = run_bench("run", "--method", "vpr-ff3d", "--descriptor", "editable-desc", "--ff3d", "editable-ff3d",
                     "--query", "night", "--seeds", "0", "--workers", "1", *SMALL, "--out", out, *extra, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = [p for p in Path(out).iterdir() if (p / "result.json").exists()]
    return json.loads((runs[0] / "result.json").read_text())


def test_an_edited_editable_plugin_is_recomputed_by_rerun(tmp_path, world):
    site = tmp_path / "site"
    env = _install(site, editable=True)
    first = _run(env, tmp_path / "out")
    packages = first["provenance"]["plugins"]["packages"]
    assert packages["ff3d"]["package"] == "editplug" and packages["ff3d"]["version"] == "0.1"
    assert len(packages["descriptor"]["source_sha256"]) == 64
    assert packages["method"] == {"package": "topobench", "version": packages["method"]["version"]}
    again = _run(env, tmp_path / "out", "--rerun")             # unchanged code: the caches serve it
    assert again["timing"]["ff3d_cache_hits"] == again["timing"]["ff3d_calls"] > 0
    (site / "editplug" / "__init__.py").write_text(textwrap.dedent(PLUGIN) + "# edited\n")
    edited = _run(env, tmp_path / "out", "--rerun")
    assert edited["timing"]["ff3d_cache_hits"] == 0            # before: every call served from the old code's cache
    assert edited["timing"]["ff3d_calls"] > 0
    new = edited["provenance"]["plugins"]["packages"]
    assert new["ff3d"]["source_sha256"] != packages["ff3d"]["source_sha256"]


def test_a_released_plugin_is_keyed_on_its_version(tmp_path, world):
    site = tmp_path / "site"
    env = _install(site, editable=False, version="1.0")
    first = _run(env, tmp_path / "out")
    assert first["provenance"]["plugins"]["packages"]["ff3d"] == {"package": "editplug", "version": "1.0"}
    env = _install(site, editable=False, version="1.1")
    bumped = _run(env, tmp_path / "out", "--rerun")
    assert bumped["timing"]["ff3d_cache_hits"] == 0
    assert bumped["provenance"]["plugins"]["packages"]["ff3d"]["version"] == "1.1"


@pytest.mark.parametrize("kind", ["descriptor", "ff3d"])
def test_built_ins_keep_their_keys(kind):
    from topobench.harness.host.registry import build_registry
    from topobench.harness.running.boundary import CheckedFF3D, code_fingerprint

    reg = build_registry(entry_points=False)
    name = "densevlad" if kind == "descriptor" else "opencv-sfm"
    obj = reg.create(kind, name)
    assert code_fingerprint(obj) == obj.fingerprint
    if kind == "ff3d":
        assert CheckedFF3D(obj).fingerprint == obj.fingerprint
    assert reg.get(kind, name).code_identity()["package"] == "topobench"
