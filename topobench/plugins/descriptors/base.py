"""The common house of the official VPR descriptors (paper ``sec:experiments:descriptor``): a typed
:class:`Preset` per published model and :class:`OfficialDescriptor`, the pipeline every family shares —
random-init architecture, strictly loaded weights (``topobench.plugins.weights``), resizing, ImageNet
normalisation, batching, fingerprint.

A family module (``cosplace``, ``mixvpr``, ``salad``, …) subclasses :class:`OfficialDescriptor`, sets its class
attributes (fixed input, batch policy, …), lists its :data:`PRESETS` — or, for a family with one published model,
reads its row of :data:`~topobench.plugins.descriptors.published.PUBLISHED` (:class:`Published`) — and overrides
only the hooks where it differs (:meth:`~OfficialDescriptor.architecture`, :meth:`~OfficialDescriptor.load_weights`,
:meth:`~OfficialDescriptor.crop`, :meth:`~OfficialDescriptor.normalise`, :meth:`~OfficialDescriptor.extra_files`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from topobench.harness.errors import UserError
from topobench.harness.specs import Descriptor
from topobench.plugins.catalogs import preset_table  # noqa: F401 - re-exported (the family modules' import)
from topobench.plugins.weights import WeightSpec, load_strict, read_state, require_weights, sha256_of

__all__ = ["Preset", "Published", "preset_table", "OfficialDescriptor", "MEAN", "STD"]

#: ImageNet normalisation (every family but NetVLAD; ImRet replaces it with its checkpoint's ``meta``)
MEAN, STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class Preset:
    """One published model of a family: its registry name, output dimension, backbone (shown by
    ``bench plugins``) and its weights file (:class:`~topobench.plugins.weights.WeightSpec`: file name,
    where it is published, licence, checksum when known, where it is looked for)."""

    name: str
    family: str
    dim: int
    backbone: str
    weights: WeightSpec

    @classmethod
    def published(cls, name: str, family: str, dim: int, backbone: str, filename: str, source: str, licence: str,
                  **spec: Any) -> Preset:
        """A preset whose weights file is stored under the preset's own name (``spec``: further
        :class:`~topobench.plugins.weights.WeightSpec` fields, e.g. ``sha256``)."""
        return cls(name, family, dim, backbone, WeightSpec(name, filename, source, licence, **spec))

    @property
    def description(self) -> str:
        return f"{self.family} {self.backbone}, {self.dim}-d (official weights: {self.weights.filename})"


@dataclass(frozen=True)
class Published:
    """A family's only published model, as data (a row of
    :data:`~topobench.plugins.descriptors.published.PUBLISHED`): its preset and how the network takes an image.
    The family reads it with ``class BoQ(OfficialDescriptor, published=PUBLISHED["boq"])``, which sets its
    ``presets``, ``input_size``, ``interpolation`` and ``max_side`` (see :class:`OfficialDescriptor`)."""

    preset: Preset
    input_size: tuple[int, int] | None = None
    interpolation: str = "cubic"
    max_side: int | None = None

    @property
    def name(self) -> str:
        return self.preset.name

    @classmethod
    def of(cls, name: str, family: str, dim: int, backbone: str, filename: str, source: str, licence: str, *,
           input_size: tuple[int, int] | None = None, interpolation: str = "cubic",
           max_side: int | None = None) -> Published:
        """The row of a model whose weights file is stored under the preset's own name (:meth:`Preset.published`)."""
        return cls(Preset.published(name, family, dim, backbone, filename, source, licence), input_size,
                   interpolation, max_side)


#: the class attributes a :class:`Published` row sets
_FROM_ROW = ("presets", "input_size", "interpolation", "max_side")


