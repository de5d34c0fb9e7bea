"""EigenPlaces (``eigenplaces128/256/512/2048``): CosPlace's architecture (:func:`~topobench.plugins.descriptors.
cosplace.build_cosplace`) trained with EigenPlaces' viewpoint-robust objective; full resolution."""

from __future__ import annotations

from typing import ClassVar

from topobench.plugins.descriptors.base import Preset, preset_table
from topobench.plugins.descriptors.cosplace import CosPlace

__all__ = ["EigenPlaces", "PRESETS"]


def _preset(dim: int) -> Preset:
    file = f"ResNet50_{dim}_eigenplaces.pth"
    return Preset.published(f"eigenplaces{dim}", "eigenplaces", dim, "ResNet-50", file,
                            f"https://github.com/gmberton/EigenPlaces/releases/download/v1.0/{file}", "MIT")


PRESETS = preset_table(*(_preset(d) for d in (128, 256, 512, 2048)))


class EigenPlaces(CosPlace):
    presets = PRESETS
    default_preset: ClassVar[str] = "eigenplaces512"
