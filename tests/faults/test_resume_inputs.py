"""Resume reuses a finished run only while it matches its inputs: a dataset file whose content changed, a
synthetic world other than the one a stored result names, or a descriptor's / FF3D model's weights checksum
that changed make ``bench run`` recompute the run (one line says so); unchanged inputs are skipped."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.conftest import run_bench
from tests.datasets.fixtures import write_cold
from tests.faults.conftest import FAST_RUN, result_of
from topobench.harness.running.inputs import input_changes, weights_hashes

COLD_RUN = ["run", "--method", "allom", "--descriptor", "effnet-gem", "--dataset", "cold-aliasing", "--seeds", "0"]
RECOMPUTED = "run(s) recomputed: their inputs changed since they ran"


@pytest.fixture
def cold(tmp_path) -> Path:
    root = tmp_path / "cold"
    write_cold(root)
    return root


def _cold_run(bench, cold: Path, out: Path, workers: int = 1):
    proc = bench(*COLD_RUN, "--data-root", cold, "--workers", workers, "--out", out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def _query_image(cold: Path) -> Path:
    return sorted((cold / "freiburg" / "cold-freiburg_part_a_seq2_cloudy1" / "std_cam").glob("*.jpeg"))[3]


def test_a_changed_dataset_file_recomputes_the_run_and_an_unchanged_one_is_skipped(bench, cold, tmp_path):
    out = tmp_path / "r"
    _cold_run(bench, cold, out)
    first = result_of(out)
    assert isinstance(first["provenance"]["inputs"]["dataset"], str)
    stored = (next(out.glob("*/result.json"))).read_bytes()

    again = _cold_run(bench, cold, out)   # nothing changed: skipped, the stored result untouched
    assert "1 run(s) already finished" in again.stderr and RECOMPUTED not in again.stderr
    assert next(out.glob("*/result.json")).read_bytes() == stored

    img = np.full((48, 64, 3), 200, np.uint8)   # one query image replaced by other content, same name
    ok, jpg = cv2.imencode(".jpeg", img)
    _query_image(cold).write_bytes(jpg.tobytes())
    third = _cold_run(bench, cold, out)
    lines = [ln for ln in third.stderr.splitlines() if RECOMPUTED in ln]
    assert len(lines) == 1 and "1 run(s)" in lines[0] and "dataset cold-aliasing content" in lines[0], third.stderr
    assert "already finished" not in third.stderr
    second = result_of(out)     # the same run id (one directory), recomputed from the new inputs
    assert second["run"] == first["run"]
    assert second["provenance"]["inputs"]["dataset"] != first["provenance"]["inputs"]["dataset"]
    assert second["provenance"]["started"] >= first["provenance"]["started"]
    assert next(out.glob("*/result.json")).read_bytes() != stored


def test_changed_odometry_recomputes_the_run_through_the_worker_pool(bench, cold, tmp_path):
    out = tmp_path / "r"
    _cold_run(bench, cold, out, workers=2)
    first = result_of(out)
    odom = cold / "freiburg" / "seq2_cloudy2" / "odom_scans" / "odom.tdf"
    rows = odom.read_text().splitlines()
    parts = rows[4].split()   # an image-time sample (odd rows lie half-way between images)
    parts[8] = f"{float(parts[8]) + 0.05:.9f}"   # one odometry sample moved by 5 cm: the map's poses change
    rows[4] = " ".join(parts)
    odom.write_text("\n".join(rows) + "\n")
    proc = _cold_run(bench, cold, out, workers=2)
    assert f"1 {RECOMPUTED}" in proc.stderr, proc.stderr
    assert result_of(out)["provenance"]["inputs"]["dataset"] != first["provenance"]["inputs"]["dataset"]
    # recomputed from the new poses, map included (the map's cache key covers them): what a fresh cache gives
    fresh = bench(*COLD_RUN, "--data-root", cold, "--workers", 2, "--out", tmp_path / "fresh",
                  "--cache-dir", tmp_path / "fresh-cache")
    assert fresh.returncode == 0, fresh.stderr[-3000:]
    assert result_of(out)["metrics"] == result_of(tmp_path / "fresh")["metrics"]
    assert len(list((tmp_path / "cache" / "maps").glob("*/*"))) == 2       # the old map and the new one
    proc = _cold_run(bench, cold, out, workers=2)   # and now it matches again
    assert "1 run(s) already finished" in proc.stderr and RECOMPUTED not in proc.stderr


def test_a_result_of_another_world_is_recomputed_and_one_from_before_the_digest_is_reused(baseline, tmp_path):
    """Results written before the inputs digest existed (no ``provenance.inputs``) are compared by the
    dataset's fingerprint: the same world is reused, a result naming another world is recomputed."""
    out = tmp_path / "r"
    shutil.copytree(baseline, out)
    path = next(out.glob("*/result.json"))
    data = json.loads(path.read_text())
    data["provenance"].pop("inputs")               # the layout of an older result
    path.write_text(json.dumps(data))
    proc = run_bench(*FAST_RUN, "--out", out)
    assert proc.returncode == 0 and "1 run(s) already finished" in proc.stderr, proc.stderr[-3000:]
    assert RECOMPUTED not in proc.stderr and "inputs" not in json.loads(path.read_text())["provenance"]

    data["provenance"]["plugins"]["dataset"]["world"] = "0123456789abcdef"   # computed on another world
    path.write_text(json.dumps(data))
    proc = run_bench(*FAST_RUN, "--out", out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"1 {RECOMPUTED} (dataset synthetic-indoor fingerprint world 01234567… →" in proc.stderr, proc.stderr
    again = json.loads(path.read_text())
    assert again["provenance"]["plugins"]["dataset"]["world"] != "0123456789abcdef"
    assert again["metrics"] == json.loads((baseline / path.parent.name / "result.json").read_text())["metrics"]


@pytest.mark.parametrize("kind", ["descriptor", "ff3d"])
def test_a_changed_weights_checksum_recomputes_the_run(baseline, tmp_path, monkeypatch, capsys, kind):
    """The fingerprint of the run's descriptor (effnet-gem) or FF3D model (opencv-sfm) is made to name other
    weights than the stored result records: the run is recomputed; with the same checksum it is skipped."""
    from topobench.cli import main
    from topobench.plugins.descriptors.effnet_gem import EffNetGeM
    from topobench.plugins.ff3d.opencv_sfm import OpenCVSfM

    out = tmp_path / "r"
    shutil.copytree(baseline, out)
    path = next(out.glob("*/result.json"))
    data = json.loads(path.read_text())
    cls = EffNetGeM if kind == "descriptor" else OpenCVSfM
    real = cls.fingerprint.fget
    data["provenance"]["plugins"][kind]["weights_sha256"] = "a" * 64
    path.write_text(json.dumps(data))
    sha = {"v": "a" * 64}
    monkeypatch.setattr(cls, "fingerprint", property(lambda self: {**real(self), "weights_sha256": sha["v"]}))

    assert main([*FAST_RUN, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "1 run(s) already finished" in err and RECOMPUTED not in err, err
    sha["v"] = "b" * 64
    assert main([*FAST_RUN, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    name = "effnet-gem" if kind == "descriptor" else "opencv-sfm"
    assert f"1 {RECOMPUTED} ({kind} {name} weights_sha256 aaaaaaaa… → bbbbbbbb…)" in err, err
    assert json.loads(path.read_text())["provenance"]["plugins"][kind]["weights_sha256"] == "b" * 64


def test_input_changes_compares_digests_only():
    prov = {"plugins": {"dataset": {"name": "cold", "root": "/a", "K": [1]},
                        "descriptor": {"name": "d", "weights_sha256": "1" * 64, "state": "x"},
                        "ff3d": {"name": "f", "weights_sha256": "random-init"}},
            "inputs": {"dataset": "c" * 64}}
    same = dict(dataset_name="cold", digest="c" * 64, dataset_fp={"name": "cold", "root": "/b", "K": [2]},
                descriptor_fp={"name": "d", "weights_sha256": "1" * 64}, ff3d_fp={"name": "f",
                                                                                "weights_sha256": "2" * 64})
    # the digest decides for the dataset; "state" (learned in the run) and "random-init" are not compared
    assert input_changes(prov, **same) == []
    assert input_changes(prov, **{**same, "digest": "d" * 64}) == [
        f"dataset cold content (images, poses or odometry) {'c' * 8}… → {'d' * 8}…"]
    # a not yet loaded custom file is named by its path, not a digest: not compared
    assert input_changes(prov, **{**same, "descriptor_fp": {"name": "d", "weights_sha256": "/w.pt"}}) == []
    assert input_changes(prov, **{**same, "descriptor_fp": {"name": "d", "weights_sha256": "3" * 64}}) == [
        f"descriptor d weights_sha256 {'1' * 8}… → {'3' * 8}…"]
    # not determinable now (None): not compared; an older result without a digest: the fingerprint, path aside
    old = {"plugins": prov["plugins"]}
    assert input_changes(prov, **{**same, "digest": None, "dataset_fp": None}) == []
    assert input_changes(old, **{**same, "dataset_fp": {"name": "cold", "root": "/b", "K": [1]}}) == []
    assert input_changes(old, **same) == ["dataset cold fingerprint K [1] → [2]"]
    assert weights_hashes({"weights_sha256": f"{'a' * 64}+{'b' * 64}", "code_sha256": 3}) == {
        "weights_sha256": f"{'a' * 64}+{'b' * 64}"}
