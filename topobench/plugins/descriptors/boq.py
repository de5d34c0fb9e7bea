"""BoQ on ResNet-50 (``boq``; ``reference/descriptors.md`` §2): ResNet-50 to layer3 + Bag-of-Queries,
16384-d, fixed 384² bicubic input. :func:`boq_aggregator` is shared with BoQ on DINOv2 (``boq_dinov2``)."""

from __future__ import annotations

from topobench.plugins.descriptors.base import OfficialDescriptor, Preset
from topobench.plugins.descriptors.layers import build_resnet, chain, resnet_trunk
from topobench.plugins.descriptors.published import PUBLISHED

__all__ = ["boq_aggregator", "build_boq_resnet50", "BoQ", "PRESETS"]


def boq_aggregator(in_channels: int = 1024, proj_dim: int = 512, n_queries: int = 64, n_blocks: int = 2,
                   out_rows: int = 32):
    """The Bag-of-Queries aggregator (keys ``aggregator.{proj_c,norm_input,boqs.{0,1}.{encoder,queries,self_attn,
    norm_q,cross_attn,norm_out},fc}``): ``proj_c`` 3×3 conv ``in_channels`` → ``proj_dim``, flatten,
    ``norm_input`` LayerNorm, ``n_blocks`` blocks (``encoder`` TransformerEncoderLayer with nhead = dim/64,
    feed-forward 4×, dropout 0; ``n_queries`` learned ``queries``; query self-attention + ``norm_q``;
    cross-attention of the queries over the features + ``norm_out``), the block outputs concatenated, ``fc``
    Linear over the query axis to ``out_rows``, flatten (``proj_dim · out_rows``), L2. The order inside a block
    (residual self-attention, then its norm; cross-attention, then its norm) follows the reference's description
    [inferred where it is terse]."""
    import torch
    from torch import nn
    from torch.nn import functional as F

    heads = proj_dim // 64

    class Block(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.encoder = nn.TransformerEncoderLayer(proj_dim, heads, 4 * proj_dim, dropout=0.0, batch_first=True)
            self.queries = nn.Parameter(torch.randn(1, n_queries, proj_dim))
            self.self_attn = nn.MultiheadAttention(proj_dim, heads, batch_first=True)
            self.norm_q = nn.LayerNorm(proj_dim)
            self.cross_attn = nn.MultiheadAttention(proj_dim, heads, batch_first=True)
            self.norm_out = nn.LayerNorm(proj_dim)

        def forward(self, x):
            x = self.encoder(x)
            q = self.queries.repeat(x.size(0), 1, 1)
            q = self.norm_q(q + self.self_attn(q, q, q, need_weights=False)[0])
            out = self.norm_out(self.cross_attn(q, x, x, need_weights=False)[0])
            return x, out

    class Aggregator(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.proj_c = nn.Conv2d(in_channels, proj_dim, 3, padding=1)
            self.norm_input = nn.LayerNorm(proj_dim)
            self.boqs = nn.ModuleList([Block() for _ in range(n_blocks)])
            self.fc = nn.Linear(n_blocks * n_queries, out_rows)

        def forward(self, x):
            x = self.norm_input(self.proj_c(x).flatten(2).permute(0, 2, 1))   # B × N × proj_dim
            outs = []
            for block in self.boqs:
                x, out = block(x)
                outs.append(out)
            out = self.fc(torch.cat(outs, dim=1).permute(0, 2, 1))           # B × proj_dim × out_rows
            return F.normalize(out.flatten(1), p=2, dim=-1)

    return Aggregator()


def build_boq_resnet50():
    """BoQ (Bag-of-Queries) on ResNet-50: ``backbone.net`` = conv1 … layer3 (keys ``backbone.net.{0,1,4,5,6}``)
    → :func:`boq_aggregator` (1024 → 512, 512 × 32 = 16384-d). The official forward returns
    ``(descriptor, attentions)``; this one returns the descriptor."""
    r = build_resnet(50, drop_layer4=True)
    return chain(backbone=chain(net=resnet_trunk(r)), aggregator=boq_aggregator(r.out_channels, 512))


class BoQ(OfficialDescriptor, published=PUBLISHED["boq"]):
    """BoQ evaluates ResNet-50 at 384², bicubic."""

    @classmethod
    def architecture(cls, preset: Preset):
        return build_boq_resnet50()


#: the family's preset (its row of :data:`~topobench.plugins.descriptors.published.PUBLISHED`)
PRESETS = BoQ.presets
