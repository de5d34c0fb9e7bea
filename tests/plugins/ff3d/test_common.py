"""What the FF3D adapters share (topobench.plugins.ff3d.base, common): clear errors without package or
weights, random-init builds, ``bench run`` refusing an unavailable model before any work, ``bench perf ff3d``."""

import importlib.util

import numpy as np
import pytest

from tests.plugins.ff3d.stand_ins import StandInModel, check, stand_in, truth
from topobench.harness.errors import UserError


def test_bench_perf_ff3d_reports_latency_with_device_and_dtype(tmp_path):
    import json

    from tests.conftest import run_bench

    proc = run_bench("perf", "ff3d", "--ff3d", "opencv-sfm", "--views", "4", "--repeat", "2", "--json",
                     tmp_path / "lat.json")
    assert proc.returncode == 0, proc.stderr
    (row,) = json.loads((tmp_path / "lat.json").read_text())
    assert row["model"] == "opencv-sfm" and row["views"] == 4 and row["repeat"] == 2
    assert row["device"] == "cpu" and row["dtype"] == "float32" and row["weights"] == "loaded"
    assert 0 < row["min_ms"] <= row["median_ms"] <= row["max_ms"]
    assert "median [ms]" in proc.stdout
    bad = run_bench("perf", "ff3d", "--set", "filter.alpha=0.5")   # not an FF3D key
    assert bad.returncode == 2 and "ff3d.KEY=VALUE" in bad.stderr


def test_hub_adapters_without_package_or_weights_say_what_to_do(tmp_path, monkeypatch):
    from topobench.plugins.ff3d import catalog

    for preset in ("vggt", "pi3x", "mapanything", "fast3r", "dust3r", "zipmap"):
        if importlib.util.find_spec(catalog.PRESETS[preset].package) is None:
            with pytest.raises(UserError, match="install it with"):
                catalog.create(preset)
    Cls, _ = StandInModel.maker(None)
    stand_in(monkeypatch, {"pi3.models.pi3": {"Pi3": Cls}})
    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(tmp_path))
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf-home"))
    with pytest.raises(UserError, match=r"pi3 needs its weights model\.safetensors.*huggingface\.co/yyfz233/Pi3"):
        catalog.create("pi3")


def test_random_init_builds_the_documented_architecture_without_weights(monkeypatch, tmp_path):
    import json

    import torch

    from topobench.plugins.ff3d import catalog

    built = []

    class Net(torch.nn.Module):
        def __init__(self, **kw):
            super().__init__()
            built.append(kw)
            self.w = torch.nn.Linear(2, 2)

        def forward(self, x):
            return {"camera_poses": torch.from_numpy(truth())[None]}

    stand_in(monkeypatch, {"pi3.models.pi3x": {"Pi3X": Net}, "vggt.models.vggt": {"VGGT": Net},
                            "vggt.utils.pose_enc": {"pose_encoding_to_extri_intri": None},
                            "mapanything.models": {"MapAnything": Net},
                            "mapanything.utils.image": {"preprocess_inputs": None}})
    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(tmp_path / "none"))
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf-home"))
    a = catalog.create("pi3x", random_init=True, device="cpu")   # no weights anywhere: not an error
    check(a.infer([np.zeros((240, 320, 3), np.uint8)] * 5), truth())
    assert built == [{"use_multimodal": False}]
    b = catalog.create("pi3x", random_init=True, device="cpu")
    torch.testing.assert_close(a.model().w.weight, b.model().w.weight)   # seeded: the same network twice
    assert a.fingerprint["weights_sha256"] == "random-init" and a.random_init
    catalog.create("vggt", random_init=True, device="cpu").model()   # VGGT-1B is VGGT()'s defaults
    assert built[-1] == {}
    # MapAnything's released configuration is not known without its config.json: say so
    with pytest.raises(UserError, match=r"ff3d\.config=config\.json.*huggingface\.co/facebook/map-anything"):
        catalog.create("mapanything", random_init=True)
    cfg = tmp_path / "config.json"
    cfg.write_text(json.dumps({"img_size": 518, "embed_dim": 1024}))
    catalog.create("vggt", random_init=True, config=str(cfg), device="cpu").model()
    assert built[-1] == {"img_size": 518, "embed_dim": 1024}
    cfg.write_text("[1, 2]")
    with pytest.raises(UserError, match="not an object"):
        catalog.create("vggt", random_init=True, config=str(cfg))


def test_bench_run_refuses_an_unavailable_ff3d_before_any_work(tmp_path):
    """Like a descriptor without weights: an FF3D model without its package or with a bad key stops the run
    with one message before the dataset is generated or anything is written; allom alone needs no FF3D."""
    from tests.conftest import run_bench

    out = tmp_path / "r"
    missing = run_bench("run", "--method", "ours", "--ff3d", "zipmap", "--out", out, "--cache-dir", tmp_path / "c")
    if importlib.util.find_spec("zipmap") is None:
        assert missing.returncode == 2 and "install it with: git clone https://github.com/TooCoolLa/ZipMap" in \
            missing.stderr
    bad = run_bench("run", "--method", "ours", "--ff3d", "opencv-sfm", "--set", "ff3d.robust=sometimes",
                    "--out", out, "--cache-dir", tmp_path / "c")
    assert bad.returncode == 2 and "robust" in bad.stderr
    assert not out.exists() and not (tmp_path / "c").exists()
    shown = run_bench("run", "--method", "allom", "--ff3d", "zipmap", "--show-config")
    assert shown.returncode == 0


def test_install_hints_pin_the_verified_upstream_commits():
    """``bench plugins NAME`` and the missing-package error tell the install command at the commit each family
    was verified against (README "Verified against upstream"), croco's and DINOv2's hub code included."""
    from topobench.harness.host.registry import build_registry
    from topobench.plugins.ff3d.catalog import HUB_PRESETS

    pins = {"vggt": ["44b3afbd"], "pi3": ["9fa3ddb"], "pi3x": ["9fa3ddb"], "mapanything": ["f7ebafb", "b8931f7"],
            "fast3r": ["33104d4"], "dust3r": ["4c24a6e", "d7de070"], "zipmap": ["774349a"], "zipmap-ref": ["774349a"]}
    assert set(pins) == set(HUB_PRESETS)
    reg = build_registry(entry_points=False)
    for name, commits in pins.items():
        assert all(c in HUB_PRESETS[name].install for c in commits), name
        if importlib.util.find_spec(HUB_PRESETS[name].package) is None:
            assert all(c in reg.get("ff3d", name).status_text() for c in commits), name
