"""Issue 29, "plugin contracts checked at the boundary" and "bounded work": what a descriptor, an FF3D model and a
method hand the harness is checked once per call (today these runs were scored as valid, exit 0), and a plugin
call past its timeout fails the run, naming the plugin and the call."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.faults import hostile
from topobench.harness.host.registry import build_registry
from topobench.harness.running.runner import RunSpec, execute_run
from topobench.harness.store.cache import Cache

SMALL = {"dataset.route_fraction": "0.12", "dataset.width": "64", "dataset.height": "48"}


@pytest.fixture(scope="module")
def reg():
    r = build_registry(entry_points=False)
    r.add_descriptor("hostile-desc", hostile.HostileDescriptor)
    r.add_ff3d("hostile-ff3d", hostile.HostileFF3D)
    r.add_method("hostile-method", hostile.HostileMethod)
    return r


def _run(reg, tmp_path, *, method="vpr-ff3d", descriptor="hostile-desc", ff3d="hostile-ff3d", **sets):
    spec = RunSpec(method, descriptor, ff3d, "synthetic-indoor", "night", None,
                   {**SMALL, **{k.replace("__", "."): str(v) for k, v in sets.items()}})
    return execute_run(spec, out_dir=tmp_path / "out", cache=Cache(), registry=reg, rerun=True)


def _contract_error(reg, tmp_path, **kw) -> str:
    from topobench.harness.running.boundary import PluginContractError

    with pytest.raises(PluginContractError) as info:
        _run(reg, tmp_path, **kw)
    text = str(info.value)
    assert "\n" not in text
    return text


def test_the_hostile_plugins_are_valid_when_they_keep_the_contract(reg, tmp_path):
    r = _run(reg, tmp_path)
    assert r.metrics["n_frames"] > 3 and np.isfinite(r.metrics["ep_mean"])


@pytest.mark.parametrize(("mode", "words"), [
    ("nan", "non-finite"), ("inf", "non-finite"), ("zero", "all-zero"), ("int8", "dtype int8"),
    ("unnormed", "not unit-norm"), ("grow", "dimension"), ("short", "shape")])
def test_a_descriptor_that_breaks_its_contract_stops_the_run(reg, tmp_path, mode, words):
    text = _contract_error(reg, tmp_path, descriptor__mode=mode)
    assert text.startswith("descriptor 'hostile-desc'") and words in text, text


@pytest.mark.parametrize(("mode", "words"), [
    ("nonfinite", "non-finite"), ("sheared", "not orthonormal"), ("views", "shape")])
def test_an_ff3d_model_that_breaks_its_contract_stops_the_run(reg, tmp_path, mode, words):
    text = _contract_error(reg, tmp_path, ff3d__mode=mode)
    assert text.startswith("ff3d 'hostile-ff3d'") and words in text, text


@pytest.mark.parametrize(("mode", "words"), [
    ("fewer", "yielded 3 estimate(s)"), ("repeat", "a second time"), ("unknown", "frame 99999"),
    ("nanpose", "finite (x, y, yaw)")])
def test_a_method_that_breaks_its_contract_stops_the_run(reg, tmp_path, mode, words):
    text = _contract_error(reg, tmp_path, method="hostile-method", method__mode=mode)
    assert text.startswith("method 'hostile-method'") and words in text, text


def test_a_hanging_ff3d_call_times_out_naming_plugin_and_call(reg, tmp_path):
    from topobench.harness.running.boundary import PluginTimeout

    t0 = time.monotonic()
    with pytest.raises(PluginTimeout, match=r"ff3d 'hostile-ff3d': infer\(\) ran past its timeout of 0.5 s"):
        _run(reg, tmp_path, ff3d__mode="hang", timeout__ff3d=0.5)
    assert time.monotonic() - t0 < 30


def test_a_hanging_describe_times_out(reg, tmp_path):
    from topobench.harness.running.boundary import PluginTimeout

    with pytest.raises(PluginTimeout, match=r"descriptor 'hostile-desc': describe\(\) ran past"):
        _run(reg, tmp_path, descriptor__mode="hang", timeout__descriptor=0.3)


def test_timeouts_are_validated_shown_and_not_part_of_a_run_id(reg):
    from topobench.harness.errors import UserError
    from topobench.harness.host.config import format_config, resolve
    from topobench.harness.running.runner import planned_run

    with pytest.raises(UserError, match="timeout.ff3d"):
        resolve({"timeout.ff3d": "-1"})
    assert "timeout.method = 600.0    # a finite number in [0, 86400]" in format_config(resolve({})[0])
    base = RunSpec.probe("vpr-ff3d", "effnet-gem", "opencv-sfm", "synthetic-indoor", {})
    other = RunSpec.probe("vpr-ff3d", "effnet-gem", "opencv-sfm", "synthetic-indoor", {"timeout.ff3d": "5"})
    assert planned_run(base, reg)["config_hash"] == planned_run(other, reg)["config_hash"]


def test_descriptor_rows_served_from_a_cache_are_checked_too(reg, tmp_path, monkeypatch):
    """A cache written before these checks (here: with the per-call check switched off) still holds NaN rows."""
    from topobench.harness.running import boundary

    monkeypatch.setattr(boundary, "check_descriptors", lambda d, n, out: out)
    with pytest.raises(boundary.PluginContractError, match="the map descriptors have non-finite"):
        _run(reg, tmp_path, descriptor__mode="nan", descriptor__dim=24)


def test_ff3d_outputs_served_from_a_cache_are_checked_too(reg, tmp_path, monkeypatch):
    from topobench.harness.running import boundary

    unchecked = boundary.check_ff3d_output
    monkeypatch.setattr(boundary, "check_ff3d_output", lambda name, n, out: out)
    first = _run(reg, tmp_path, ff3d__mode="sheared", descriptor__dim=20)     # scored, its outputs cached
    assert first.timing["ff3d_calls"] > 0
    monkeypatch.setattr(boundary, "check_ff3d_output", unchecked)
    with pytest.raises(boundary.PluginContractError, match="not orthonormal"):
        _run(reg, tmp_path, ff3d__mode="sheared", descriptor__dim=20)


def test_a_call_that_swallows_its_alarms_still_fails_as_timed_out(reg, tmp_path):
    from topobench.harness.running.boundary import PluginTimeout

    t0 = time.monotonic()
    with pytest.raises(PluginTimeout, match="ran past its timeout of 0.3 s"):
        _run(reg, tmp_path, ff3d__mode="swallow", timeout__ff3d=0.3)
    assert time.monotonic() - t0 < 60
