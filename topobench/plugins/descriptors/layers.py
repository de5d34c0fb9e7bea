"""Layers shared by the official descriptor families (``reference/descriptors.md`` §2): a torchvision-named
ResNet and its checkpoint trunk, a DINOv2 ViT with the official module names, GeM pooling and L2
normalisation, and :func:`chain`, which keeps a checkpoint's key prefixes. Everything here is built with random
init (nothing is downloaded); torch is imported inside the builders, so importing this module is cheap.

A family module (``cosplace``, ``mixvpr``, ``salad``, …) imports from here and from ``base``; no family module
imports another one except to reuse its published aggregator (``eigenplaces`` ← ``cosplace``, ``megaloc`` ←
``salad``, ``boq_dinov2`` ← ``boq``).
"""

from __future__ import annotations

import math

__all__ = ["build_resnet", "resnet_trunk", "chain", "gem_l2", "VIT_ARCHS", "PATCH", "build_dinov2", "patch_map"]


def build_resnet(depth: int = 50, drop_layer4: bool = False):
    """A ResNet-18/50/101 with torchvision's module and parameter names (``conv1``, ``bn1``, ``layer1.0.conv1``,
    ``layer1.0.downsample.0``, …), random init; ``drop_layer4`` sets ``layer4`` to None (MixVPR's crop)."""
    from torch import nn

    class Bottleneck(nn.Module):
        expansion = 4

        def __init__(self, cin: int, width: int, stride: int = 1, downsample=None) -> None:
            super().__init__()
            self.conv1 = nn.Conv2d(cin, width, 1, bias=False)
            self.bn1 = nn.BatchNorm2d(width)
            self.conv2 = nn.Conv2d(width, width, 3, stride, 1, bias=False)
            self.bn2 = nn.BatchNorm2d(width)
            self.conv3 = nn.Conv2d(width, width * 4, 1, bias=False)
            self.bn3 = nn.BatchNorm2d(width * 4)
            self.relu = nn.ReLU(inplace=True)
            self.downsample = downsample

        def forward(self, x):
            idt = x if self.downsample is None else self.downsample(x)
            y = self.relu(self.bn1(self.conv1(x)))
            y = self.relu(self.bn2(self.conv2(y)))
            return self.relu(self.bn3(self.conv3(y)) + idt)

    class Basic(nn.Module):
        expansion = 1

        def __init__(self, cin: int, width: int, stride: int = 1, downsample=None) -> None:
            super().__init__()
            self.conv1 = nn.Conv2d(cin, width, 3, stride, 1, bias=False)
            self.bn1 = nn.BatchNorm2d(width)
            self.relu = nn.ReLU(inplace=True)
            self.conv2 = nn.Conv2d(width, width, 3, 1, 1, bias=False)
            self.bn2 = nn.BatchNorm2d(width)
            self.downsample = downsample

        def forward(self, x):
            idt = x if self.downsample is None else self.downsample(x)
            y = self.relu(self.bn1(self.conv1(x)))
            return self.relu(self.bn2(self.conv2(y)) + idt)

    block, counts = {18: (Basic, [2, 2, 2, 2]), 50: (Bottleneck, [3, 4, 6, 3]),
                     101: (Bottleneck, [3, 4, 23, 3])}[depth]

    class ResNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
            self.bn1 = nn.BatchNorm2d(64)
            self.relu = nn.ReLU(inplace=True)
            self.maxpool = nn.MaxPool2d(3, 2, 1)
            cin = 64
            for i, (n, width) in enumerate(zip(counts, (64, 128, 256, 512), strict=True)):
                layers = []
                for k in range(n):
                    stride = 2 if (k == 0 and i > 0) else 1
                    down = None
                    if k == 0 and (stride != 1 or cin != width * block.expansion):
                        down = nn.Sequential(nn.Conv2d(cin, width * block.expansion, 1, stride, bias=False),
                                             nn.BatchNorm2d(width * block.expansion))
                    layers.append(block(cin, width, stride, down))
                    cin = width * block.expansion
                setattr(self, f"layer{i + 1}", nn.Sequential(*layers))
            self.out_channels = cin
            if drop_layer4:
                self.layer4 = None
                self.out_channels = cin // 2

        def forward(self, x):
            x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
            x = self.layer3(self.layer2(self.layer1(x)))
            return x if self.layer4 is None else self.layer4(x)

    return ResNet()


def resnet_trunk(r):
    """A ResNet's ``children()[:-2]`` as one ``nn.Sequential`` (indices 0 conv1, 1 bn1, 2 relu, 3 maxpool,
    4–7 layer1–4; layer4 left out when the model dropped it): the layout CosPlace, ImRet and BoQ checkpoints use."""
    from torch import nn

    return nn.Sequential(*[m for m in (r.conv1, r.bn1, r.relu, r.maxpool, r.layer1, r.layer2, r.layer3, r.layer4)
                           if m is not None])


def chain(**parts):
    """An ``nn.Module`` whose named children run in order: keeps a checkpoint's key prefixes (``backbone.``,
    ``aggregator.``, ``backbone.net.``, …) without a wrapper class per model."""
    from torch import nn

    class Chain(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            for name, module in parts.items():
                setattr(self, name, module)

        def forward(self, x):
            for module in self.children():
                x = module(x)
            return x

    return Chain()


def gem_l2():
    """The classes ``(L2Norm, GeM)``: per-row L2 normalisation (over dim 1) and generalised-mean pooling."""
    import torch
    from torch import nn
    from torch.nn import functional as F

    class L2Norm(nn.Module):
        def forward(self, x):
            return F.normalize(x, p=2, dim=1)

    class GeM(nn.Module):
        """Generalised mean pooling, ``p`` learned (CosPlace ``layers.GeM``: p = 3, eps = 1e-6)."""

        def __init__(self, p: float = 3.0, eps: float = 1e-6) -> None:
            super().__init__()
            self.p = nn.Parameter(torch.ones(1) * p)
            self.eps = eps

        def forward(self, x):
            return F.avg_pool2d(x.clamp(min=self.eps).pow(self.p), (x.size(-2), x.size(-1))).pow(1.0 / self.p)

    return L2Norm, GeM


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


def patch_map(tokens, grid):
    """``B × (1 + h·w) × D`` tokens → (``B × D × h × w`` patch map, ``B × D`` CLS token)."""
    B, _, D = tokens.shape
    return tokens[:, 1:].transpose(1, 2).reshape(B, D, *grid), tokens[:, 0]
