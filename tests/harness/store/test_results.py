"""Result schema: atomic writes, run ids from the resolved config, validated reads."""

import json
import os

import pandas as pd
import pytest

from topobench.harness.errors import UserError
from topobench.harness.host.config import resolve
from topobench.harness.store import results as R


def _result(cfg=None, seed=0):
    run = R.make_run("ours", "densevlad", "opencv-sfm", "synthetic-indoor", "night", seed, cfg or {"a": 1})
    return R.RunResult(run, {"auc": 0.5}, {"total_s": 1.0}, {"topobench_version": "x"})


def test_run_id_follows_config():
    a, b, c = _result({"a": 1}), _result({"a": 1}), _result({"a": 2})
    assert a.run_id == b.run_id != c.run_id
    assert a.run_id.startswith("ours_densevlad_opencv-sfm_synthetic-indoor_night_s0_")
    assert _result(seed=None).run_id.count("_det_") == 1


def test_write_read_roundtrip(tmp_path):
    res = _result()
    path = R.write_result(tmp_path, res, pd.DataFrame({"index": [0, 1], "e_p": [0.1, 0.2]}))
    back = R.read_result(path)
    assert back.run == json.loads(json.dumps(res.run)) and back.metrics == {"auc": 0.5}
    assert list(back.frames["e_p"]) == [0.1, 0.2]
    assert R.find_existing(tmp_path, res.run) == path
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp")]


def test_full_disk_while_writing_is_a_clear_error_and_leaves_nothing(tmp_path):
    import errno

    class FullDisk(pd.DataFrame):
        def to_csv(self, path, *a, **k):  # half a file, then the disk is full
            with open(path, "w") as fh:
                fh.write("x\n1")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with pytest.raises(UserError, match="No space left on device.*nothing was written"):
        R.write_result(tmp_path, _result(), FullDisk({"x": [1]}))
    assert list(tmp_path.iterdir()) == []
    # a rerun that hits a full disk keeps the previous result intact
    good = R.write_result(tmp_path, _result(), pd.DataFrame({"e_p": [0.1]}))
    with pytest.raises(UserError):
        R.write_result(tmp_path, _result(), FullDisk({"x": [1]}))
    assert [p.name for p in tmp_path.iterdir()] == [good.name]
    assert list(R.read_result(good).frames["e_p"]) == [0.1]


def test_pack_and_publish_roundtrip(tmp_path):
    path = R.write_result(tmp_path / "a", _result(), pd.DataFrame({"e_p": [0.1, 0.2]}))
    back = R.publish_result(tmp_path / "b", path.name, R.pack_result(path))
    assert back.run == R.read_result(path).run and list(back.frames["e_p"]) == [0.1, 0.2]
    assert (tmp_path / "b" / path.name / "frames.csv").read_bytes() == (path / "frames.csv").read_bytes()


def test_unknown_schema_rejected(tmp_path):
    (tmp_path / "result.json").write_text(json.dumps({"schema": 2}))
    with pytest.raises(UserError, match="schema 2"):
        R.read_result(tmp_path)


def test_config_overrides_typed():
    core, plugin = resolve({"filter.n_particles": "500", "filter.alpha": "0.3", "descriptor.dim": "64"},
                           {"descriptor": {"dim": 512}})
    assert core["filter"]["n_particles"] == 500 and core["filter"]["alpha"] == 0.3
    assert plugin["descriptor"] == {"dim": 64}
    with pytest.raises(UserError, match="unknown config key 'ff3d.x'"):
        resolve({"ff3d.x": "1"}, {"ff3d": {}})