class OfficialDescriptor(Descriptor):
    """One official preset of a family: random-init architecture + strictly loaded weights.

    Batching: every family but CricaVPR is batch-independent (``batch_size`` only trades memory for speed);
    a family with ``batch_dependent`` fixes its policy and puts ``batch_size`` in the fingerprint. ``resize``
    applies to the families without a fixed network input (``input_size``); ``half`` runs fp16 autocast on
    CUDA (ignored on CPU). ``domain`` and ``centers`` configure AnyLoc's vocabulary only; they are part of
    every family's configuration so that all official presets resolve to the same configuration keys (the run
    configuration, and with it the run id, hashes them)."""

    #: the family's presets; its name and the preset a bare constructor call builds default to the first one's
    presets: ClassVar[Mapping[str, Preset]] = {}
    family: ClassVar[str] = ""
    default_preset: ClassVar[str] = ""
    #: fixed network input (W, H) and its interpolation (``reference/descriptors.md`` §2); None: full resolution
    input_size: ClassVar[tuple[int, int] | None] = None
    interpolation: ClassVar[str] = "cubic"
    #: thumbnail to this longer side (when there is no fixed input)
    max_side: ClassVar[int | None] = None
    default_batch_size: ClassVar[int] = 8
    batch_dependent: ClassVar[bool] = False
    #: normalisation (instances may replace it from the checkpoint, ImRet does)
    mean: tuple[float, ...] = MEAN
    std: tuple[float, ...] = STD

    default_conf: ClassVar[dict[str, Any]] = {"preset": None, "weights": None, "batch_size": None,
                                              "device": "auto", "resize": None, "domain": "indoor",
                                              "centers": None, "half": False}

    def __init_subclass__(cls, published: Published | None = None, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if published is not None:
            if clash := [a for a in _FROM_ROW if a in vars(cls)]:
                raise TypeError(f"{cls.__name__} reads its published row and also sets {', '.join(clash)}")
            cls.presets = preset_table(published.preset)
            cls.input_size, cls.interpolation = published.input_size, published.interpolation
            cls.max_side = published.max_side
        first = next(iter(cls.presets.values()), None)
        if first is not None and "family" not in vars(cls):
            cls.family = first.family
        if first is not None and cls.default_preset not in cls.presets:
            cls.default_preset = first.name

    def __init__(self, preset: str | None = None, weights: str | None = None, batch_size: int | None = None,
                 device: str = "auto", resize: list[int] | None = None, domain: str = "indoor",
                 centers: str | None = None, half: bool = False) -> None:
        preset = preset or self.default_preset
        if preset not in self.presets:
            raise UserError(f"unknown {self.family or 'descriptor'} preset {preset!r}; presets: "
                            f"{', '.join(self.presets)}")
        spec = self.presets[preset]
        self.info = spec
        self.name, self.dim, self.spec = preset, spec.dim, spec.weights
        self.weights = weights
        self.batch_size = int(batch_size) if batch_size else self.default_batch_size
        self._device = device
        self.half = bool(half)
        if self.input_size is not None:
            self.resize: tuple[int, int] | None = tuple(self.input_size)  # type: ignore[assignment]
        else:
            self.resize = tuple(resize) if resize else None  # type: ignore[assignment]
        self._model = None
        self._sha: str | None = None
        self.domain, self.centers = domain, centers
        self._extra = self.extra_files({"domain": domain, "centers": centers})
        self.extra_specs = [s for s, _ in self._extra]
        require_weights(self.spec, weights)  # fail before any work, with where to put the file
        for extra, key in self._extra:
            require_weights(extra, centers, key=key)

    # ------------------------------------------------------------------------------- family hooks
    @classmethod
    def architecture(cls, preset: Preset):
        """The random-init network of ``preset`` (what its weights file must fit)."""
        raise NotImplementedError(f"{cls.__name__} does not build an architecture")

    @classmethod
    def extra_files(cls, conf: Mapping[str, Any]) -> list[tuple[WeightSpec, str]]:
        """Files beyond the preset's weights that configuration ``conf`` needs: (spec, config key naming it)."""
        return []

    @classmethod
    def verify_weights(cls, path: Path, spec: WeightSpec, conf: Mapping[str, Any]) -> str | None:
        """``bench weights verify`` (``topobench.harness.commands.weights_admin``): the file loaded strictly into the
        random-init architecture of ``conf``'s preset (raises :class:`UserError` when it does not fit)."""
        load_strict(cls.architecture(cls.presets[conf["preset"]]), path, spec)
        return None

    def build(self):
        return self.architecture(self.info)

    def load_weights(self, model, path) -> str:
        """Load the weights file at ``path`` into ``model`` (strictly); returns what the fingerprint records."""
        return load_strict(model, path, self.spec, state=read_state(path))

    def crop(self, im: np.ndarray) -> np.ndarray:
        """A per-image step after resizing (AnyLoc crops to multiples of the patch size)."""
        return im

    def normalise(self, x):
        """``B × 3 × H × W`` float RGB 0–255 → the network's input (ImageNet mean and std)."""
        import torch

        x = x / 255.0
        return (x - torch.tensor(self.mean).view(1, 3, 1, 1)) / torch.tensor(self.std).view(1, 3, 1, 1)

    # ------------------------------------------------------------------------------- shared pipeline
    def _load(self):
        if self._model is None:
            import torch

            model = self.build()
            self._sha = self.load_weights(model, require_weights(self.spec, self.weights))
            self._dev = ("cuda" if torch.cuda.is_available() else "cpu") if self._device == "auto" else self._device
            self._model = model.eval().to(self._dev)
        return self._model

    def preprocess(self, images: list[np.ndarray]):
        """uint8 RGB → normalised float tensor, resized to the family's fixed input (``input_size``, or the
        configured ``resize``), or thumbnailed to a longer side ≤ ``max_side``, then :meth:`crop` and
        :meth:`normalise`."""
        import cv2
        import torch

        arr = []
        for im in images:
            if self.resize and (im.shape[1], im.shape[0]) != self.resize:
                shrink = self.resize[0] * self.resize[1] < im.shape[0] * im.shape[1]
                interp = {"cubic": cv2.INTER_CUBIC, "linear": cv2.INTER_AREA if shrink else cv2.INTER_LINEAR}
                im = cv2.resize(im, self.resize, interpolation=interp[self.interpolation])
            elif self.max_side and max(im.shape[:2]) > self.max_side:  # thumbnail to the longer side
                f = self.max_side / max(im.shape[:2])
                im = cv2.resize(im, (round(im.shape[1] * f), round(im.shape[0] * f)), interpolation=cv2.INTER_AREA)
            arr.append(self.crop(im))
        return self.normalise(torch.from_numpy(np.stack(arr)).permute(0, 3, 1, 2).float())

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
            self._sha = sha256_of(require_weights(self.spec, self.weights))
            for extra, key in self._extra:
                self._sha += "+" + sha256_of(require_weights(extra, self.centers, key=key))
        fp = {"name": self.name, "dim": self.dim, "resize": self.resize, "weights_sha256": self._sha, "code": 1}
        if self.batch_dependent:
            fp["batch_size"] = self.batch_size   # its descriptors depend on the batch
        if self.half:
            fp["half"] = True
        return fp
