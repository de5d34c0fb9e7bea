"""Official VPR descriptors (paper ``sec:experiments:descriptor``), reimplemented from
``reference/descriptors.md`` §2 with the official checkpoints' parameter names, so the published files load
**strictly** (no code copied; MixVPR has no licence file, so it is written from its description).

Families here: BoQ (``boq``: ResNet-50 + Bag-of-Queries, 16384-d, 384² bicubic), NetVLAD (``netvlad``:
VGG16 + NetVLAD + PCA whitening to 4096, from the MatConvNet ``.mat``), ImRet (``imret``: cirtorch ResNet-101
GeM + learned whitening, the paper's ALLOM descriptor), CosPlace (``cosplace128`` … ``cosplace2048``),
EigenPlaces (``eigenplaces128/256/512/2048``), MixVPR (``mixvpr128``, ``mixvpr512`` — the paper's default —,
``mixvpr4096``); ResNets with torchvision's module names, built with random init (nothing is downloaded).
Preprocessing: ImageNet normalisation (NetVLAD: RGB 0–255 minus its mean image); CosPlace/EigenPlaces at full
resolution, MixVPR 320² and BoQ 384² (bicubic), ImRet longer side ≤ 1024.
On DINOv2 (``topobench.plugins.descriptors.dinov2``): SALAD (``salad``), MegaLoc (``megaloc``), CricaVPR
(``cricavpr``), AnyLoc (``anyloc``: ViT-g/14 + a domain vocabulary), BoQ-DINOv2 (``boq-dinov2``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from topobench.harness.specs import Descriptor
from topobench.plugins.weights import WeightSpec, load_strict, require_weights

__all__ = ["build_resnet", "build_cosplace", "build_mixvpr", "build_netvlad", "build_boq_resnet50", "boq_aggregator",
           "anyloc_centers_spec", "load_anyloc_centers", "FIXED_INPUT",
           "resnet_trunk", "load_netvlad_mat", "build_preset", "OfficialDescriptor", "PRESETS", "MIXVPR_SHAPES"]

MEAN, STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)
MIXVPR_SHAPES = {128: (64, 2), 512: (256, 2), 4096: (1024, 4)}   # dim → (out_channels, out_rows)
MIXVPR_FILES = {128: "resnet50_MixVPR_128_channels(64)_rows(2).ckpt",
                512: "resnet50_MixVPR_512_channels(256)_rows(2).ckpt",
                4096: "resnet50_MixVPR_4096_channels(1024)_rows(4).ckpt"}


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


def _chain(**parts):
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


def _modules():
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


def build_cosplace(dim: int, depth: int = 50):
    """CosPlace / EigenPlaces ``GeoLocalizationNet``: ``backbone`` = ResNet children up to layer4 (keys
    ``backbone.{0,1,4,5,6,7}``), ``aggregation`` = L2Norm, GeM, Flatten, Linear(C, dim), L2Norm."""
    from torch import nn

    L2Norm, GeM = _modules()
    r = build_resnet(depth)

    return _chain(backbone=resnet_trunk(r),
                  aggregation=nn.Sequential(L2Norm(), GeM(), nn.Flatten(), nn.Linear(r.out_channels, dim), L2Norm()))


def build_imret(depth: int = 101, whiten: bool = True):
    """ImRet (cirtorch ``ImageRetrievalNet``): ``features`` = ResNet children up to layer4 (keys
    ``features.{0,1,4,5,6,7}``), GeM (``pool.p``, init 3), L2, ``whiten`` Linear(2048, 2048), L2. The original
    returns D × N; this module returns N × D."""
    from torch import nn
    from torch.nn import functional as F

    _, GeM = _modules()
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
    return _chain(backbone=_chain(net=resnet_trunk(r)), aggregator=boq_aggregator(r.out_channels, 512))


def build_netvlad(clusters: int = 64, whiten_dim: int | None = 4096):
    """NetVLAD (hloc's PyTorch form of the MatConvNet model): ``backbone`` = VGG16 ``features`` up to conv5_3
    before its ReLU (keys ``backbone.{0,2,5,…,28}``), per-location L2, ``netvlad`` (``score_proj`` 1×1 Conv1d
    without bias, ``centers`` D × K), soft assignment over K, residual sums, intra-normalisation, L2, then the
    optional PCA-whitening ``whiten`` Linear(D·K, whiten_dim) and L2."""
    import torch
    from torch import nn
    from torch.nn import functional as F

    cfg = [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512]
    layers: list[nn.Module] = []
    cin = 3
    for v in cfg:
        if v == "M":
            layers.append(nn.MaxPool2d(2, 2))
        else:
            layers += [nn.Conv2d(cin, v, 3, padding=1), nn.ReLU(inplace=True)]
            cin = v
    layers = layers[:-1]  # conv5_3 pre-activation

    class VLAD(nn.Module):
        def __init__(self, dim: int = 512) -> None:
            super().__init__()
            self.score_proj = nn.Conv1d(dim, clusters, 1, bias=False)
            self.centers = nn.Parameter(torch.empty(dim, clusters).normal_(0, 0.1))

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            b = x.size(0)
            desc = F.normalize(x.view(b, x.size(1), -1), dim=1)                  # B × D × N
            assign = F.softmax(self.score_proj(desc), dim=1)                      # B × K × N
            resid = desc.unsqueeze(2) - self.centers.unsqueeze(0).unsqueeze(-1)   # B × D × K × N
            vlad = (resid * assign.unsqueeze(1)).sum(-1)                          # B × D × K
            return F.normalize(F.normalize(vlad, dim=1).view(b, -1), dim=1)

    class NetVLAD(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.backbone = nn.Sequential(*layers)
            self.netvlad = VLAD()
            self.whiten = nn.Linear(512 * clusters, whiten_dim) if whiten_dim else None

        def forward(self, x):
            v = self.netvlad(self.backbone(x))
            return v if self.whiten is None else F.normalize(self.whiten(v), dim=1)

    return NetVLAD()


def load_netvlad_mat(model, path) -> np.ndarray:
    """Load a MatConvNet NetVLAD (``Pitts30K_struct.mat``, ``TokyoTM_struct.mat``: ``net.layers`` cells, exported
    by netvlad_tf_open) into :func:`build_netvlad`'s model as hloc does: conv weights S×S×IN×OUT → OUT×IN×S×S in
    layer order, layer 30 = NetVLAD (score D×K → K×D×1, centres **negated**), layer 33 = whitening (1×1×IN×OUT →
    OUT×IN, bias). Returns the RGB mean (0–255) of ``meta.normalization.averageImage``."""
    import torch
    from scipy.io import loadmat

    from topobench.harness.errors import UserError

    try:
        net = loadmat(str(path), struct_as_record=False, squeeze_me=True)["net"]
    except Exception as exc:  # noqa: BLE001 - any unreadable file is a user-facing error
        raise UserError(f"cannot read {path} as a MatConvNet NetVLAD struct: {type(exc).__name__}: {exc}") from None
    mat_layers = list(net.layers)
    if len(mat_layers) < 31:
        raise UserError(f"{path}: {len(mat_layers)} layers; expected VGG16 convs, NetVLAD at 30, whitening at 33")
    convs = [m for m in model.backbone if isinstance(m, torch.nn.Conv2d)]
    mat_convs = [layer for layer in mat_layers[:30] if getattr(layer, "type", "") == "conv"]
    if len(mat_convs) != len(convs):
        raise UserError(f"{path}: {len(mat_convs)} conv layers before the NetVLAD layer, the model has {len(convs)}")
    with torch.no_grad():
        for conv, layer in zip(convs, mat_convs, strict=True):
            w, b = layer.weights
            w = torch.from_numpy(np.ascontiguousarray(np.asarray(w, np.float32).transpose(3, 2, 0, 1)))
            if tuple(w.shape) != tuple(conv.weight.shape):
                raise UserError(f"{path}: conv layer {layer.name!r} has shape {tuple(w.shape)}, expected "
                                f"{tuple(conv.weight.shape)}")
            conv.weight.copy_(w)
            conv.bias.copy_(torch.from_numpy(np.asarray(b, np.float32).reshape(-1)))
        score, centres = mat_layers[30].weights
        model.netvlad.score_proj.weight.copy_(torch.from_numpy(np.asarray(score, np.float32).T[:, :, None].copy()))
        model.netvlad.centers.copy_(torch.from_numpy(-np.asarray(centres, np.float32)))
        if model.whiten is not None:
            if len(mat_layers) < 34:
                raise UserError(f"{path}: no whitening layer 33 (use the unwhitened preset)")
            w, b = mat_layers[33].weights
            w = np.asarray(w, np.float32).reshape(-1, np.asarray(w).shape[-1]).T
            if w.shape != tuple(model.whiten.weight.shape):
                raise UserError(f"{path}: whitening {w.shape}, expected {tuple(model.whiten.weight.shape)}")
            model.whiten.weight.copy_(torch.from_numpy(np.ascontiguousarray(w)))
            model.whiten.bias.copy_(torch.from_numpy(np.asarray(b, np.float32).reshape(-1)))
    mean = np.asarray(net.meta.normalization.averageImage, np.float64)
    return mean.reshape(-1, 3).mean(0)


def build_mixvpr(dim: int = 512, in_channels: int = 1024, in_hw: int = 20, mix_depth: int = 4, mlp_ratio: int = 1):
    """MixVPR: ``backbone.model`` = ResNet-50 cropped after layer3 (1024 × 20 × 20 at 320²), ``aggregator`` =
    ``mix_depth`` feature mixers over the flattened spatial axis (LayerNorm → Linear → ReLU → Linear, residual;
    keys ``mix.{0,1,3}``), ``channel_proj`` (1024 → out_channels), ``row_proj`` (400 → out_rows), flatten, L2."""
    import torch
    from torch import nn
    from torch.nn import functional as F

    out_channels, out_rows = MIXVPR_SHAPES[dim]
    hw = in_hw * in_hw

    class Mixer(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.mix = nn.Sequential(nn.LayerNorm(hw), nn.Linear(hw, hw * mlp_ratio), nn.ReLU(),
                                     nn.Linear(hw * mlp_ratio, hw))

        def forward(self, x):
            return x + self.mix(x)

    class Aggregator(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.mix = nn.Sequential(*[Mixer() for _ in range(mix_depth)])
            self.channel_proj = nn.Linear(in_channels, out_channels)
            self.row_proj = nn.Linear(hw, out_rows)

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            x = self.mix(x.flatten(2))                                   # B × C × (H·W)
            x = self.channel_proj(x.permute(0, 2, 1)).permute(0, 2, 1)   # B × out_channels × (H·W)
            x = self.row_proj(x)                                         # B × out_channels × out_rows
            return F.normalize(x.flatten(1), p=2, dim=-1)

    return _chain(backbone=_chain(model=build_resnet(50, drop_layer4=True)), aggregator=Aggregator())


def _specs() -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for dim in (128, 256, 512, 1024, 2048):
        out[f"cosplace{dim}"] = {"family": "cosplace", "dim": dim, "weights": WeightSpec(
            f"cosplace{dim}", f"ResNet50_{dim}_cosplace.pth",
            f"https://github.com/gmberton/CosPlace/releases/download/v1.0/ResNet50_{dim}_cosplace.pth", "MIT")}
    for dim in (128, 256, 512, 2048):
        out[f"eigenplaces{dim}"] = {"family": "eigenplaces", "dim": dim, "weights": WeightSpec(
            f"eigenplaces{dim}", f"ResNet50_{dim}_eigenplaces.pth",
            f"https://github.com/gmberton/EigenPlaces/releases/download/v1.0/ResNet50_{dim}_eigenplaces.pth", "MIT")}
    for dim, f in MIXVPR_FILES.items():
        out[f"mixvpr{dim}"] = {"family": "mixvpr", "dim": dim, "weights": WeightSpec(
            f"mixvpr{dim}", f, "Google Drive links in the README of github.com/amaralibey/MixVPR",
            "no licence file (all rights reserved unless the authors say otherwise)")}
    out["netvlad"] = {"family": "netvlad", "dim": 4096, "weights": WeightSpec(
        "netvlad", "Pitts30K_struct.mat", "https://cvg-data.inf.ethz.ch/hloc/netvlad/Pitts30K_struct.mat "
        "(Arandjelović et al.'s VGG16 NetVLAD, Pitts30k, converted by netvlad_tf_open)", "MIT")}
    out["boq"] = {"family": "boq", "dim": 16384, "weights": WeightSpec(
        "boq", "resnet50_16384.pth",
        "https://github.com/amaralibey/Bag-of-Queries/releases/download/v1.0/resnet50_16384.pth", "MIT")}
    out["imret"] = {"family": "imret", "dim": 2048, "weights": WeightSpec(
        "imret", "rSfM120k-tl-resnet101-gem-w-a155e54.pth",
        "http://cmp.felk.cvut.cz/cnnimageretrieval/data/networks/retrieval-SfM-120k/"
        "rSfM120k-tl-resnet101-gem-w-a155e54.pth", "MIT")}
    # DINOv2 families (topobench.plugins.descriptors.dinov2)
    out["salad"] = {"family": "salad", "dim": 8448, "weights": WeightSpec(
        "salad", "dino_salad.ckpt", "https://github.com/serizba/salad/releases/download/v1.0.0/dino_salad.ckpt",
        "GPL-3.0")}
    out["megaloc"] = {"family": "megaloc", "dim": 8448, "weights": WeightSpec(
        "megaloc", "model.safetensors", "https://huggingface.co/gberton/MegaLoc (model.safetensors; the older "
        "https://github.com/gmberton/MegaLoc/releases/download/v1.0/megaloc.torch also loads)", "MIT")}
    out["cricavpr"] = {"family": "cricavpr", "dim": 10752, "weights": WeightSpec(
        "cricavpr", "CricaVPR.pth", "https://github.com/Lu-Feng/CricaVPR/releases/download/v1.0/CricaVPR.pth",
        "MIT")}
    out["anyloc"] = {"family": "anyloc", "dim": 49152, "weights": WeightSpec(
        "anyloc", "dinov2_vitg14_pretrain.pth",
        "https://dl.fbaipublicfiles.com/dinov2/dinov2_vitg14/dinov2_vitg14_pretrain.pth", "Apache-2.0")}
    out["boq-dinov2"] = {"family": "boq-dinov2", "dim": 12288, "weights": WeightSpec(
        "boq-dinov2", "dinov2_12288.pth",
        "https://github.com/amaralibey/Bag-of-Queries/releases/download/v1.0/dinov2_12288.pth", "MIT")}
    backbones = {"cosplace": "ResNet-50", "eigenplaces": "ResNet-50", "mixvpr": "ResNet-50 (to layer3)",
                 "netvlad": "VGG16", "boq": "ResNet-50 (to layer3)", "imret": "ResNet-101", "salad": "DINOv2 ViT-B/14",
                 "megaloc": "DINOv2 ViT-B/14", "cricavpr": "DINOv2 ViT-B/14 + adapters",
                 "anyloc": "DINOv2 ViT-g/14 (block 31)", "boq-dinov2": "DINOv2 ViT-B/14"}
    for spec in out.values():
        spec["backbone"] = backbones[spec["family"]]
    return out


def anyloc_centers_spec(domain: str) -> WeightSpec:
    """AnyLoc's second file: the VLAD vocabulary of one domain (32 × 1536 cluster centres)."""
    if domain not in ANYLOC_DOMAINS:
        from topobench.harness.errors import UserError

        raise UserError(f"anyloc domain {domain!r}: one of {', '.join(ANYLOC_DOMAINS)}")
    name = f"dinov2_vitg14_l31_value_c32_{domain}_c_centers.pt"
    return WeightSpec("anyloc", name, f"https://github.com/AnyLoc/DINO/releases/download/v1/{name}", "BSD-3-Clause")


ANYLOC_DOMAINS = ("indoor", "urban", "aerial", "structured", "unstructured", "global")
PRESETS = _specs()


def build_preset(name: str):
    """The random-init architecture of a preset (what its weights file must fit)."""
    spec = PRESETS[name]
    if spec["family"] == "mixvpr":
        return build_mixvpr(spec["dim"])
    if spec["family"] == "imret":
        return build_imret()
    if spec["family"] == "netvlad":
        return build_netvlad(whiten_dim=spec["dim"])
    if spec["family"] == "boq":
        return build_boq_resnet50()
    if spec["family"] in ("salad", "megaloc", "cricavpr", "anyloc", "boq-dinov2"):
        from topobench.plugins.descriptors import dinov2

        return {"salad": dinov2.build_salad, "megaloc": dinov2.build_megaloc, "cricavpr": dinov2.build_cricavpr,
                "anyloc": dinov2.build_anyloc, "boq-dinov2": dinov2.build_boq_dinov2}[spec["family"]]()
    return build_cosplace(spec["dim"])


#: fixed network input (W, H) and interpolation per family (``reference/descriptors.md`` §2): MixVPR's linear
#: layers are tied to a 20 × 20 map; BoQ evaluates at 384² (ResNet) / 322² (DINOv2), bicubic; SALAD's README
#: evaluation at 322², bilinear; CricaVPR's region split assumes 224², bilinear. The others run at full
#: resolution (MegaLoc resizes to multiples of 14 inside; AnyLoc centre-crops to them).
FIXED_INPUT = {"mixvpr": ((320, 320), "cubic"), "boq": ((384, 384), "cubic"), "boq-dinov2": ((322, 322), "cubic"),
               "salad": ((322, 322), "linear"), "cricavpr": ((224, 224), "linear")}
#: CricaVPR's cross-image encoder makes a descriptor depend on its batch: the official evaluation batches 16
CRICAVPR_BATCH = 16


class OfficialDescriptor(Descriptor):
    """One official preset (see :data:`PRESETS`): random-init architecture + strictly loaded weights.

    Batching: every family but CricaVPR is batch-independent (``batch_size`` only trades memory for speed).
    CricaVPR attends across the images of a batch, so its policy is fixed and part of the fingerprint:
    consecutive images in groups of ``batch_size`` (default 16, the official evaluation's), the last group
    smaller — a sequence's descriptors are computed in frame order, so each frame's descriptor is determined by
    its 16-frame block. AnyLoc needs a second file, the VLAD vocabulary of ``domain`` (``centers`` names it
    directly)."""

    default_conf: dict[str, Any] = {"preset": "mixvpr512", "weights": None, "batch_size": None, "device": "auto",
                                    "resize": None, "domain": "indoor", "centers": None, "half": False}

    def __init__(self, preset: str = "mixvpr512", weights: str | None = None, batch_size: int | None = None,
                 device: str = "auto", resize: list[int] | None = None, domain: str = "indoor",
                 centers: str | None = None, half: bool = False) -> None:
        from topobench.harness.errors import UserError

        if preset not in PRESETS:
            raise UserError(f"unknown descriptor preset {preset!r}; presets: {', '.join(PRESETS)}")
        spec = PRESETS[preset]
        self.name, self.family, self.dim, self.spec = preset, spec["family"], spec["dim"], spec["weights"]
        self.weights = weights
        self.batch_size = int(batch_size) if batch_size else (CRICAVPR_BATCH if self.family == "cricavpr" else 8)
        self._device = device
        self.half = bool(half)   # fp16 autocast on CUDA (SALAD's README evaluates that way); ignored on CPU
        fixed = FIXED_INPUT.get(self.family)
        self.resize = fixed[0] if fixed else (tuple(resize) if resize else None)
        self.interpolation = fixed[1] if fixed else "cubic"
        self.mean, self.std = MEAN, STD  # ImRet: replaced by its checkpoint's meta mean/std on load
        self.max_side = 1024 if self.family in ("imret", "anyloc") else None
        self.rgb_mean = np.array([123.68, 116.78, 103.94])  # NetVLAD: replaced by the file's averageImage
        self._model = None
        self._sha: str | None = None
        self.domain, self.centers = domain, centers
        self.extra_specs = [anyloc_centers_spec(domain)] if self.family == "anyloc" else []
        require_weights(self.spec, weights)  # fail before any work, with where to put the file
        for extra in self.extra_specs:
            require_weights(extra, centers, key="centers")

    def build(self):
        return build_preset(self.name)

    def _load(self):
        if self._model is None:
            import torch

            model = self.build()
            path = require_weights(self.spec, self.weights)
            if self.family == "netvlad" and path.suffix == ".mat":
                from topobench.plugins.weights import sha256_of

                self._sha = sha256_of(path)
                self.rgb_mean = load_netvlad_mat(model, path)
            elif self.family == "anyloc":
                self._sha = load_strict(model.backbone, path, self.spec) + "+" + load_anyloc_centers(
                    model, require_weights(self.extra_specs[0], self.centers, key="centers"))
            else:
                from topobench.plugins.descriptors.dinov2 import remap_megaloc_v1
                from topobench.plugins.weights import read_state

                raw = read_state(path)   # read once: ImRet's normalisation is in the same file's "meta"
                self._sha = load_strict(model, path, self.spec, state=raw,
                                        remap=remap_megaloc_v1 if self.family == "megaloc" else None)
                if self.family == "imret":
                    meta = raw.get("meta", {}) if isinstance(raw, dict) else {}
                    self.mean = tuple(meta.get("mean", MEAN))
                    self.std = tuple(meta.get("std", STD))
            self._dev = ("cuda" if torch.cuda.is_available() else "cpu") if self._device == "auto" else self._device
            self._model = model.eval().to(self._dev)
        return self._model

    def preprocess(self, images: list[np.ndarray]):
        """uint8 RGB → ImageNet-normalised float tensor, resized to the family's fixed input
        (:data:`FIXED_INPUT`), or thumbnailed to a longer side ≤ 1024 (ImRet, AnyLoc), AnyLoc then centre-cropped
        to multiples of 14; NetVLAD: RGB 0–255 minus its mean image."""
        import cv2
        import torch

        arr = []
        for im in images:
            if self.resize and (im.shape[1], im.shape[0]) != self.resize:
                shrink = self.resize[0] * self.resize[1] < im.shape[0] * im.shape[1]
                interp = {"cubic": cv2.INTER_CUBIC, "linear": cv2.INTER_AREA if shrink else cv2.INTER_LINEAR}
                im = cv2.resize(im, self.resize, interpolation=interp[self.interpolation])
            elif self.max_side and max(im.shape[:2]) > self.max_side:  # thumbnail, longer side 1024
                f = self.max_side / max(im.shape[:2])
                im = cv2.resize(im, (round(im.shape[1] * f), round(im.shape[0] * f)), interpolation=cv2.INTER_AREA)
            if self.family == "anyloc":  # AnyLoc's demo: centre crop to multiples of the 14-pixel patch
                h, w = (im.shape[0] // 14) * 14, (im.shape[1] // 14) * 14
                y0, x0 = (im.shape[0] - h) // 2, (im.shape[1] - w) // 2
                im = im[y0:y0 + h, x0:x0 + w]
            arr.append(im)
        x = torch.from_numpy(np.stack(arr)).permute(0, 3, 1, 2).float()
        if self.family == "netvlad":  # RGB 0–255 minus the mean image, std 1
            return x - torch.tensor(self.rgb_mean, dtype=torch.float32).view(1, 3, 1, 1)
        x = x / 255.0
        return (x - torch.tensor(self.mean).view(1, 3, 1, 1)) / torch.tensor(self.std).view(1, 3, 1, 1)

    def describe(self, images: list[np.ndarray]) -> np.ndarray:
        import contextlib

        import torch

        model = self._load()
        out = []
        amp = (torch.autocast("cuda", dtype=torch.float16) if self.half and self._dev.startswith("cuda")
               else contextlib.nullcontext())
        with torch.inference_mode(), amp:
            for i in range(0, len(images), self.batch_size):
                d = model(self.preprocess(images[i:i + self.batch_size]).to(self._dev))
                out.append(torch.nn.functional.normalize(d.float(), dim=1).cpu().numpy())
        return np.concatenate(out).astype(np.float32) if out else np.zeros((0, self.dim), np.float32)

    @property
    def fingerprint(self) -> dict[str, Any]:
        if self._sha is None:  # the files' content names the computation (before and after loading alike)
            from topobench.plugins.weights import sha256_of

            self._sha = sha256_of(require_weights(self.spec, self.weights))
            for extra in self.extra_specs:
                self._sha += "+" + sha256_of(require_weights(extra, self.centers, key="centers"))
        fp = {"name": self.name, "dim": self.dim, "resize": self.resize, "weights_sha256": self._sha, "code": 1}
        if self.family == "cricavpr":
            fp["batch_size"] = self.batch_size   # its descriptors depend on the batch
        if self.half:
            fp["half"] = True
        return fp


def load_anyloc_centers(model, path) -> str:
    """AnyLoc's vocabulary file (``torch.load``: a ``clusters × D`` tensor) into ``model.centers``; its sha256."""
    import torch

    from topobench.harness.errors import UserError
    from topobench.plugins.weights import read_state, sha256_of

    c = read_state(path)
    if isinstance(c, dict):  # tolerate {"c_centers": tensor} / {"centers": tensor}
        c = next((v for v in c.values() if isinstance(v, torch.Tensor)), None)
    if not isinstance(c, torch.Tensor) or tuple(c.shape) != tuple(model.centers.shape):
        raise UserError(f"{path}: expected a {tuple(model.centers.shape)} tensor of cluster centres, got "
                        f"{tuple(c.shape) if isinstance(c, torch.Tensor) else type(c).__name__}")
    model.centers.copy_(c.float())
    return sha256_of(path)
