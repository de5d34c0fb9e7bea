"""DUSt3R (naver/DUSt3R_ViTLarge_BaseDecoder_512_dpt; ``reference/ff3d.md`` §7): ``dust3r`` — pairwise
inference on the complete pair graph, then global alignment."""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path
from typing import ClassVar

from topobench.plugins.ff3d.base import REFERENCE_IMAGE, HubFF3D, clone, dust3r_size, hub_preset, write_pngs
from topobench.plugins.ff3d.common import FF3DPreset, preset_table

__all__ = ["DUSt3RAdapter", "PRESETS"]

#: random init needs ``--set ff3d.config=FILE.json`` (no random_config); croco is dust3r's submodule
PRESETS = preset_table(hub_preset(
    "dust3r", "naver/DUSt3R_ViTLarge_BaseDecoder_512_dpt", "CC BY-NC-SA 4.0",
    clone("dust3r", "git -C {dir} submodule update --init (croco at d7de070) and put {dir} on PYTHONPATH"),
    "dust3r"))


class DUSt3RAdapter(HubFF3D):
    """DUSt3R (naver/DUSt3R_ViTLarge_BaseDecoder_512_dpt): ``load_images(size=512)``, the complete symmetrised
    pair graph (90 pairs for 10 views), pairwise ``inference``, then global alignment (PointCloudOptimizer,
    MST init, 300 iterations, cosine schedule, lr 0.01); ``get_im_poses()`` (N, 4, 4) **c2w** in an arbitrary
    frame and scale (re-anchored). The optimisation runs in fp32."""

    presets: ClassVar[dict[str, FF3DPreset]] = PRESETS
    input_size = dust3r_size(*REFERENCE_IMAGE)   # (512, 384)
    inference_mode = False
    network = "Model"
    imports = {"Model": "dust3r.model:AsymmetricCroCo3DStereo", "load_images": "dust3r.utils.image:load_images",
               "make_pairs": "dust3r.image_pairs:make_pairs", "inference": "dust3r.inference:inference",
               "global_aligner": "dust3r.cloud_opt:global_aligner", "Mode": "dust3r.cloud_opt:GlobalAlignerMode"}

    def autocast(self):
        return contextlib.nullcontext()

    def load(self, mods, folder):
        return mods["Model"].from_pretrained(str(folder)).eval().to(self.device)

    def predict(self, mods, model, images):
        import torch

        with tempfile.TemporaryDirectory() as tmp:
            views = mods["load_images"](write_pngs(images, Path(tmp)), size=512, verbose=False)
        pairs = mods["make_pairs"](views, scene_graph="complete", prefilter=None, symmetrize=True)
        with torch.no_grad():
            out = mods["inference"](pairs, model, self.device, batch_size=1, verbose=False)
        with torch.enable_grad():
            scene = mods["global_aligner"](out, device=self.device, mode=mods["Mode"].PointCloudOptimizer,
                                           verbose=False)
            scene.compute_global_alignment(init="mst", niter=300, schedule="cosine", lr=0.01)
        return scene.get_im_poses().detach().float().cpu().numpy()
