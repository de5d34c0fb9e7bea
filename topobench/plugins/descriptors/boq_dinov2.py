"""BoQ on DINOv2 (``boq-dinov2``; ``reference/descriptors.md`` §2.10): ViT-B/14 patch tokens without the final
norm → Bag-of-Queries (:func:`~topobench.plugins.descriptors.boq.boq_aggregator`), 12288-d, fixed 322²
bicubic input."""

from __future__ import annotations

from typing import ClassVar

from topobench.plugins.descriptors.base import OfficialDescriptor, Preset, preset_table
from topobench.plugins.descriptors.boq import boq_aggregator
from topobench.plugins.descriptors.layers import build_dinov2, chain, patch_map

__all__ = ["build_boq_dinov2", "BoQDinov2", "PRESETS"]


def build_boq_dinov2():
    """BoQ on DINOv2 (``dinov2_12288.pth``): ``backbone.dino`` = ViT-B/14 (keys include ``norm`` and
    ``mask_token``), run through all blocks **without** the final norm, patch tokens as a 768 × h × w map →
    the Bag-of-Queries aggregator (3×3 projection 768 → 384, 2 blocks × 64 queries, ``fc`` 128 → 32):
    384 × 32 = 12288-d. 95.21 M parameters."""
    from torch import nn

    class BoQDino(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.backbone = chain(dino=build_dinov2("vitb14"))
            self.aggregator = boq_aggregator(768, 384)

        def forward(self, x):
            return self.aggregator(patch_map(*self.backbone.dino.forward_features(x, norm=False))[0])

    return BoQDino()


PRESETS = preset_table(Preset.published(
    "boq-dinov2", "boq-dinov2", 12288, "DINOv2 ViT-B/14", "dinov2_12288.pth",
    "https://github.com/amaralibey/Bag-of-Queries/releases/download/v1.0/dinov2_12288.pth", "MIT"))


class BoQDinov2(OfficialDescriptor):
    """BoQ evaluates DINOv2 at 322², bicubic."""

    presets = PRESETS
    input_size: ClassVar[tuple[int, int] | None] = (322, 322)

    @classmethod
    def architecture(cls, preset: Preset):
        return build_boq_dinov2()
