"""What the torch-based FF3D adapters share: device choice and autocast (``reference/ff3d.md`` §1)."""

from __future__ import annotations

import contextlib

__all__ = ["TorchDevice"]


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
