"""SALAD (``salad``; ``reference/descriptors.md`` §2.6): DINOv2 ViT-B/14 → optimal-transport aggregation,
8448-d, fixed 322² bilinear input (its README's evaluation). No code is copied (SALAD is GPL-3.0).
:func:`ot_aggregator` and :func:`sinkhorn_log` are shared with MegaLoc (``megaloc``)."""

from __future__ import annotations

import math

from topobench.plugins.descriptors.base import OfficialDescriptor, Preset
from topobench.plugins.descriptors.layers import build_dinov2, chain, patch_map
from topobench.plugins.descriptors.published import PUBLISHED

__all__ = ["sinkhorn_log", "ot_aggregator", "build_salad", "Salad", "PRESETS"]


def sinkhorn_log(scores, dustbin, iters: int = 3):
    """Log-domain Sinkhorn with a dustbin row (SALAD ``sec`` 3.2; SuperGlue-style marginals): ``scores`` is
    ``B × m × n`` (m clusters, n features). The augmented ``(m + 1) × n`` matrix gets row masses
    ``1/(n+m)`` (the dustbin ``(n−m)/(n+m)``) and column masses ``1/(n+m)``; returns log P scaled by
    ``n + m`` so that every feature's column sums to 1 (needs n > m)."""
    import torch

    B, m, n = scores.shape
    if n <= m:
        raise ValueError(f"optimal-transport aggregation needs more features than clusters ({n} ≤ {m})")
    S = torch.cat([scores, dustbin.to(scores.dtype).expand(B, 1, n)], dim=1)
    log_mass = -math.log(n + m)
    log_r = torch.full((B, m + 1), log_mass, dtype=S.dtype, device=S.device)
    log_r[:, -1] += math.log(n - m)
    log_c = torch.full((B, n), log_mass, dtype=S.dtype, device=S.device)
    u, v = torch.zeros_like(log_r), torch.zeros_like(log_c)
    for _ in range(iters):
        u = log_r - torch.logsumexp(S + v[:, None, :], dim=2)
        v = log_c - torch.logsumexp(S + u[:, :, None], dim=1)
    return S + u[:, :, None] + v[:, None, :] - log_mass


def ot_aggregator(channels: int = 768, clusters: int = 64, cluster_dim: int = 128, token_dim: int = 256,
                   mlp: int = 512):
    """SALAD's aggregation (keys ``token_features.{0,2}``, ``cluster_features.{0,3}``, ``score.{0,3}``,
    ``dust_bin``): 1×1-conv MLPs give per-feature cluster descriptors and assignment scores, Sinkhorn (3
    iterations, learned dustbin) turns scores into soft assignments, each cluster's assigned descriptors are
    summed and L2-normalised, concatenated after the L2-normalised token MLP output, then L2 —
    ``clusters · cluster_dim + token_dim`` dimensions (the ``cluster_dim × clusters`` block flattened
    channel-major, as the official ``flatten(1)`` of ``B × l × m``)."""
    import torch
    from torch import nn
    from torch.nn import functional as F

    class OTAggregator(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.token_features = nn.Sequential(nn.Linear(channels, mlp), nn.ReLU(), nn.Linear(mlp, token_dim))
            self.cluster_features = nn.Sequential(nn.Conv2d(channels, mlp, 1), nn.Identity(), nn.ReLU(),
                                                  nn.Conv2d(mlp, cluster_dim, 1))
            self.score = nn.Sequential(nn.Conv2d(channels, mlp, 1), nn.Identity(), nn.ReLU(),
                                       nn.Conv2d(mlp, clusters, 1))
            self.dust_bin = nn.Parameter(torch.tensor(1.0))

        def forward(self, x, token):
            f = self.cluster_features(x).flatten(2)                          # B × l × n
            p = sinkhorn_log(self.score(x).flatten(2), self.dust_bin).exp()[:, :-1]   # B × m × n
            agg = F.normalize(torch.einsum("bln,bmn->blm", f, p), dim=1)      # B × l × m
            t = F.normalize(self.token_features(token), dim=-1)
            return F.normalize(torch.cat([t, agg.flatten(1)], dim=-1), dim=-1)

    return OTAggregator()


def build_salad():
    """SALAD (``dino_salad.ckpt``): ``backbone.model`` = DINOv2 ViT-B/14 (with ``mask_token``; final norm
    applied) → patch map + CLS → :func:`ot_aggregator` (64 × 128 + 256 = 8448-d). 87.99 M parameters."""
    from torch import nn

    class Salad(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.backbone = chain(model=build_dinov2("vitb14"))
            self.aggregator = ot_aggregator(cluster_dim=128)

        def forward(self, x):
            return self.aggregator(*patch_map(*self.backbone.model.forward_features(x, norm=True)))

    return Salad()


class Salad(OfficialDescriptor, published=PUBLISHED["salad"]):
    """SALAD at 322², bilinear (``half`` = fp16 autocast on CUDA, as its README evaluates)."""

    @classmethod
    def architecture(cls, preset: Preset):
        return build_salad()


#: the family's preset (its row of :data:`~topobench.plugins.descriptors.published.PUBLISHED`)
PRESETS = Salad.presets
