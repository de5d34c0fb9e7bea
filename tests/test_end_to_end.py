"""The runner end to end on a tiny synthetic world (route_fraction 0.12) with stub plugins: an FF3D model that
always fails, a one-frame map, a query longer than the map (the CLI end to end: tests/cli/)."""

from pathlib import Path

import numpy as np
import pytest

from topobench.harness.host.registry import build_registry
from topobench.harness.running.runner import RunSpec, execute_run
from topobench.harness.specs import Dataset, FF3DFailure, FF3DModel, Sequence
from topobench.harness.store.cache import Cache


class AlwaysFails(FF3DModel):
    """Test stub (not a registered plugin): an FF3D model that never produces poses."""

    name = "always-fails"
    input_size = (320, 240)

    def infer(self, images, intrinsics=None):
        raise FF3DFailure("simulated failure")


def _registry_with_stubs(single_frame_root: Path):
    reg = build_registry(entry_points=False)
    reg.add_ff3d("always-fails", AlwaysFails)

    class OneFrame(Dataset):
        name = "one-frame"

        def __init__(self):
            from topobench.datasets.synthetic.renderer import Camera

            self.full = reg.create("dataset", "synthetic-indoor", route_fraction=0.12)
            f0 = self.full.map_sequences()[0].frames[0]
            self._map = [Sequence("map", [f0], Camera().K)]

        def map_sequences(self):
            return self._map

        def query_sequences(self):
            return self.full.query_sequences()

    reg.add_dataset("one-frame", OneFrame)
    return reg


@pytest.mark.parametrize("method", ["ours", "vpr-ff3d"])
def test_ff3d_failing_on_every_frame_still_finishes(tmp_path, method):
    reg = _registry_with_stubs(tmp_path)
    spec = RunSpec(method, "densevlad", "always-fails", "synthetic-indoor", "night", 0 if method == "ours" else None,
                   {"dataset.route_fraction": "0.12"})
    r = execute_run(spec, out_dir=tmp_path, cache=Cache(), registry=reg)
    key = "metric_failed" if method == "ours" else "fallback"
    assert r.metrics[key] == r.metrics["n_frames"] + 1  # every frame, the initial one included
    assert np.isfinite(r.metrics["ep_mean"])


@pytest.mark.parametrize("method", ["ours", "allom", "vpr-ff3d"])
def test_single_map_frame_dataset(tmp_path, method):
    reg = _registry_with_stubs(tmp_path)
    spec = RunSpec(method, "densevlad", None if method == "allom" else "opencv-sfm", "one-frame", "night",
                   None if method == "vpr-ff3d" else 0, {})
    try:
        r = execute_run(spec, out_dir=tmp_path, cache=Cache(), registry=reg)
    except Exception as exc:  # a clear, one-line reason is acceptable; a crash deep in numpy is not
        assert "map" in str(exc).lower() and len(str(exc).splitlines()) == 1, exc
        return
    assert r.metrics["n_frames"] > 0 and np.isfinite(r.metrics["ep_mean"])


def test_query_longer_than_the_map_finishes(tmp_path):
    """A query that drives past the end of the map (map: 12 % of the route, query: 25 %) still finishes."""
    reg = build_registry(entry_points=False)

    class ShortMap(Dataset):
        name = "short-map"

        def __init__(self):
            self.small = reg.create("dataset", "synthetic-indoor", route_fraction=0.12)
            self.large = reg.create("dataset", "synthetic-indoor", route_fraction=0.25)

        def map_sequences(self):
            return self.small.map_sequences()

        def query_sequences(self):
            return self.large.query_sequences()

    reg.add_dataset("short-map", ShortMap)
    for method, seed in (("ours", 0), ("vpr-ff3d", None), ("allom", 0)):
        spec = RunSpec(method, "densevlad", None if method == "allom" else "opencv-sfm", "short-map", "night", seed,
                       {})
        r = execute_run(spec, out_dir=tmp_path, cache=Cache(), registry=reg)
        assert r.metrics["n_frames"] > 40 and np.isfinite(r.metrics["ep_mean"])


def test_vpr_ff3d_is_bit_identical_across_seeds(tmp_path):
    reg = build_registry(entry_points=False)
    frames = []
    for seed in (0, 7):
        spec = RunSpec("vpr-ff3d", "densevlad", "opencv-sfm", "synthetic-indoor", "night", seed,
                       {"dataset.route_fraction": "0.12"})
        r = execute_run(spec, out_dir=tmp_path / str(seed), cache=Cache(), registry=reg)
        frames.append(r.frames[["x", "y", "yaw"]].to_numpy())
    np.testing.assert_array_equal(frames[0], frames[1])
