"""VGGT (facebook/VGGT-1B; ``reference/ff3d.md`` §3): ``vggt`` — the Hugging Face folder loaded by the
package's ``from_pretrained``, or the official demos' ``model.pt`` loaded strictly into ``VGGT()``."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from topobench.plugins.ff3d.base import REFERENCE_IMAGE, HubFF3D, hub_preset, pip_git, vggt_size
from topobench.plugins.ff3d.common import FF3DPreset, preset_table
from topobench.plugins.weights import require_weights

__all__ = ["VGGTAdapter", "PRESETS"]

#: random init: VGGT-1B is ``VGGT()`` (img_size=518, patch_size=14, embed_dim=1024: the demos load model.pt into it)
PRESETS = preset_table(hub_preset("vggt", "facebook/VGGT-1B", "non-commercial (VGGT-1B-Commercial: gated)",
                                  pip_git("vggt"), "vggt", random_config={}))


class VGGTAdapter(HubFF3D):
    """VGGT (facebook/VGGT-1B): input (1, S, 3, H, W) in [0, 1] (the aggregator normalises), width 518, height a
    multiple of 14 centre-cropped to ≤ 518; ``pose_enc`` decoded by the package's
    ``pose_encoding_to_extri_intri`` → **w2c** (B, S, 3, 4); the first image is VGGT's world frame. Weights: the
    Hugging Face folder (``from_pretrained``) or, with ``--set ff3d.weights=.../model.pt``, the demos' state dict
    loaded strictly into ``VGGT()``."""

    presets: ClassVar[dict[str, FF3DPreset]] = PRESETS
    native = "w2c"
    input_size = (vggt_size(*REFERENCE_IMAGE)[0], vggt_size(*REFERENCE_IMAGE)[2])   # (518, 392)
    network = "VGGT"
    imports = {"VGGT": "vggt.models.vggt:VGGT", "decode": "vggt.utils.pose_enc:pose_encoding_to_extri_intri"}

    def load(self, mods, folder):
        path = require_weights(self.spec, self.weights, section="ff3d")
        if path.suffix == ".pt":
            # the official demos' file: the state dict of VGGT() (huggingface.co/facebook/VGGT-1B model.pt)
            from topobench.plugins.weights import load_strict

            model = mods["VGGT"]()
            self._sha = load_strict(model, path, None)
            return model.eval().to(self.device)
        return mods["VGGT"].from_pretrained(str(folder)).eval().to(self.device)

    def vggt_input(self, images: list[np.ndarray]):
        """(1, S, 3, H, W) in [0, 1]: width 518, height a multiple of 14 centre-cropped to ≤ 518 (VGGT's and
        ZipMap's ``load_and_preprocess_images``, crop mode)."""
        h, w = images[0].shape[:2]
        W, H, Hc = vggt_size(w, h)
        x = self._tensor01(images, (W, H))
        top = (H - Hc) // 2
        return x[:, :, top:top + Hc].to(self.device)[None]

    def predict(self, mods, model, images):
        x = self.vggt_input(images)
        pred = model(x)
        extri, _ = mods["decode"](pred["pose_enc"], x.shape[-2:])
        return extri[0].float().cpu().numpy()
