"""The Fast3R adapter (topobench.plugins.ff3d.fast3r) through stand-in modules of the fast3r package."""

import numpy as np

from tests.plugins.ff3d.stand_ins import StandInModel, check, fast3r_inference, stand_in, truth, weights_dir


def test_fast3r_identity_marker_is_a_failed_view(monkeypatch, tmp_path):
    from topobench.plugins.ff3d import catalog

    c2w = truth()
    returned = [c2w[i] for i in range(5)]
    returned[3] = np.eye(4)   # Fast3R's failed PnP
    Cls, holder = StandInModel.maker(None)
    calls = {}

    class Module:
        @staticmethod
        def load_for_inference(model):
            calls["prepared"] = True

        @staticmethod
        def estimate_camera_poses(preds, **kw):
            calls.update(kw)
            return [returned], None

    def load_images(paths, size, verbose):
        calls["files"] = [Path(p).name for p in paths]
        assert all(Path(p).exists() for p in paths)
        return [{"img": None, "idx": i, "instance": str(i)} for i in range(len(paths))]   # upstream's keys

    from pathlib import Path

    stand_in(monkeypatch, {"fast3r.models.fast3r": {"Fast3R": Cls},
                            "fast3r.models.multiview_dust3r_module": {"MultiViewDUSt3RLitModule": Module},
                            "fast3r.dust3r.inference_multiview": {"inference": fast3r_inference},
                            "fast3r.dust3r.utils.image": {"load_images": load_images}})
    out = catalog.create("fast3r", weights=weights_dir(tmp_path), device="cpu").infer(
        [np.zeros((240, 320, 3), np.uint8)] * 5)
    assert np.isnan(out.poses[3]).all() and out.confidence[3] == 0
    check(out, np.stack(returned))
    assert calls["prepared"] and calls["files"] == [f"{i:04d}.png" for i in range(5)]
    assert calls["focal_length_estimation_method"] == "first_view_from_global_head"
