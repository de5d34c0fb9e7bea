"""The VGGT adapter (topobench.plugins.ff3d.vggt) through stand-in modules of the vggt package."""

import numpy as np
import pytest

from tests.plugins.ff3d.stand_ins import StandInModel, check, stand_in, truth, weights_dir
from topobench.harness.errors import UserError
from topobench.plugins.ff3d import convert as C
from topobench.plugins.ff3d.base import vggt_size


def test_vggt_adapter_inverts_w2c_and_feeds_518_wide_unit_range_images(monkeypatch, tmp_path):
    import torch

    from topobench.plugins.ff3d import catalog

    c2w = truth()
    Cls, holder = StandInModel.maker(lambda x: {"pose_enc": torch.zeros(1, x.shape[1], 9)})
    decode_calls = []

    def decode(pose_enc, hw):
        decode_calls.append(tuple(hw))
        return torch.from_numpy(C.se3_inverse(c2w)[None, :, :3, :]), None   # VGGT: camera-from-world

    stand_in(monkeypatch, {"vggt.models.vggt": {"VGGT": Cls}, "vggt.utils.pose_enc": {"pose_encoding_to_extri_intri":
                                                                                      decode}})
    images = [np.full((240, 320, 3), 255, np.uint8)] * 5
    model = catalog.create("vggt", weights=weights_dir(tmp_path), device="cpu")
    out = model.infer(images)
    check(out, c2w)
    x = holder["model"].seen[0]
    assert tuple(x.shape) == (1, 5, 3, 392, 518) and decode_calls == [(392, 518)] and float(x.max()) == 1.0
    assert holder["path"].endswith("hf")
    assert vggt_size(320, 480) == (518, 784, 518)   # portrait: centre-cropped to 518


def test_vggt_loads_the_demos_model_pt_strictly_into_vggt(monkeypatch, tmp_path):
    """The official demos load huggingface.co/facebook/VGGT-1B's model.pt into VGGT(); --set
    ff3d.weights=model.pt does the same, strictly."""
    import torch

    from topobench.plugins.ff3d import catalog

    class VGGT(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.camera_head = torch.nn.Linear(3, 9)

        @classmethod
        def from_pretrained(cls, path):
            raise AssertionError("a model.pt is not a from_pretrained folder")

        def forward(self, x):
            return {"pose_enc": torch.zeros(1, x.shape[1], 9)}

    c2w = truth()
    stand_in(monkeypatch, {"vggt.models.vggt": {"VGGT": VGGT}, "vggt.utils.pose_enc": {
        "pose_encoding_to_extri_intri": lambda enc, hw: (torch.from_numpy(C.se3_inverse(c2w)[None, :, :3, :]), None)}})
    torch.manual_seed(3)
    sd = VGGT().state_dict()
    torch.save(sd, tmp_path / "model.pt")
    model = catalog.create("vggt", weights=str(tmp_path / "model.pt"), device="cpu")
    check(model.infer([np.zeros((240, 320, 3), np.uint8)] * 5), c2w)
    torch.testing.assert_close(model.model().camera_head.weight, sd["camera_head.weight"])
    assert len(model.fingerprint["weights_sha256"]) == 64
    torch.save({k: v for k, v in sd.items() if k != "camera_head.bias"}, tmp_path / "short.pt")
    with pytest.raises(UserError, match="missing camera_head.bias"):
        catalog.create("vggt", weights=str(tmp_path / "short.pt"), device="cpu").model()
