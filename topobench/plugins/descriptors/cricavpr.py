"""CricaVPR (``cricavpr``; ``reference/descriptors.md`` §2.9): DINOv2 ViT-B/14 with multi-scale adapters →
CLS + 13 GeM region tokens → cross-image encoder, 10752-d, fixed 224² bilinear input. The encoder attends
across the images of a batch, so the batch policy is part of the fingerprint."""

from __future__ import annotations

from typing import ClassVar

from topobench.plugins.descriptors.base import OfficialDescriptor, Preset
from topobench.plugins.descriptors.layers import build_dinov2, gem_l2, patch_map
from topobench.plugins.descriptors.published import PUBLISHED

__all__ = ["CRICA_SPLITS", "build_cricavpr", "CricaVPR", "PRESETS"]

#: CricaVPR's regions of the 16 × 16 patch grid (224² input): 2 × 2 and 3 × 3 splits (edges 0:5, 5:11, 11:)
CRICA_SPLITS = ((0, 8, 16), (0, 5, 11, 16))


def build_cricavpr():
    """CricaVPR (``CricaVPR.pth``, ``model_state_dict`` with a DataParallel ``module.`` prefix): ``backbone`` =
    DINOv2 ViT-B/14 with multi-scale adapters; the normed CLS token plus GeM (``aggregation.1.p``, after a
    per-patch L2) over the 4 + 9 sub-regions of the 16 × 16 patch grid → 14 × 768 tokens → ``encoder`` (2
    ``TransformerEncoderLayer``: d 768, 16 heads, ff 2048, GELU, sequence-first) → flatten → L2 = 10752-d.
    The encoder is sequence-first and gets ``B × 14 × 768``, so **attention runs across the images of a
    batch** (the official design): a descriptor depends on its batch. 106.76 M parameters."""
    import torch
    from torch import nn
    from torch.nn import functional as F

    L2Norm, GeM = gem_l2()

    class CricaVPR(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.backbone = build_dinov2("vitb14", adapter=True)
            self.aggregation = nn.Sequential(L2Norm(), GeM(), nn.Flatten())
            layer = nn.TransformerEncoderLayer(768, 16, 2048, dropout=0.1, activation="gelu", batch_first=False)
            self.encoder = nn.TransformerEncoder(layer, num_layers=2, enable_nested_tensor=False)

        def forward(self, x):
            tokens, grid = self.backbone.forward_features(x, norm=True)
            if grid != (16, 16):
                raise ValueError(f"CricaVPR's region split needs a 224 × 224 input (16 × 16 patches), got {grid}")
            fmap, cls = patch_map(tokens, grid)
            regions = [cls]
            for edges in CRICA_SPLITS:
                for r0, r1 in zip(edges[:-1], edges[1:], strict=True):
                    for c0, c1 in zip(edges[:-1], edges[1:], strict=True):
                        regions.append(self.aggregation(fmap[:, :, r0:r1, c0:c1]))
            z = self.encoder(torch.stack(regions, dim=1))                    # batch axis = sequence axis
            return F.normalize(z.flatten(1), dim=-1)

    return CricaVPR()


class CricaVPR(OfficialDescriptor, published=PUBLISHED["cricavpr"]):
    """CricaVPR: its region split assumes 224², bilinear. Consecutive images in groups of ``batch_size``
    (default 16, the official evaluation's), the last group smaller — a sequence's descriptors are computed in
    frame order, so each frame's descriptor is determined by its 16-frame block."""

    default_batch_size: ClassVar[int] = 16
    batch_dependent: ClassVar[bool] = True

    @classmethod
    def architecture(cls, preset: Preset):
        return build_cricavpr()


#: the family's preset (its row of :data:`~topobench.plugins.descriptors.published.PUBLISHED`)
PRESETS = CricaVPR.presets
