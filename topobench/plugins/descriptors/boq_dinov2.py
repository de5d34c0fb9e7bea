"""BoQ on DINOv2 (``boq-dinov2``; ``reference/descriptors.md`` §2.10): ViT-B/14 patch tokens without the final
norm → Bag-of-Queries (:func:`~topobench.plugins.descriptors.boq.boq_aggregator`), 12288-d, fixed 322²
bicubic input."""

from __future__ import annotations

from topobench.plugins.descriptors.base import OfficialDescriptor, Preset
from topobench.plugins.descriptors.boq import boq_aggregator
from topobench.plugins.descriptors.layers import build_dinov2, chain, patch_map
from topobench.plugins.descriptors.published import PUBLISHED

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


class BoQDinov2(OfficialDescriptor, published=PUBLISHED["boq-dinov2"]):
    """BoQ evaluates DINOv2 at 322², bicubic."""

    @classmethod
    def architecture(cls, preset: Preset):
        return build_boq_dinov2()


#: the family's preset (its row of :data:`~topobench.plugins.descriptors.published.PUBLISHED`)
PRESETS = BoQDinov2.presets
