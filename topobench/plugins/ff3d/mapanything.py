"""MapAnything (facebook/map-anything; ``reference/ff3d.md`` §5): ``mapanything`` — the package's
``preprocess_inputs`` and ``infer``, built offline (no torch-hub weights download)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from topobench.plugins.ff3d.base import REFERENCE_IMAGE, HubFF3D, clone, hub_preset, mapanything_size
from topobench.plugins.ff3d.common import FF3DPreset, preset_table

__all__ = ["MapAnythingAdapter", "PRESETS"]

#: random init needs ``--set ff3d.config=FILE.json`` (no random_config)
PRESETS = preset_table(hub_preset(
    "mapanything", "facebook/map-anything", "CC BY-NC 4.0 (map-anything-apache: Apache-2.0)",
    clone("mapanything", "pip install -e {dir}; offline: TORCH_HOME with hub/facebookresearch_dinov2_main (a "
          "facebookresearch/dinov2 checkout at b8931f7; see MapAnythingAdapter)"), "mapanything"))


class MapAnythingAdapter(HubFF3D):
    """MapAnything (facebook/map-anything): a list of views (``img`` H × W × 3 in [0, 255],
    ``data_norm_type`` dinov2) through the package's ``preprocess_inputs`` (518 aspect buckets), ``infer``
    with AMP; per view ``camera_poses`` (B, 4, 4) **c2w**, frame of view 0, metric.

    **Offline construction.** MapAnything's image encoder is uniception's DINOv2, which always builds its ViT
    with ``torch.hub.load("facebookresearch/dinov2", …)`` and, unless its ``torch_hub_pretrained`` is false,
    downloads the ViT weights too. Both the published-weights load and ``random_init`` pass
    ``torch_hub_pretrained=false`` in ``encoder_config`` (the checkpoint, or the random init, replaces those
    weights anyway), so no weights are downloaded. The hub *code* must be present: a machine without network
    needs, beforehand, ``$TORCH_HOME/hub/facebookresearch_dinov2_main/`` holding a checkout of
    facebookresearch/dinov2 (its ``hubconf.py`` at the top; verified with b8931f7), and ``TORCH_HOME`` set —
    torch.hub then loads it from that folder after its GitHub check fails. Without it construction fails
    with torch.hub's network error. ``random_init`` needs ``--set ff3d.config=FILE.json`` (the Hugging Face
    folder's ``config.json``, or the package's hydra ``model=mapanything`` composition)."""

    presets: ClassVar[dict[str, FF3DPreset]] = PRESETS
    input_size = mapanything_size(*REFERENCE_IMAGE)   # (518, 392)
    network = "MapAnything"
    imports = {"MapAnything": "mapanything.models:MapAnything", "prep": "mapanything.utils.image:preprocess_inputs"}

    @staticmethod
    def offline_encoder(conf: dict[str, Any]) -> dict[str, Any]:
        """``encoder_config`` with ``torch_hub_pretrained`` off (uniception's DINOv2 downloads its weights
        otherwise); other encoders are left as they are."""
        enc = dict(conf.get("encoder_config") or {})
        if enc.get("uses_torch_hub") or enc.get("encoder_str") == "dinov2":
            enc["torch_hub_pretrained"] = False
        return enc

    def network_config(self) -> dict[str, Any]:
        conf = super().network_config()
        if "encoder_config" in conf:
            conf["encoder_config"] = self.offline_encoder(conf)
        return conf

    def load(self, mods, folder):
        cfg_path = Path(folder) / "config.json"
        kwargs: dict[str, Any] = {}
        if cfg_path.is_file():
            conf = json.loads(cfg_path.read_text())
            if "encoder_config" in conf:   # from_pretrained's keyword arguments override the folder's config
                kwargs["encoder_config"] = self.offline_encoder(conf)
        return mods["MapAnything"].from_pretrained(str(folder), **kwargs).eval().to(self.device)

    def predict(self, mods, model, images):
        import torch

        views = mods["prep"]([{"img": torch.from_numpy(np.ascontiguousarray(im)), "data_norm_type": ["dinov2"]}
                              for im in images])
        amp = self.dtype != "float32"
        preds = model.infer(views, memory_efficient_inference=False, use_amp=amp,
                            amp_dtype="bf16" if self.dtype == "bfloat16" else ("fp16" if amp else "fp32"),
                            apply_mask=True, mask_edges=True)
        return np.stack([np.asarray(p["camera_poses"][0].float().cpu()) for p in preds])
