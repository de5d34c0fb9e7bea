"""The GitHub-installed FF3D adapters through the plugin conformance check (topobench.testing.check_ff3d), each
network replaced by one that answers with the true cameras in the family's native convention."""

import numpy as np
import pytest

from tests.plugins.ff3d.stand_ins import camera_c2w, fast3r_inference, random_rigid, stand_in, weights_dir
from topobench.plugins.ff3d import convert as C


def _oracle_modules(preset, c2w_model):
    """Stand-in modules for ``preset`` whose network answers with ``c2w_model`` (an arbitrary frame and scale)
    in the family's native convention — so the plugin conformance check exercises the adapter's whole path
    (input, native decode, w2c/c2w, re-anchoring, validation) without the real network."""
    import torch

    w2c = torch.from_numpy(C.se3_inverse(c2w_model))
    c2w = torch.from_numpy(c2w_model)

    class Net(torch.nn.Module):
        def __init__(self, **kw):
            super().__init__()

        @classmethod
        def from_pretrained(cls, path):
            return cls()

        def forward(self, x):
            return {"pose_enc": torch.zeros(1, x.shape[1], 9), "camera_poses": c2w[None]}

        def infer(self, views, **kw):
            return [{"camera_poses": c2w[i][None]} for i in range(len(views))]

    decode = {"pose_encoding_to_extri_intri": lambda enc, hw: (w2c[None, :, :3, :], None)}
    loader = {"load_images": lambda paths, size, verbose: list(paths)}
    scene = type("Scene", (), {"compute_global_alignment": lambda self, **kw: None,
                               "get_im_poses": lambda self: c2w})
    module = type("Module", (), {"load_for_inference": staticmethod(lambda m: None),
                                 "estimate_camera_poses": staticmethod(lambda preds, **kw: ([list(c2w_model)], None))})
    return {
        "vggt": {"vggt.models.vggt": {"VGGT": Net}, "vggt.utils.pose_enc": decode},
        "pi3": {"pi3.models.pi3": {"Pi3": Net}}, "pi3x": {"pi3.models.pi3x": {"Pi3X": Net}},
        "mapanything": {"mapanything.models": {"MapAnything": Net},
                        "mapanything.utils.image": {"preprocess_inputs": lambda views: views}},
        "fast3r": {"fast3r.models.fast3r": {"Fast3R": Net}, "fast3r.dust3r.utils.image": {
                   "load_images": lambda paths, size, verbose: [{"instance": str(i)} for i in range(len(paths))]},
                   "fast3r.models.multiview_dust3r_module": {"MultiViewDUSt3RLitModule": module},
                   "fast3r.dust3r.inference_multiview": {"inference": fast3r_inference}},
        "dust3r": {"dust3r.model": {"AsymmetricCroCo3DStereo": Net}, "dust3r.utils.image": loader,
                   "dust3r.image_pairs": {"make_pairs": lambda views, **kw: views},
                   "dust3r.inference": {"inference": lambda pairs, model, device, batch_size, verbose: pairs},
                   "dust3r.cloud_opt": {"global_aligner": lambda out, **kw: scene(),
                                        "GlobalAlignerMode": type("M", (), {"PointCloudOptimizer": 1})}},
        "zipmap": {"zipmap.models.ZipMap": {"ZipMap": Net}, "zipmap.utils.pose_enc": decode},
    }[preset]


@pytest.mark.parametrize("preset", ["vggt", "pi3", "pi3x", "mapanything", "fast3r", "dust3r", "zipmap"])
def test_hub_adapters_pass_the_plugin_conformance_check(preset, monkeypatch, tmp_path):
    """check_ff3d on rendered views, the network replaced by one that answers with the views' true cameras in
    a random frame at scale 0.4 in the family's convention; a mirrored answer (a flipped camera x axis, what a
    wrong axis convention gives) must fail it."""
    import torch

    from topobench.plugins.ff3d import catalog
    from topobench.testing import check_ff3d, rendered_view_set

    images, poses, K = rendered_view_set(6)
    G = random_rigid(np.random.default_rng(7), 1)[0]
    c2w = G @ np.stack([camera_c2w(p) for p in poses])
    c2w[:, :3, 3] *= 0.4
    stand_in(monkeypatch, _oracle_modules(preset, c2w))
    if preset == "zipmap":
        ckpt = tmp_path / "checkpoint_aff_inv.pt"
        torch.save({"model": {}}, ckpt)
        weights = str(ckpt)
    else:
        weights = weights_dir(tmp_path)
    model = catalog.create(preset, weights=weights, device="cpu")
    check_ff3d(model, images, poses, np.repeat(K[None], len(images), 0))
    flip = np.diag([-1.0, 1.0, 1.0, 1.0])   # camera x mirrored: det −1 is refused, so mirror the world too
    mirrored = flip @ c2w @ flip
    stand_in(monkeypatch, _oracle_modules(preset, mirrored))
    bad = catalog.create(preset, weights=weights, device="cpu")
    with pytest.raises(AssertionError, match="error"):
        check_ff3d(bad, images, poses, np.repeat(K[None], len(images), 0))
