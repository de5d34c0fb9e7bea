"""CosPlace (``cosplace128`` … ``cosplace2048``; ``reference/descriptors.md`` §2): ResNet-50 + GeM + a linear
projection, at full resolution. EigenPlaces shares the architecture (``eigenplaces``)."""

from __future__ import annotations

from typing import ClassVar

from topobench.plugins.descriptors.base import OfficialDescriptor, Preset, preset_table
from topobench.plugins.descriptors.layers import build_resnet, chain, gem_l2, resnet_trunk

__all__ = ["build_cosplace", "CosPlace", "PRESETS"]


def build_cosplace(dim: int, depth: int = 50):
    """CosPlace / EigenPlaces ``GeoLocalizationNet``: ``backbone`` = ResNet children up to layer4 (keys
    ``backbone.{0,1,4,5,6,7}``), ``aggregation`` = L2Norm, GeM, Flatten, Linear(C, dim), L2Norm."""
    from torch import nn

    L2Norm, GeM = gem_l2()
    r = build_resnet(depth)

    return chain(backbone=resnet_trunk(r),
                 aggregation=nn.Sequential(L2Norm(), GeM(), nn.Flatten(), nn.Linear(r.out_channels, dim), L2Norm()))


def _preset(dim: int) -> Preset:
    file = f"ResNet50_{dim}_cosplace.pth"
    return Preset.published(f"cosplace{dim}", "cosplace", dim, "ResNet-50", file,
                            f"https://github.com/gmberton/CosPlace/releases/download/v1.0/{file}", "MIT")


PRESETS = preset_table(*(_preset(d) for d in (128, 256, 512, 1024, 2048)))


class CosPlace(OfficialDescriptor):
    """CosPlace at full resolution, ImageNet normalisation."""

    presets = PRESETS
    default_preset: ClassVar[str] = "cosplace512"

    @classmethod
    def architecture(cls, preset: Preset):
        return build_cosplace(preset.dim)
