"""MixVPR (``mixvpr128``, ``mixvpr512`` — the paper's default —, ``mixvpr4096``; ``reference/descriptors.md``
§2): ResNet-50 to layer3 + feature mixers, fixed 320² bicubic input. MixVPR has no licence file, so this is
written from its description."""

from __future__ import annotations

from typing import ClassVar

from topobench.plugins.descriptors.base import OfficialDescriptor, Preset, preset_table
from topobench.plugins.descriptors.layers import build_resnet, chain

__all__ = ["MIXVPR_SHAPES", "MIXVPR_FILES", "build_mixvpr", "MixVPR", "PRESETS"]

MIXVPR_SHAPES = {128: (64, 2), 512: (256, 2), 4096: (1024, 4)}   # dim → (out_channels, out_rows)
MIXVPR_FILES = {128: "resnet50_MixVPR_128_channels(64)_rows(2).ckpt",
                512: "resnet50_MixVPR_512_channels(256)_rows(2).ckpt",
                4096: "resnet50_MixVPR_4096_channels(1024)_rows(4).ckpt"}


def build_mixvpr(dim: int = 512, in_channels: int = 1024, in_hw: int = 20, mix_depth: int = 4, mlp_ratio: int = 1):
    """MixVPR: ``backbone.model`` = ResNet-50 cropped after layer3 (1024 × 20 × 20 at 320²), ``aggregator`` =
    ``mix_depth`` feature mixers over the flattened spatial axis (LayerNorm → Linear → ReLU → Linear, residual;
    keys ``mix.{0,1,3}``), ``channel_proj`` (1024 → out_channels), ``row_proj`` (400 → out_rows), flatten, L2."""
    import torch
    from torch import nn
    from torch.nn import functional as F

    out_channels, out_rows = MIXVPR_SHAPES[dim]
    hw = in_hw * in_hw

    class Mixer(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.mix = nn.Sequential(nn.LayerNorm(hw), nn.Linear(hw, hw * mlp_ratio), nn.ReLU(),
                                     nn.Linear(hw * mlp_ratio, hw))

        def forward(self, x):
            return x + self.mix(x)

    class Aggregator(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.mix = nn.Sequential(*[Mixer() for _ in range(mix_depth)])
            self.channel_proj = nn.Linear(in_channels, out_channels)
            self.row_proj = nn.Linear(hw, out_rows)

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            x = self.mix(x.flatten(2))                                   # B × C × (H·W)
            x = self.channel_proj(x.permute(0, 2, 1)).permute(0, 2, 1)   # B × out_channels × (H·W)
            x = self.row_proj(x)                                         # B × out_channels × out_rows
            return F.normalize(x.flatten(1), p=2, dim=-1)

    return chain(backbone=chain(model=build_resnet(50, drop_layer4=True)), aggregator=Aggregator())


PRESETS = preset_table(*(Preset.published(
    f"mixvpr{dim}", "mixvpr", dim, "ResNet-50 (to layer3)", file,
    "Google Drive links in the README of github.com/amaralibey/MixVPR",
    "no licence file (all rights reserved unless the authors say otherwise)") for dim, file in MIXVPR_FILES.items()))


class MixVPR(OfficialDescriptor):
    """MixVPR: its linear layers are tied to a 20 × 20 map, so the input is fixed at 320², bicubic."""

    presets = PRESETS
    default_preset: ClassVar[str] = "mixvpr512"
    input_size: ClassVar[tuple[int, int] | None] = (320, 320)

    @classmethod
    def architecture(cls, preset: Preset):
        return build_mixvpr(preset.dim)
