"""DINOv2-based official descriptors (paper ``sec:experiments:descriptor``), reimplemented from
``reference/descriptors.md`` §2.6–2.10 with the official checkpoints' parameter names, so published files load
**strictly**. No code is copied (SALAD is GPL-3.0; the others' code was read for conventions only).

- :func:`build_dinov2`: a dependency-free DINOv2 ViT (``cls_token``, ``pos_embed``, ``mask_token``,
  ``patch_embed.proj``, ``blocks.N.{norm1,attn.qkv,attn.proj,ls1.gamma,norm2,mlp.*,ls2.gamma}``, ``norm``),
  LayerNorm eps 1e-6, LayerScale, position embeddings for 518² interpolated bicubically with DINOv2's 0.1 offset;
  ViT-g/14 uses the fused SwiGLU feed-forward (``mlp.w12``, ``mlp.w3``, hidden 4096). CricaVPR's variant adds a
  multi-scale convolutional adapter to every block.
- :func:`build_salad` (DINOv2 ViT-B/14 with final norm → optimal-transport aggregation, 8448-d),
  :func:`build_megaloc` (the same aggregation with 256-d clusters + a Linear 16640 → 8448),
  :func:`build_boq_dinov2` (patch tokens without the final norm → Bag-of-Queries, 12288-d),
  :func:`build_cricavpr` (adapter ViT-B/14 at 224² → CLS + 13 GeM region tokens → cross-image encoder, 10752-d),
  :func:`build_anyloc` (ViT-g/14, block 31 value facet → hard-assignment VLAD over 32 centres, 49152-d).
"""

from __future__ import annotations

import math
from typing import Any

from topobench.plugins.descriptors.official import _chain

__all__ = ["VIT_ARCHS", "build_dinov2", "build_salad", "build_megaloc", "build_boq_dinov2", "build_cricavpr",
           "build_anyloc", "sinkhorn_log", "remap_megaloc_v1"]

#: arch → (embed dim, depth, heads, feed-forward): the facebookresearch/dinov2 hub backbones
VIT_ARCHS: dict[str, tuple[int, int, int, str]] = {
    "vits14": (384, 12, 6, "mlp"), "vitb14": (768, 12, 12, "mlp"), "vitl14": (1024, 24, 16, "mlp"),
    "vitg14": (1536, 40, 24, "swiglu"),
}
PATCH = 14


