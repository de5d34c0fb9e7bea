"""The MapAnything adapter (topobench.plugins.ff3d.mapanything) through stand-in modules of its package."""

import numpy as np

from tests.plugins.ff3d.stand_ins import check, stand_in, truth, weights_dir


def test_mapanything_adapter_reads_per_view_c2w(monkeypatch, tmp_path):
    import torch

    from topobench.plugins.ff3d import catalog

    c2w = truth()
    seen = {}

    class MA:
        @staticmethod
        def from_pretrained(path):
            return MA()

        def eval(self):
            return self

        def to(self, d):
            return self

        def infer(self, views, **kw):
            seen.update(kw, n=len(views), norm=views[0]["data_norm_type"])
            return [{"camera_poses": torch.from_numpy(c2w[i])[None]} for i in range(len(views))]

    stand_in(monkeypatch, {"mapanything.models": {"MapAnything": MA},
                            "mapanything.utils.image": {"preprocess_inputs": lambda views: views}})
    out = catalog.create("mapanything", weights=weights_dir(tmp_path), device="cpu").infer(
        [np.zeros((240, 320, 3), np.uint8)] * 5)
    check(out, c2w)
    assert seen["n"] == 5 and seen["norm"] == ["dinov2"] and seen["use_amp"] is False and seen["amp_dtype"] == "fp32"
