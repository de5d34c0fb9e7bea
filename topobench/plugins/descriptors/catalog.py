"""Every official descriptor family and its presets, in one index: the built-in plugin registers each preset
from here, and ``bench weights`` lists their files. One module per family (``cosplace``, ``eigenplaces``,
``mixvpr``, ``netvlad``, ``boq``, ``imret``, ``salad``, ``megaloc``, ``cricavpr``, ``anyloc``, ``boq_dinov2``);
each holds its :class:`~topobench.plugins.descriptors.base.OfficialDescriptor` subclass and its ``PRESETS``.
Importing this module imports no torch."""

from __future__ import annotations

from typing import Any

from topobench.plugins.catalogs import Catalog
from topobench.plugins.descriptors.anyloc import AnyLoc
from topobench.plugins.descriptors.base import OfficialDescriptor, Preset
from topobench.plugins.descriptors.boq import BoQ
from topobench.plugins.descriptors.boq_dinov2 import BoQDinov2
from topobench.plugins.descriptors.cosplace import CosPlace
from topobench.plugins.descriptors.cricavpr import CricaVPR
from topobench.plugins.descriptors.eigenplaces import EigenPlaces
from topobench.plugins.descriptors.imret import ImRet
from topobench.plugins.descriptors.megaloc import MegaLoc
from topobench.plugins.descriptors.mixvpr import MixVPR
from topobench.plugins.descriptors.netvlad import NetVLAD
from topobench.plugins.descriptors.salad import Salad

__all__ = ["FAMILIES", "PRESETS", "family_of", "create", "build_preset"]

#: the families, in the order ``bench plugins`` and ``bench weights`` list their presets
FAMILIES: tuple[type[OfficialDescriptor], ...] = (CosPlace, EigenPlaces, MixVPR, NetVLAD, BoQ, ImRet, Salad, MegaLoc,
                                                  CricaVPR, AnyLoc, BoQDinov2)
_CATALOG = Catalog(FAMILIES, "descriptor")
#: every official preset by name
PRESETS: dict[str, Preset] = _CATALOG.presets


def family_of(preset: str) -> type[OfficialDescriptor]:
    """The descriptor class that builds ``preset``."""
    return _CATALOG.family_of(preset)


def create(preset: str, **conf: Any) -> OfficialDescriptor:
    """The descriptor of ``preset`` with configuration ``conf`` (the keys of ``OfficialDescriptor.default_conf``)."""
    return _CATALOG.create(preset, **conf)


def build_preset(name: str):
    """The random-init architecture of a preset (what its weights file must fit)."""
    return family_of(name).architecture(PRESETS[name])
