"""What the torch-based FF3D adapters share (``reference/ff3d.md`` §1): the typed :class:`FF3DPreset` every
learned family lists its presets with (DA3 and the GitHub-installed families alike), and device choice and
autocast (:class:`TorchDevice`)."""

from __future__ import annotations

import contextlib
import importlib.util
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from topobench.plugins.catalogs import preset_table  # noqa: F401 - re-exported (the family modules' import)
from topobench.plugins.weights import WeightSpec, weights_status

__all__ = ["FF3DPreset", "preset_table", "preset_status", "TorchDevice"]


@dataclass(frozen=True)
class FF3DPreset:
    """One published model of an FF3D family: its registry name, Hugging Face repository, weights licence, its
    weights (:class:`~topobench.plugins.weights.WeightSpec`: the file, where it is published, where it is
    looked for), the install command of its package and the package's top-level module (probed, without
    importing it, by ``bench plugins``).

    ``random_config``: the constructor arguments of a ``random_init`` build where the released architecture is
    known without its ``config.json`` (None: ``--set ff3d.config=FILE.json`` is needed). ``network``: the
    import path of the network class where a family's presets build different classes (π³ / π³-X)."""

    name: str
    repo: str
    licence: str
    weights: WeightSpec
    install: str
    package: str
    random_config: Mapping[str, Any] | None = field(default=None, hash=False)
    network: str | None = None

    @property
    def description(self) -> str:
        """The one-line ``bench plugins`` description."""
        return f"{self.name} ({self.repo}; weights {self.licence})"




def preset_status(preset: FF3DPreset) -> Callable[[dict[str, Any]], str]:
    """The registry status probe of a preset: "needs package: <install>" while its package is missing (found
    without importing it), "ready" for a ``random_init`` build, else whether its weights are found."""

    def status(conf: dict[str, Any]) -> str:
        if importlib.util.find_spec(preset.package) is None:
            return f"needs package: {preset.install}"
        if conf.get("random_init"):
            return "ready"
        return weights_status(preset.weights)(conf)

    return status


class TorchDevice:
    """``device`` ("auto" → CUDA when available) and ``dtype``: bf16 autocast on CUDA where supported, fp16
    otherwise, fp32 on CPU or with ``half`` off — as the official inference code of DA3, VGGT and π³ does.
    Subclasses set ``_device`` and ``half``."""

    _device: str = "auto"
    half: bool = True

    @property
    def device(self) -> str:
        import torch

        if self._device == "auto":
            return "cuda" if torch.cuda.is_available() else "cpu"
        return self._device

    @property
    def dtype(self) -> str:
        import torch

        if not (self.half and self.device.startswith("cuda")):
            return "float32"
        return "bfloat16" if torch.cuda.is_bf16_supported() else "float16"

    def autocast(self):
        import torch

        if self.dtype == "float32":
            return contextlib.nullcontext()
        return torch.autocast("cuda", dtype=getattr(torch, self.dtype))
