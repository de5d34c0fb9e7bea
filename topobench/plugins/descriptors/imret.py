"""ImRet (``imret``; ``reference/descriptors.md`` §2): cirtorch ResNet-101 GeM + learned whitening, the
paper's ALLOM descriptor; longer side ≤ 1024, normalised with the checkpoint's own ``meta`` mean and std."""

from __future__ import annotations

from topobench.plugins.descriptors.base import MEAN, STD, OfficialDescriptor, Preset
from topobench.plugins.descriptors.layers import build_resnet, gem_l2, resnet_trunk
from topobench.plugins.descriptors.published import PUBLISHED
from topobench.plugins.weights import load_strict, read_state

__all__ = ["build_imret", "ImRet", "PRESETS"]


def build_imret(depth: int = 101, whiten: bool = True):
    """ImRet (cirtorch ``ImageRetrievalNet``): ``features`` = ResNet children up to layer4 (keys
    ``features.{0,1,4,5,6,7}``), GeM (``pool.p``, init 3), L2, ``whiten`` Linear(2048, 2048), L2. The original
    returns D × N; this module returns N × D."""
    from torch import nn
    from torch.nn import functional as F

    _, GeM = gem_l2()
    r = build_resnet(depth)

    class ImRet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.features = resnet_trunk(r)
            self.pool = GeM()
            self.whiten = nn.Linear(r.out_channels, r.out_channels) if whiten else None

        def forward(self, x):
            v = F.normalize(self.pool(self.features(x)).flatten(1), dim=1)
            return v if self.whiten is None else F.normalize(self.whiten(v), dim=1)

    return ImRet()


class ImRet(OfficialDescriptor, published=PUBLISHED["imret"]):
    """ImRet: thumbnail to a longer side of 1024; mean and std from the checkpoint's ``meta`` (ImageNet's when
    it has none)."""

    @classmethod
    def architecture(cls, preset: Preset):
        return build_imret()

    def load_weights(self, model, path) -> str:
        raw = read_state(path)   # read once: the normalisation is in the same file's "meta"
        sha = load_strict(model, path, self.spec, state=raw)
        meta = raw.get("meta", {}) if isinstance(raw, dict) else {}
        self.mean = tuple(meta.get("mean", MEAN))
        self.std = tuple(meta.get("std", STD))
        return sha


#: the family's preset (its row of :data:`~topobench.plugins.descriptors.published.PUBLISHED`)
PRESETS = ImRet.presets
