"""MegaLoc (``megaloc``; ``reference/descriptors.md`` §2.8): DINOv2 ViT-B/14 → SALAD's optimal-transport
aggregation with 256-d clusters → Linear 16640 → 8448; full resolution (resized to multiples of 14 inside).
The older ``megaloc.torch`` layout loads through :func:`remap_megaloc_v1`."""

from __future__ import annotations

from typing import Any

from topobench.plugins.descriptors.base import OfficialDescriptor, Preset
from topobench.plugins.descriptors.layers import PATCH, build_dinov2, chain, patch_map
from topobench.plugins.descriptors.published import PUBLISHED
from topobench.plugins.descriptors.salad import ot_aggregator
from topobench.plugins.weights import load_strict, read_state

__all__ = ["build_megaloc", "remap_megaloc_v1", "MegaLoc", "PRESETS"]


def build_megaloc():
    """MegaLoc (``model.safetensors``): ``backbone`` = DINOv2 ViT-B/14 without ``mask_token`` (final norm) →
    ``aggregator.agg`` (:func:`ot_aggregator`, 64 × 256 + 256 = 16640-d) → ``aggregator.linear`` 16640 → 8448
    → L2. 228.64 M parameters. Inputs whose sides are not multiples of 14 are resized to the nearest ones."""
    from torch import nn
    from torch.nn import functional as F

    class MegaLoc(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.backbone = build_dinov2("vitb14", mask_token=False)
            self.aggregator = chain(agg=ot_aggregator(cluster_dim=256), linear=nn.Linear(16640, 8448))

        def forward(self, x):
            h, w = x.shape[-2:]
            if h % PATCH or w % PATCH:
                size = [max(PATCH, round(h / PATCH) * PATCH), max(PATCH, round(w / PATCH) * PATCH)]
                x = F.interpolate(x, size=size, mode="bilinear", antialias=True, align_corners=False)
            d = self.aggregator.agg(*patch_map(*self.backbone.forward_features(x, norm=True)))
            return F.normalize(self.aggregator.linear(d), dim=-1)

    return MegaLoc()


def remap_megaloc_v1(state: dict[str, Any]) -> dict[str, Any]:
    """The pre-2026-01 ``megaloc.torch`` wrapped the hub DINOv2 as ``backbone.model.*`` with a ``mask_token``;
    the current architecture has ``backbone.*`` and no mask token (``reference/descriptors.md`` §2.8)."""
    if not any(k.startswith("backbone.model.") for k in state):
        return state
    out = {}
    for k, v in state.items():
        if k == "backbone.model.mask_token":
            continue
        out["backbone." + k[len("backbone.model."):] if k.startswith("backbone.model.") else k] = v
    return out


class MegaLoc(OfficialDescriptor, published=PUBLISHED["megaloc"]):
    """MegaLoc at full resolution; either published file layout loads (:func:`remap_megaloc_v1`)."""

    @classmethod
    def architecture(cls, preset: Preset):
        return build_megaloc()

    def load_weights(self, model, path) -> str:
        return load_strict(model, path, self.spec, state=read_state(path), remap=remap_megaloc_v1)


#: the family's preset (its row of :data:`~topobench.plugins.descriptors.published.PUBLISHED`)
PRESETS = MegaLoc.presets
