"""NetVLAD (``netvlad``; ``reference/descriptors.md`` §2): VGG16 + NetVLAD + PCA whitening to 4096, from the
MatConvNet ``.mat`` (a PyTorch state dict of :func:`build_netvlad` loads too); input RGB 0–255 minus the
file's mean image, full resolution."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from topobench.harness.errors import UserError
from topobench.plugins.descriptors.base import OfficialDescriptor, Preset
from topobench.plugins.descriptors.published import PUBLISHED
from topobench.plugins.weights import WeightSpec, sha256_of

__all__ = ["build_netvlad", "load_netvlad_mat", "NetVLAD", "PRESETS"]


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


class NetVLAD(OfficialDescriptor, published=PUBLISHED["netvlad"]):
    """NetVLAD on VGG16: RGB 0–255 minus the mean image (std 1), any input size."""

    #: the RGB mean image's channel means (0–255); replaced by the file's ``averageImage`` on load
    rgb_mean: np.ndarray = np.array([123.68, 116.78, 103.94])

    @classmethod
    def architecture(cls, preset: Preset):
        return build_netvlad(whiten_dim=preset.dim)

    @classmethod
    def verify_weights(cls, path: Path, spec: WeightSpec, conf: Mapping[str, Any]) -> str | None:
        """The MatConvNet ``.mat`` read into the architecture as at use (a state dict loads strictly)."""
        if Path(path).suffix != ".mat":
            return super().verify_weights(path, spec, conf)
        load_netvlad_mat(cls.architecture(cls.presets[conf["preset"]]), path)
        return None

    def load_weights(self, model, path) -> str:
        if path.suffix != ".mat":
            return super().load_weights(model, path)
        sha = sha256_of(path)
        self.rgb_mean = load_netvlad_mat(model, path)
        return sha

    def normalise(self, x):
        import torch

        return x - torch.tensor(self.rgb_mean, dtype=torch.float32).view(1, 3, 1, 1)


#: the family's preset (its row of :data:`~topobench.plugins.descriptors.published.PUBLISHED`)
PRESETS = NetVLAD.presets
