"""AnyLoc-VLAD-DINOv2 (``anyloc``; ``reference/descriptors.md`` §2.7): ViT-g/14 block 31 value facet → hard
VLAD over a domain vocabulary of 32 centres, 49152-d; longer side ≤ 1024, centre-cropped to multiples of 14.
Two files: the official DINOv2 backbone and the domain's vocabulary (config ``domain``, or ``centers`` naming
the file directly)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from topobench.harness.errors import UserError
from topobench.plugins.descriptors.base import OfficialDescriptor, Preset
from topobench.plugins.descriptors.layers import build_dinov2
from topobench.plugins.descriptors.published import PUBLISHED
from topobench.plugins.weights import WeightSpec, load_strict, read_state, require_weights, sha256_of

__all__ = ["ANYLOC_DOMAINS", "anyloc_centers_spec", "load_anyloc_centers", "build_anyloc", "AnyLoc", "PRESETS"]

ANYLOC_DOMAINS = ("indoor", "urban", "aerial", "structured", "unstructured", "global")


def anyloc_centers_spec(domain: str) -> WeightSpec:
    """AnyLoc's second file: the VLAD vocabulary of one domain (32 × 1536 cluster centres)."""
    if domain not in ANYLOC_DOMAINS:
        raise UserError(f"anyloc domain {domain!r}: one of {', '.join(ANYLOC_DOMAINS)}")
    name = f"dinov2_vitg14_l31_value_c32_{domain}_c_centers.pt"
    return WeightSpec("anyloc", name, f"https://github.com/AnyLoc/DINO/releases/download/v1/{name}", "BSD-3-Clause")


def load_anyloc_centers(model, path) -> str:
    """AnyLoc's vocabulary file (``torch.load``: a ``clusters × D`` tensor) into ``model.centers``; its sha256."""
    import torch

    c = read_state(path)
    if isinstance(c, dict):  # tolerate {"c_centers": tensor} / {"centers": tensor}
        c = next((v for v in c.values() if isinstance(v, torch.Tensor)), None)
    if not isinstance(c, torch.Tensor) or tuple(c.shape) != tuple(model.centers.shape):
        raise UserError(f"{path}: expected a {tuple(model.centers.shape)} tensor of cluster centres, got "
                        f"{tuple(c.shape) if isinstance(c, torch.Tensor) else type(c).__name__}")
    model.centers.copy_(c.float())
    return sha256_of(path)


def build_anyloc(arch: str = "vitg14", layer: int = 31, clusters: int = 32):
    """AnyLoc-VLAD-DINOv2: the value third of ``blocks[layer].attn.qkv`` (CLS dropped, each patch L2-normalised)
    → hard assignment to the nearest of ``clusters`` centres by cosine → residuals summed per cluster →
    intra-normalisation → flatten → L2 (32 × 1536 = 49152-d for ViT-g/14, block 31). ``backbone`` holds the
    official DINOv2 weights (``dinov2_vitg14_pretrain.pth``, keys without prefix); ``centers`` (a buffer, not in
    the backbone's file) comes from the domain's ``*_c_centers.pt``. Blocks after ``layer`` are not run: they
    cannot change the facet."""
    import torch
    from torch import nn
    from torch.nn import functional as F

    class AnyLoc(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.backbone = build_dinov2(arch)
            self.layer = layer
            self.register_buffer("centers", torch.zeros(clusters, self.backbone.embed_dim))

        def facet(self, x):
            t, _ = self.backbone.forward_features(x, norm=False, depth=self.layer)
            blk = self.backbone.blocks[self.layer]
            v = blk.attn.qkv(blk.norm1(t))[..., 2 * self.backbone.embed_dim:]
            return F.normalize(v[:, 1:], dim=-1)                              # B × n × D

        def forward(self, x):
            f = self.facet(x)
            c = self.centers.to(f.dtype)
            assign = (f @ F.normalize(c, dim=-1).T).argmax(dim=-1)           # B × n
            one_hot = F.one_hot(assign, c.shape[0]).to(f.dtype)              # B × n × K
            resid = torch.einsum("bnk,bnd->bkd", one_hot, f) - one_hot.sum(1)[..., None] * c
            return F.normalize(F.normalize(resid, dim=-1).flatten(1), dim=-1)

    return AnyLoc()


class AnyLoc(OfficialDescriptor, published=PUBLISHED["anyloc"]):
    """AnyLoc: the backbone file plus the vocabulary of ``domain``, both in the fingerprint; thumbnail to a
    longer side of 1024, then :meth:`crop`."""

    @classmethod
    def architecture(cls, preset: Preset):
        return build_anyloc()

    @classmethod
    def extra_files(cls, conf: Mapping[str, Any]) -> list[tuple[WeightSpec, str]]:
        """The VLAD vocabulary of the configured ``domain`` (config key ``centers`` names the file directly)."""
        return [(anyloc_centers_spec(conf.get("domain") or "indoor"), "centers")]

    def load_weights(self, model, path) -> str:
        return load_strict(model.backbone, path, self.spec) + "+" + load_anyloc_centers(
            model, require_weights(self.extra_specs[0], self.centers, key="centers"))

    def crop(self, im: np.ndarray) -> np.ndarray:
        """AnyLoc's demo: centre crop to multiples of the 14-pixel patch."""
        h, w = (im.shape[0] // 14) * 14, (im.shape[1] // 14) * 14
        y0, x0 = (im.shape[0] - h) // 2, (im.shape[1] - w) // 2
        return im[y0:y0 + h, x0:x0 + w]


#: the family's preset (its row of :data:`~topobench.plugins.descriptors.published.PUBLISHED`)
PRESETS = AnyLoc.presets
