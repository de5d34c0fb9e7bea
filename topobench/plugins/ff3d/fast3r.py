"""Fast3R (jedyang97/Fast3R_ViT_Large_512; ``reference/ff3d.md`` §6): ``fast3r`` — all views in one
``inference``, camera poses by PnP on the global pointmap."""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path
from typing import ClassVar

import numpy as np

from topobench.plugins.ff3d.base import REFERENCE_IMAGE, HubFF3D, clone, dust3r_size, hub_preset, write_pngs
from topobench.plugins.ff3d.common import FF3DPreset, preset_table

__all__ = ["Fast3RAdapter", "PRESETS"]

#: random init needs ``--set ff3d.config=FILE.json`` (no random_config)
PRESETS = preset_table(hub_preset(
    "fast3r", "jedyang97/Fast3R_ViT_Large_512", "FAIR NC Research License",
    clone("fast3r", "pip install -e {dir} (editable: its setup.py lists only the top-level package)"), "fast3r"))


class Fast3RAdapter(HubFF3D):
    """Fast3R (jedyang97/Fast3R_ViT_Large_512): the vendored DUSt3R loader (long side 512, multiples of 16,
    [−1, 1]), ``inference`` on all views, camera poses by PnP on the global pointmap
    (``estimate_camera_poses``, focal from view 0's global head) → a list of **c2w** (4, 4), view 0's frame.
    A failed PnP comes back as the exact identity: that view is invalid."""

    presets: ClassVar[dict[str, FF3DPreset]] = PRESETS
    identity_is_failure = True
    input_size = dust3r_size(*REFERENCE_IMAGE)   # (512, 384)
    network = "Fast3R"
    imports = {"Fast3R": "fast3r.models.fast3r:Fast3R",
               "Module": "fast3r.models.multiview_dust3r_module:MultiViewDUSt3RLitModule",
               "inference": "fast3r.dust3r.inference_multiview:inference",
               "load_images": "fast3r.dust3r.utils.image:load_images"}

    def load(self, mods, folder):
        model = mods["Fast3R"].from_pretrained(str(folder)).to(self.device)
        mods["Module"].load_for_inference(model)
        return model.eval()

    def build_random(self, mods):
        model = super().build_random(mods)
        mods["Module"].load_for_inference(model)
        return model.eval()

    def autocast(self):
        return contextlib.nullcontext()   # upstream's inference opens its own autocast from ``precision``

    def precision(self):
        """Upstream's ``inference(..., dtype)`` is a Lightning precision: only the string ``"32"`` disables its
        autocast (``torch.float32`` leaves it on at the device's default dtype, which fails in
        ``ManyAR_PatchEmbed``); bf16/fp16 map to "bf16-mixed" / "16-mixed"."""
        return {"float32": "32", "bfloat16": "bf16-mixed", "float16": "16-mixed"}[self.dtype]

    def predict(self, mods, model, images):
        import torch

        with tempfile.TemporaryDirectory() as tmp:
            views = mods["load_images"](write_pngs(images, Path(tmp)), size=512, verbose=False)
        for i, v in enumerate(views):
            # Fast3R's forward prints view_name(view) (dataset/label/instance) when encoding takes over 20 s
            v.setdefault("dataset", "topobench")
            v.setdefault("label", "query" if i == 0 else "reference")
            v.setdefault("instance", str(i))
        # upstream reads device.type; without profiling=True it returns the output dict alone
        out = mods["inference"](views, model, torch.device(self.device), dtype=self.precision(), verbose=False,
                                profiling=False)
        if isinstance(out, tuple):
            out = out[0]
        poses, _ = mods["Module"].estimate_camera_poses(out["preds"], niter_PnP=100,
                                                        focal_length_estimation_method="first_view_from_global_head")
        return np.stack([np.asarray(p, np.float64) for p in poses[0]])
