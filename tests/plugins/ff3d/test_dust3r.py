"""The DUSt3R adapter (topobench.plugins.ff3d.dust3r) through stand-in modules of the dust3r package."""

import numpy as np

from tests.plugins.ff3d.stand_ins import StandInModel, check, stand_in, truth, weights_dir


def test_dust3r_runs_the_complete_pair_graph_and_global_alignment(monkeypatch, tmp_path):
    import torch

    from topobench.plugins.ff3d import catalog

    c2w = truth()
    log = {}

    class Scene:
        def compute_global_alignment(self, **kw):
            log["ga"] = kw
            log["grad"] = torch.is_grad_enabled() and not torch.is_inference_mode_enabled()

        def get_im_poses(self):
            return torch.from_numpy(c2w)

    def make_pairs(views, scene_graph, prefilter, symmetrize):
        log["graph"] = (scene_graph, symmetrize)
        return [(a, b) for a in views for b in views if a != b]

    def inference(pairs, model, device, batch_size, verbose):
        log["pairs"] = len(pairs)
        return pairs

    Cls, _ = StandInModel.maker(None)
    stand_in(monkeypatch, {"dust3r.model": {"AsymmetricCroCo3DStereo": Cls},
                            "dust3r.utils.image": {"load_images": lambda p, size, verbose: list(range(len(p)))},
                            "dust3r.image_pairs": {"make_pairs": make_pairs},
                            "dust3r.inference": {"inference": inference},
                            "dust3r.cloud_opt": {"global_aligner": lambda out, device, mode, verbose: Scene(),
                                                 "GlobalAlignerMode": type("M", (), {"PointCloudOptimizer": 1})}})
    out = catalog.create("dust3r", weights=weights_dir(tmp_path), device="cpu").infer(
        [np.zeros((240, 320, 3), np.uint8)] * 5)
    check(out, c2w)
    assert log["graph"] == ("complete", True) and log["pairs"] == 20
    assert log["ga"] == {"init": "mst", "niter": 300, "schedule": "cosine", "lr": 0.01} and log["grad"]