def build_dinov2(arch: str = "vitb14", *, img_size: int = 518, mask_token: bool = True, adapter: bool = False):
    """A DINOv2 ViT with the official module names (random init: nothing is downloaded).

    ``forward_features(x, norm=True, depth=None)`` returns all tokens ``B × (1 + h·w) × D`` (CLS first) and the
    patch grid ``(h, w)``; ``depth`` stops after that many blocks (AnyLoc reads block 31 of 40 — the remaining
    blocks cannot change it). ``adapter=True`` gives CricaVPR's blocks: the feed-forward residual becomes
    ``ls2(mlp(n) + 0.2 · adapter(n))`` with ``n = norm2(x)``."""
    import torch
    from torch import nn
    from torch.nn import functional as F

    dim, depth_, heads, ffn = VIT_ARCHS[arch]

    class PatchEmbed(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.proj = nn.Conv2d(3, dim, PATCH, PATCH)

        def forward(self, x):
            return self.proj(x).flatten(2).transpose(1, 2)

    class Attention(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.qkv = nn.Linear(dim, 3 * dim)
            self.proj = nn.Linear(dim, dim)

        def forward(self, x):
            B, N, _ = x.shape
            q, k, v = self.qkv(x).reshape(B, N, 3, heads, dim // heads).permute(2, 0, 3, 1, 4)
            y = F.scaled_dot_product_attention(q, k, v)
            return self.proj(y.transpose(1, 2).reshape(B, N, dim))

    class Mlp(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.fc1 = nn.Linear(dim, 4 * dim)
            self.fc2 = nn.Linear(4 * dim, dim)

        def forward(self, x):
            return self.fc2(F.gelu(self.fc1(x)))

    class SwiGLU(nn.Module):
        """DINOv2's ``SwiGLUFFNFused``: hidden = 8 · ⌈(2/3 · 4 · dim) / 8⌉ (4096 for ViT-g)."""

        def __init__(self) -> None:
            super().__init__()
            hidden = (int(4 * dim * 2 / 3) + 7) // 8 * 8
            self.w12 = nn.Linear(dim, 2 * hidden)
            self.w3 = nn.Linear(hidden, dim)

        def forward(self, x):
            a, b = self.w12(x).chunk(2, dim=-1)
            return self.w3(F.silu(a) * b)

    class LayerScale(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.gamma = nn.Parameter(torch.ones(dim))

        def forward(self, x):
            return x * self.gamma

    class ConvBN(nn.Module):
        """CricaVPR ``BasicConv2d``: conv (with bias) → BatchNorm (eps 1e-3) → ReLU."""

        def __init__(self, cin: int, cout: int, k: int) -> None:
            super().__init__()
            self.conv = nn.Conv2d(cin, cout, k, padding=k // 2)
            self.bn = nn.BatchNorm2d(cout, eps=1e-3)

        def forward(self, x):
            return F.relu(self.bn(self.conv(x)))

    class MultiScaleAdapter(nn.Module):
        """CricaVPR's adapter: ``D_fc1`` 768 → 384, ReLU; the patch grid through three branches (1×1 → 192;
        1×1 → 24 → 3×3 → 96; 1×1 → 24 → 5×5 → 96) concatenated back to 384 channels (the CLS token passes
        unchanged), plus the ``D_fc1`` output as a residual, then ``D_fc2`` 384 → 768."""

        def __init__(self, mid: int = 384) -> None:
            super().__init__()
            self.D_fc1 = nn.Linear(dim, mid)
            self.branch1 = ConvBN(mid, 192, 1)
            self.branch2 = nn.Sequential(ConvBN(mid, 24, 1), ConvBN(24, 96, 3))
            self.branch3 = nn.Sequential(ConvBN(mid, 24, 1), ConvBN(24, 96, 5))
            self.D_fc2 = nn.Linear(mid, dim)

        def forward(self, x):
            x0 = F.relu(self.D_fc1(x))
            B, N, C = x0.shape
            s = int(math.isqrt(N - 1))
            grid = x0[:, 1:].transpose(1, 2).reshape(B, C, s, s)
            y = torch.cat([self.branch1(grid), self.branch2(grid), self.branch3(grid)], dim=1)
            y = torch.cat([x0[:, :1], y.flatten(2).transpose(1, 2)], dim=1)
            return self.D_fc2(y + x0)

    class Block(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.norm1 = nn.LayerNorm(dim, eps=1e-6)
            self.attn = Attention()
            self.ls1 = LayerScale()
            self.norm2 = nn.LayerNorm(dim, eps=1e-6)
            self.mlp = SwiGLU() if ffn == "swiglu" else Mlp()
            self.ls2 = LayerScale()
            if adapter:
                self.adapter = MultiScaleAdapter()

        def forward(self, x):
            x = x + self.ls1(self.attn(self.norm1(x)))
            n = self.norm2(x)
            y = self.mlp(n)
            if adapter:
                y = y + 0.2 * self.adapter(n)
            return x + self.ls2(y)

    class DinoViT(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.embed_dim, self.patch_size = dim, PATCH
            self.patch_embed = PatchEmbed()
            self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
            self.pos_embed = nn.Parameter(torch.zeros(1, 1 + (img_size // PATCH) ** 2, dim))
            if mask_token:
                self.mask_token = nn.Parameter(torch.zeros(1, dim))
            self.blocks = nn.ModuleList([Block() for _ in range(depth_)])
            self.norm = nn.LayerNorm(dim, eps=1e-6)

        def pos_encoding(self, gh: int, gw: int):
            """Position embeddings for an ``gh × gw`` grid: bicubic, scale (g + 0.1) / M as DINOv2 does."""
            M = int(math.isqrt(self.pos_embed.shape[1] - 1))
            if (gh, gw) == (M, M):
                return self.pos_embed
            grid = self.pos_embed[:, 1:].float().reshape(1, M, M, dim).permute(0, 3, 1, 2)
            grid = F.interpolate(grid, scale_factor=((gh + 0.1) / M, (gw + 0.1) / M), mode="bicubic",
                                 align_corners=False)
            assert grid.shape[-2:] == (gh, gw)
            grid = grid.permute(0, 2, 3, 1).reshape(1, gh * gw, dim).to(self.pos_embed.dtype)
            return torch.cat([self.pos_embed[:, :1], grid], dim=1)

        def prepare_tokens(self, x):
            B, _, H, W = x.shape
            if H % PATCH or W % PATCH:
                raise ValueError(f"DINOv2 needs H and W multiples of {PATCH}, got {H} × {W}")
            t = torch.cat([self.cls_token.expand(B, -1, -1), self.patch_embed(x)], dim=1)
            return t + self.pos_encoding(H // PATCH, W // PATCH)

        def forward_features(self, x, norm: bool = True, depth: int | None = None):
            grid = (x.shape[-2] // PATCH, x.shape[-1] // PATCH)
            t = self.prepare_tokens(x)
            for blk in self.blocks[:depth]:
                t = blk(t)
            return (self.norm(t) if norm else t), grid

        def forward(self, x):
            return self.forward_features(x)[0][:, 0]

    return DinoViT()


def _patch_map(tokens, grid):
    """``B × (1 + h·w) × D`` tokens → (``B × D × h × w`` patch map, ``B × D`` CLS token)."""
    B, _, D = tokens.shape
    return tokens[:, 1:].transpose(1, 2).reshape(B, D, *grid), tokens[:, 0]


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


def _ot_aggregator(channels: int = 768, clusters: int = 64, cluster_dim: int = 128, token_dim: int = 256,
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
    applied) → patch map + CLS → :func:`_ot_aggregator` (64 × 128 + 256 = 8448-d). 87.99 M parameters."""
    from torch import nn

    class Salad(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.backbone = _chain(model=build_dinov2("vitb14"))
            self.aggregator = _ot_aggregator(cluster_dim=128)

        def forward(self, x):
            return self.aggregator(*_patch_map(*self.backbone.model.forward_features(x, norm=True)))

    return Salad()


def build_megaloc():
    """MegaLoc (``model.safetensors``): ``backbone`` = DINOv2 ViT-B/14 without ``mask_token`` (final norm) →
    ``aggregator.agg`` (:func:`_ot_aggregator`, 64 × 256 + 256 = 16640-d) → ``aggregator.linear`` 16640 → 8448
    → L2. 228.64 M parameters. Inputs whose sides are not multiples of 14 are resized to the nearest ones."""
    from torch import nn
    from torch.nn import functional as F

    class MegaLoc(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.backbone = build_dinov2("vitb14", mask_token=False)
            self.aggregator = _chain(agg=_ot_aggregator(cluster_dim=256), linear=nn.Linear(16640, 8448))

        def forward(self, x):
            h, w = x.shape[-2:]
            if h % PATCH or w % PATCH:
                size = [max(PATCH, round(h / PATCH) * PATCH), max(PATCH, round(w / PATCH) * PATCH)]
                x = F.interpolate(x, size=size, mode="bilinear", antialias=True, align_corners=False)
            d = self.aggregator.agg(*_patch_map(*self.backbone.forward_features(x, norm=True)))
            return F.normalize(self.aggregator.linear(d), dim=-1)

    return MegaLoc()


def remap_megaloc_v1(state: dict[str, Any]) -> dict[str, Any]:
    """The pre-2026-01 ``megaloc.torch`` wrapped the hub DINOv2 as ``backbone.model.*`` with a ``mask_token``;
    the current architecture has ``backbone.*`` and no mask token (``reference/descriptors.md`` §2.8)."""
    if not any(k.startswith("backbone.model.") for k in state):
        return state
    out = {}
    for k, v in state.items():
        if k == "backbone.model.mask_token":
            continue
        out["backbone." + k[len("backbone.model."):] if k.startswith("backbone.model.") else k] = v
    return out


def build_boq_dinov2():
    """BoQ on DINOv2 (``dinov2_12288.pth``): ``backbone.dino`` = ViT-B/14 (keys include ``norm`` and
    ``mask_token``), run through all blocks **without** the final norm, patch tokens as a 768 × h × w map →
    the Bag-of-Queries aggregator (3×3 projection 768 → 384, 2 blocks × 64 queries, ``fc`` 128 → 32):
    384 × 32 = 12288-d. 95.21 M parameters."""
    from torch import nn

    from topobench.plugins.descriptors.official import boq_aggregator

    class BoQDino(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.backbone = _chain(dino=build_dinov2("vitb14"))
            self.aggregator = boq_aggregator(768, 384)

        def forward(self, x):
            return self.aggregator(_patch_map(*self.backbone.dino.forward_features(x, norm=False))[0])

    return BoQDino()


#: CricaVPR's regions of the 16 × 16 patch grid (224² input): 2 × 2 and 3 × 3 splits (edges 0:5, 5:11, 11:)
CRICA_SPLITS = ((0, 8, 16), (0, 5, 11, 16))


def build_cricavpr():
    """CricaVPR (``CricaVPR.pth``, ``model_state_dict`` with a DataParallel ``module.`` prefix): ``backbone`` =
    DINOv2 ViT-B/14 with multi-scale adapters; the normed CLS token plus GeM (``aggregation.1.p``, after a
    per-patch L2) over the 4 + 9 sub-regions of the 16 × 16 patch grid → 14 × 768 tokens → ``encoder`` (2
    ``TransformerEncoderLayer``: d 768, 16 heads, ff 2048, GELU, sequence-first) → flatten → L2 = 10752-d.
    The encoder is sequence-first and gets ``B × 14 × 768``, so **attention runs across the images of a
    batch** (the official design): a descriptor depends on its batch. 106.76 M parameters."""
    import torch
    from torch import nn
    from torch.nn import functional as F

    from topobench.plugins.descriptors.official import _modules

    L2Norm, GeM = _modules()

    class CricaVPR(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.backbone = build_dinov2("vitb14", adapter=True)
            self.aggregation = nn.Sequential(L2Norm(), GeM(), nn.Flatten())
            layer = nn.TransformerEncoderLayer(768, 16, 2048, dropout=0.1, activation="gelu", batch_first=False)
            self.encoder = nn.TransformerEncoder(layer, num_layers=2, enable_nested_tensor=False)

        def forward(self, x):
            tokens, grid = self.backbone.forward_features(x, norm=True)
            if grid != (16, 16):
                raise ValueError(f"CricaVPR's region split needs a 224 × 224 input (16 × 16 patches), got {grid}")
            fmap, cls = _patch_map(tokens, grid)
            regions = [cls]
            for edges in CRICA_SPLITS:
                for r0, r1 in zip(edges[:-1], edges[1:], strict=True):
                    for c0, c1 in zip(edges[:-1], edges[1:], strict=True):
                        regions.append(self.aggregation(fmap[:, :, r0:r1, c0:c1]))
            z = self.encoder(torch.stack(regions, dim=1))                    # batch axis = sequence axis
            return F.normalize(z.flatten(1), dim=-1)

    return CricaVPR()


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
