"""The ZipMap adapter (topobench.plugins.ff3d.zipmap): the demo configuration, checkpoint loading (missing
tensors refused, unexpected ones counted), torch.compile policy, and its registration."""

import importlib.util

import numpy as np
import pytest

from tests.plugins.ff3d.stand_ins import check, stand_in, truth
from topobench.harness.errors import UserError
from topobench.plugins.ff3d import convert as C


def _zipmap_stand_in(monkeypatch, c2w):
    """A real (tiny) torch module under ZipMap's import path: its state dict loads for real, its forward
    records the input and calls a ``torch.compile``d function with a counting backend."""
    import torch

    seen = {"compiled": 0, "configs": []}

    def backend(gm, example_inputs):
        seen["compiled"] += 1
        return gm.forward

    @torch.compile(backend=backend)
    def ttt_update(x):   # stands for ZipMap's compiled test-time-training step
        return x * 2.0 + 1.0

    class ZipMap(torch.nn.Module):
        def __init__(self, **config):
            super().__init__()
            seen["configs"].append(config)
            self.camera_head = torch.nn.Linear(4, 9)
            self.depth_head = torch.nn.Linear(4, 2)

        def forward(self, images):
            seen["x"] = images
            ttt_update(torch.ones(3))
            return {"pose_enc": torch.zeros(1, images.shape[1], 9)}

    def decode(pose_enc, hw):
        seen["hw"] = tuple(hw)
        return torch.from_numpy(C.se3_inverse(c2w)[None, :, :3, :]), None   # ZipMap: camera-from-world

    stand_in(monkeypatch, {"zipmap.models.ZipMap": {"ZipMap": ZipMap},
                            "zipmap.utils.pose_enc": {"pose_encoding_to_extri_intri": decode}})
    return ZipMap, seen


def test_zipmap_adapter_builds_the_demo_config_inverts_w2c_and_loads_the_checkpoint(monkeypatch, tmp_path):
    import torch

    from topobench.plugins.ff3d import catalog

    c2w = truth()
    ZipMap, seen = _zipmap_stand_in(monkeypatch, c2w)
    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(tmp_path / "none"))
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf-home"))
    with pytest.raises(UserError, match=r"checkpoint_aff_inv\.pt.*huggingface\.co/coast01/ZipMap/resolve/main/"
                                        r"checkpoint_aff_inv\.pt"):
        catalog.create("zipmap")
    torch.manual_seed(1)
    net = ZipMap()
    model_sd = {k: v.clone() for k, v in net.state_dict().items()}
    ema_sd = {k: v + 1.0 for k, v in model_sd.items()}
    ckpt = tmp_path / "checkpoint_aff_inv.pt"
    torch.save({"model": model_sd, "ema": ema_sd, "epoch": 3}, ckpt)
    images = [np.full((240, 320, 3), 255, np.uint8)] * 5
    model = catalog.create("zipmap", weights=str(ckpt), device="cpu")
    out = model.infer(images)
    check(out, c2w)
    assert tuple(seen["x"].shape) == (1, 5, 3, 392, 518) and seen["hw"] == (392, 518) and float(seen["x"].max()) == 1
    cfg = seen["configs"][-1]
    assert cfg["other_config"]["affine_invariant"] is True and cfg["ttt_config"]["params"]["head_dim"] == 1024
    torch.testing.assert_close(model.model().camera_head.weight, model_sd["camera_head.weight"])
    assert seen["compiled"] == 0   # "auto" on CPU: the compiled layers run eagerly
    assert model.fingerprint["ema"] is False and len(model.fingerprint["weights_sha256"]) == 64
    # the EMA weights on request
    ema = catalog.create("zipmap", weights=str(ckpt), device="cpu", ema=True)
    torch.testing.assert_close(ema.model().camera_head.weight, ema_sd["camera_head.weight"])
    assert ema.fingerprint != model.fingerprint
    # the reference-view checkpoint runs with affine_invariant off
    ref = tmp_path / "checkpoint_with_ref_view.pt"
    torch.save({"model": model_sd}, ref)
    catalog.create("zipmap-ref", weights=str(ref), device="cpu").infer(images)
    assert seen["configs"][-1]["other_config"]["affine_invariant"] is False
    with pytest.raises(UserError, match="no 'ema'"):
        catalog.create("zipmap-ref", weights=str(ref), device="cpu", ema=True).infer(images)
    # "on" compiles even on CPU
    catalog.create("zipmap", weights=str(ckpt), device="cpu", compile="on").infer(images)
    assert seen["compiled"] == 1


def test_zipmap_refuses_missing_tensors_and_reports_unexpected_ones(monkeypatch, tmp_path, capsys):
    import torch

    from topobench.plugins.ff3d import catalog

    ZipMap, _ = _zipmap_stand_in(monkeypatch, truth())
    sd = ZipMap().state_dict()
    images = [np.zeros((240, 320, 3), np.uint8)] * 5
    extra = tmp_path / "extra.pt"
    torch.save({"model": {**sd, "nvs_head.weight": torch.zeros(3)}}, extra)   # a head this config does not build
    model = catalog.create("zipmap", weights=str(extra), device="cpu")
    model.infer(images)
    assert model.dropped == ["nvs_head.weight"]
    with pytest.raises(UserError, match="unexpected nvs_head.weight"):
        catalog.create("zipmap", weights=str(extra), device="cpu", unexpected="error").infer(images)
    short = tmp_path / "short.pt"
    torch.save({"model": {k: v for k, v in sd.items() if not k.startswith("depth_head")}}, short)
    with pytest.raises(UserError, match="missing depth_head.weight"):
        catalog.create("zipmap", weights=str(short), device="cpu").infer(images)
    with pytest.raises(UserError, match="ff3d.compile"):
        catalog.create("zipmap", weights=str(extra), compile="sometimes")
    # bench weights verify loads it through the adapter (in process: the stand-in package lives here)
    from topobench.cli import main

    (tmp_path / "w" / "zipmap").mkdir(parents=True)
    (tmp_path / "w" / "zipmap" / "checkpoint_aff_inv.pt").write_bytes(short.read_bytes())
    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(tmp_path / "w"))
    assert main(["weights", "verify", "--preset", "zipmap"]) == 1
    assert "FAILS" in capsys.readouterr().out
    (tmp_path / "w" / "zipmap" / "checkpoint_aff_inv.pt").write_bytes(extra.read_bytes())
    assert main(["weights", "verify", "--preset", "zipmap"]) == 0
    assert "1 the configuration does not build dropped (e.g. nvs_head.weight)" in capsys.readouterr().out


def test_zipmap_presets_are_registered_with_their_keys(monkeypatch):
    from topobench.harness.host.registry import build_registry

    reg = build_registry(entry_points=False)
    for preset in ("zipmap", "zipmap-ref"):
        entry = reg.get("ff3d", preset)
        conf = entry.default_conf()
        assert conf["preset"] == preset and {"ema", "compile", "unexpected", "random_init", "config"} <= set(conf)
        if importlib.util.find_spec("zipmap") is None:
            assert entry.status_text().startswith("needs package: git clone https://github.com/TooCoolLa/ZipMap")
