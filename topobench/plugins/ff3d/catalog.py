"""Every learned FF3D family and its presets, in one index: the built-in plugin registers each preset from
here (with its weights, so ``bench weights`` lists them). One module per family — ``da3`` (Depth Anything 3,
on PyPI) and the GitHub-installed ``vggt``, ``pi3``, ``mapanything``, ``fast3r``, ``dust3r``, ``zipmap`` (on
:class:`~topobench.plugins.ff3d.base.HubFF3D`) — each holds its adapter class and its ``PRESETS`` of typed
:class:`~topobench.plugins.ff3d.common.FF3DPreset`. Importing this module imports no torch."""

from __future__ import annotations

from typing import Any

from topobench.plugins.catalogs import Catalog
from topobench.plugins.ff3d.base import HubFF3D
from topobench.plugins.ff3d.common import FF3DPreset
from topobench.plugins.ff3d.da3 import DA3
from topobench.plugins.ff3d.dust3r import DUSt3RAdapter
from topobench.plugins.ff3d.fast3r import Fast3RAdapter
from topobench.plugins.ff3d.mapanything import MapAnythingAdapter
from topobench.plugins.ff3d.pi3 import Pi3Adapter
from topobench.plugins.ff3d.vggt import VGGTAdapter
from topobench.plugins.ff3d.zipmap import ZipMapAdapter

__all__ = ["FAMILIES", "HUB_FAMILIES", "PRESETS", "HUB_PRESETS", "family_of", "create"]

#: the GitHub-installed families, in the order ``bench plugins`` and ``bench weights`` list their presets
HUB_FAMILIES: tuple[type[HubFF3D], ...] = (VGGTAdapter, Pi3Adapter, MapAnythingAdapter, Fast3RAdapter, DUSt3RAdapter,
                                           ZipMapAdapter)
#: every learned family (DA3 first, as registered)
FAMILIES: tuple[type[Any], ...] = (DA3, *HUB_FAMILIES)
_CATALOG = Catalog(FAMILIES, "FF3D")
#: every learned FF3D preset by name
PRESETS: dict[str, FF3DPreset] = _CATALOG.presets
#: the GitHub-installed families' presets
HUB_PRESETS: dict[str, FF3DPreset] = {name: p for fam in HUB_FAMILIES for name, p in fam.presets.items()}


def family_of(preset: str) -> type[Any]:
    """The adapter class that builds ``preset``."""
    return _CATALOG.family_of(preset)


def create(preset: str, **conf: Any) -> Any:
    """The FF3D model of ``preset`` with configuration ``conf`` (the keys of its class's ``default_conf``)."""
    return _CATALOG.create(preset, **conf)
