"""The π³ / π³-X adapter (topobench.plugins.ff3d.pi3) through stand-in modules of the pi3 package."""

import numpy as np

from tests.plugins.ff3d.stand_ins import StandInModel, check, stand_in, truth, weights_dir
from topobench.plugins.ff3d.base import pi3_size


def test_pi3_adapters_reanchor_c2w_and_respect_the_pixel_limit(monkeypatch, tmp_path):
    import torch

    from topobench.plugins.ff3d import catalog

    c2w = truth()
    Cls, holder = StandInModel.maker(lambda x: {"camera_poses": torch.from_numpy(c2w)[None]})
    stand_in(monkeypatch, {"pi3.models.pi3": {"Pi3": Cls}, "pi3.models.pi3x": {"Pi3X": Cls}})
    images = [np.zeros((240, 320, 3), np.uint8)] * 5
    for preset in ("pi3", "pi3x"):
        (tmp_path / preset).mkdir()
        out = catalog.create(preset, weights=weights_dir(tmp_path / preset), device="cpu").infer(images)
        check(out, c2w)
    W, H = pi3_size(320, 240)
    assert W % 14 == 0 and H % 14 == 0 and W * H <= 255_000 and abs(W / H - 4 / 3) < 0.05
    assert tuple(holder["model"].seen[0].shape) == (1, 5, 3, H, W)
    assert getattr(holder["model"], "multimodal", True) is False   # π³-X's multimodal branches switched off
