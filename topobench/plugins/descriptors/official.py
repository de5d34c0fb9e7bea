"""The old import path of the official descriptors, from before one module per family (issue 19): a thin
re-export for scripts that still import ``PRESETS[name]["weights"]``, :func:`build_preset` or
:func:`load_netvlad_mat` from here (``bench weights`` iterates the registry and no longer does). New code imports
``topobench.plugins.descriptors.catalog`` (presets as typed :class:`~topobench.plugins.descriptors.base.Preset`)
and the family modules."""

from __future__ import annotations

from typing import Any

from topobench.plugins.descriptors import catalog
from topobench.plugins.descriptors.anyloc import anyloc_centers_spec, load_anyloc_centers
from topobench.plugins.descriptors.base import OfficialDescriptor, Preset
from topobench.plugins.descriptors.catalog import build_preset, create, family_of
from topobench.plugins.descriptors.netvlad import load_netvlad_mat

__all__ = ["PRESETS", "build_preset", "create", "family_of", "load_netvlad_mat", "anyloc_centers_spec",
           "load_anyloc_centers", "OfficialDescriptor", "Preset"]

#: legacy view of :data:`topobench.plugins.descriptors.catalog.PRESETS`: name → {family, dim, backbone, weights}
PRESETS: dict[str, dict[str, Any]] = {
    name: {"family": p.family, "dim": p.dim, "backbone": p.backbone, "weights": p.weights}
    for name, p in catalog.PRESETS.items()}
