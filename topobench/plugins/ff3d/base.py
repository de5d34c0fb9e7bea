"""What the FF3D adapters of the models whose code installs from GitHub (not on PyPI) share — VGGT, π³ / π³-X,
MapAnything, Fast3R, DUSt3R, ZipMap (``reference/ff3d.md`` §3–§8; paper ``tab:geometry_ablation``): the base
class :class:`HubFF3D`, the install hints pinned to the verified upstream commits, the weights of a Hugging
Face preset, the families' sizing rules and PIL resampling. One module per family (``vggt``, ``pi3``,
``mapanything``, ``fast3r``, ``dust3r``, ``zipmap``) holds its adapter class and its ``PRESETS``;
``topobench.plugins.ff3d.catalog`` indexes them.

Each adapter imports its package lazily (a missing package is one clear error naming the install command),
loads the model with the package's own ``from_pretrained`` from a **local** Hugging Face folder (found as for
descriptors: ``--set ff3d.weights=DIR``, ``$TOPOBENCH_WEIGHTS/<preset>/``, or the HF cache — nothing is
downloaded), applies the model's documented preprocessing, makes one call with all views (B = 1), converts the
native pose (w2c for VGGT; c2w for the others) to camera-to-world OpenCV, re-anchors on the query and validates
(Fast3R's exact-identity marker for a failed PnP is a failure). Autocast bf16 (fp16 where bf16 is unsupported)
on CUDA; fp32 on CPU.

These adapters follow the packages' documented APIs; without the packages and weights (not installable here)
they are tested against stand-in modules that return analytic poses in each native convention, so the
conversion and re-anchoring are checked, not the networks.

``random_init=True`` builds a network without weights, for latency only (``bench perf ff3d``, gpu_check.sh:
latency does not depend on weight values; the poses are meaningless and the fingerprint says so). The network
is ``cls(**config)`` with ``config`` read from ``--set ff3d.config=FILE.json`` (e.g. the Hugging Face folder's
``config.json``, which is what ``from_pretrained`` passes to the constructor) or, where the released
architecture is the constructor's own, the preset's documented default (``FF3DPreset.random_config``); the
torch generator is seeded (0) so two random builds are the same network.
"""

from __future__ import annotations

import contextlib
import importlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from topobench.harness.errors import UserError
from topobench.harness.specs import FF3DFailure, FF3DModel, FF3DOutput
from topobench.plugins.ff3d.common import FF3DPreset, TorchDevice
from topobench.plugins.ff3d.convert import to_query_frame
from topobench.plugins.weights import WeightSpec, require_weights

__all__ = ["HubFF3D", "UPSTREAM_COMMITS", "pip_git", "clone", "hub_preset", "vggt_size", "dust3r_size",
           "pi3_size", "mapanything_size", "MAPANYTHING_518", "REFERENCE_IMAGE", "pil_resize", "write_pngs"]

#: the upstream commit each family was verified against (README "Verified against upstream";
#: scripts/verify_upstream/); the install hints check out exactly these
UPSTREAM_COMMITS: dict[str, tuple[str, str]] = {
    "vggt": ("facebookresearch/vggt", "44b3afbd1869d8bde4894dd8ea1e293112dd5eba"),
    "pi3": ("yyfz/Pi3", "9fa3ddb3f8d53041f8b2738df404f62223bbaa7b"),
    "mapanything": ("facebookresearch/map-anything", "f7ebafb4d8349776705aaa686cf928988d1bd7f4"),
    "fast3r": ("facebookresearch/fast3r", "33104d4b5b8df43795ecded236194958bbdac572"),
    "dust3r": ("naver/dust3r", "4c24a6ebf04809f2cfe59915e51779c8984aaa40"),   # croco submodule d7de070
    "zipmap": ("TooCoolLa/ZipMap", "774349a43417a5e7421639fc7e0f4f78e367fe77"),
}


def pip_git(family: str) -> str:
    """``pip install git+https://github.com/<repo>@<verified commit>``."""
    repo, commit = UPSTREAM_COMMITS[family]
    return f"pip install git+https://github.com/{repo}@{commit}"


def clone(family: str, then: str) -> str:
    """A clone checked out at the verified commit, then ``then`` (``{dir}``: the clone's folder)."""
    repo, commit = UPSTREAM_COMMITS[family]
    name = repo.split("/")[1]
    return (f"git clone https://github.com/{repo} && git -C {name} checkout {commit} && "
            + then.replace("{dir}", name))


def hub_preset(name: str, repo: str, licence: str, install: str, package: str, *, file: str | None = None,
               random_config: Mapping[str, Any] | None = None, network: str | None = None) -> FF3DPreset:
    """A preset published on Hugging Face: the whole folder (``from_pretrained``; ``model.safetensors`` is what
    is looked for) or, with ``file``, one checkpoint file (a direct, fetchable URL)."""
    if file:
        spec = WeightSpec(name, file, f"https://huggingface.co/{repo}/resolve/main/{file}", licence, hf_repo=repo)
    else:
        spec = WeightSpec(name, "model.safetensors", f"https://huggingface.co/{repo} (the whole folder)", licence,
                          hf_repo=repo)
    return FF3DPreset(name, repo, licence, spec, install, package, random_config, network)


def vggt_size(width: int, height: int, target: int = 518) -> tuple[int, int, int]:
    """VGGT ``load_and_preprocess_images(mode="crop")``: width → 518, height scaled and rounded to a multiple of
    14, then centre-cropped to 518 if taller. Returns (resized W, resized H, cropped H)."""
    h = round(height * (target / width) / 14) * 14
    return target, max(14, h), min(max(14, h), target)


def dust3r_size(width: int, height: int, size: int = 512) -> tuple[int, int]:
    """DUSt3R's and Fast3R's ``load_images(size=512)``: the long side scaled to ``size``, then centre-cropped to
    multiples of 16 (``2·((2·c)//16)·8`` per side, c the integer centre). Returns (W, H)."""
    s = size / max(width, height)
    w, h = round(width * s), round(height * s)
    return ((2 * (w // 2)) // 16) * 16, ((2 * (h // 2)) // 16) * 16


#: MapAnything's ``preprocess_inputs`` ("fixed_mapping", resolution set 518): aspect ratio → (W, H) buckets
MAPANYTHING_518: dict[float, tuple[int, int]] = {
    1.000: (518, 518), 1.321: (518, 392), 1.542: (518, 336), 1.762: (518, 294), 2.056: (518, 252),
    3.083: (518, 168), 0.757: (392, 518), 0.649: (336, 518), 0.567: (294, 518), 0.486: (252, 518)}


def mapanything_size(width: int, height: int) -> tuple[int, int]:
    """The 518-set bucket whose aspect ratio is nearest ``width / height`` (MapAnything's default resize)."""
    return MAPANYTHING_518[min(MAPANYTHING_518, key=lambda a: abs(a - width / height))]


#: the aspect every dataset adapter's camera has (4:3; e.g. the synthetic world's 320 × 240): each family's
#: ``input_size`` is its own sizing rule applied to it, so the images ``ours`` stores at that size pass the
#: adapter's preprocessing unchanged (a fixed point of the rule)
REFERENCE_IMAGE = (640, 480)


def pi3_size(width: int, height: int, pixel_limit: int = 255_000) -> tuple[int, int]:
    """π³'s loader: the first image's aspect ratio under ``pixel_limit`` pixels, both sides multiples of 14
    (the largest such grid, shrinking the side that overshoots the aspect ratio)."""
    s = (pixel_limit / (width * height)) ** 0.5
    wt, ht = width * s, height * s
    k, m = max(1, round(wt / 14)), max(1, round(ht / 14))
    while (k * 14) * (m * 14) > pixel_limit:
        if k / m > wt / ht:
            k -= 1
        else:
            m -= 1
    return max(1, k) * 14, max(1, m) * 14


def pil_resize(image: np.ndarray, size: tuple[int, int], resample: str = "bicubic") -> np.ndarray:
    """uint8 RGB resized to ``size`` (W, H) with PIL (``"bicubic"`` or ``"lanczos"``), as the upstream loaders."""
    from PIL import Image

    filt = {"bicubic": Image.Resampling.BICUBIC, "lanczos": Image.Resampling.LANCZOS}[resample]
    return np.asarray(Image.fromarray(np.ascontiguousarray(image)).resize(tuple(int(v) for v in size), filt))


def write_pngs(images: list[np.ndarray], directory: Path) -> list[str]:
    """The DUSt3R-family loaders read files: lossless PNGs named in order (their folder sort keeps it)."""
    import cv2

    paths = []
    for i, im in enumerate(images):
        p = directory / f"{i:04d}.png"
        cv2.imwrite(str(p), cv2.cvtColor(im, cv2.COLOR_RGB2BGR))
        paths.append(str(p))
    return paths


class HubFF3D(TorchDevice, FF3DModel):
    """Shared machinery: lazy import, local-folder weights, device and autocast, conversion and validation.

    A family subclasses it, lists its :attr:`presets`, names what it :attr:`imports` and implements
    :meth:`load` and :meth:`predict` (and sets :attr:`native`, :attr:`input_size`, …)."""

    #: the family's presets (its module's ``PRESETS``)
    presets: ClassVar[Mapping[str, FF3DPreset]] = {}
    native = "c2w"
    identity_is_failure = False
    #: run the call under ``torch.inference_mode`` (DUSt3R: no — its global alignment optimises with autograd)
    inference_mode = True
    default_conf: dict[str, Any] = {"preset": "", "weights": None, "device": "auto", "half": True, "min_views": 3,
                                    "random_init": False, "config": None}
    #: the class built for ``random_init`` (a key of :attr:`imports`)
    network = "cls"

    def __init__(self, preset: str, weights: str | None = None, device: str = "auto", half: bool = True,
                 min_views: int = 3, random_init: bool = False, config: str | None = None) -> None:
        if preset not in self.presets:
            raise UserError(f"unknown FF3D preset {preset!r}; presets: {', '.join(self.presets)}")
        self.name, self.preset = preset, preset
        self.info = self.presets[preset]
        self.repo, self.licence, self.install = self.info.repo, self.info.licence, self.info.install
        self.spec = self.info.weights
        self.weights, self._device, self.half, self.min_views = weights, device, bool(half), int(min_views)
        self.random_init, self.config = bool(random_init), config
        self._model = None
        self._sha: str | None = None
        self.modules()   # a missing package fails here, before any work
        if self.random_init:
            self.network_config()   # a random build without a known configuration fails here too
        else:
            require_weights(self.spec, weights, section="ff3d")

    # -------------------------------------------------------------------------------- plumbing
    #: modules the adapter needs (name → import path)
    imports: dict[str, str] = {}

    def modules(self) -> dict[str, Any]:
        if getattr(self, "_mods", None) is not None:
            return self._mods
        out = {}
        for key, path in self.imports.items():
            mod, _, attr = path.partition(":")
            try:
                m = importlib.import_module(mod)
                out[key] = getattr(m, attr) if attr else m
            except (ImportError, AttributeError) as exc:
                raise UserError(f"{self.preset} needs its package ({path}: {exc}); install it with: "
                                f"{self.install}") from None
        self._mods = out
        return out

    def folder(self) -> Path:
        return require_weights(self.spec, self.weights, section="ff3d").parent

    def model(self):
        if self._model is None:
            self._model = (self.build_random(self.modules()) if self.random_init else
                           self.load(self.modules(), self.folder()))
        return self._model

    def network_config(self) -> dict[str, Any]:
        """The constructor arguments of a random build: ``ff3d.config`` (a JSON file) or the preset's default."""
        if self.config:
            path = Path(self.config).expanduser()
            try:
                conf = json.loads(path.read_text())
            except (OSError, ValueError) as exc:
                raise UserError(f"{self.preset}: cannot read ff3d.config {path}: {exc}") from None
            if not isinstance(conf, dict):
                raise UserError(f"{self.preset}: ff3d.config {path} holds a {type(conf).__name__}, not an object")
            return conf
        if self.info.random_config is None:
            raise UserError(f"{self.preset}: random_init needs the network's configuration: pass --set "
                            f"ff3d.config=config.json (the config.json of https://huggingface.co/{self.repo})")
        return json.loads(json.dumps(self.info.random_config))   # a deep copy

    def build_random(self, mods: dict[str, Any]):
        """``cls(**config)`` on a seeded torch generator (latency checks only)."""
        import torch

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(0)
            model = mods[self.network](**self.network_config())
        return model.eval().to(self.device)

    @classmethod
    def verify_weights(cls, path: Path, spec: WeightSpec, conf: Mapping[str, Any]) -> str | None:
        """``bench weights verify``'s load check (``topobench.harness.commands.weights_admin``): a folder loaded by its
        package's ``from_pretrained`` is checked at first use, not here."""
        return "not checked here: its package's from_pretrained loads the folder at first use"

    # ------------------------------------------------------------------------------- per model
    def load(self, mods: dict[str, Any], folder: Path):
        raise NotImplementedError

    def predict(self, mods: dict[str, Any], model, images: list[np.ndarray]) -> np.ndarray:
        """The native (N, 4, 4) or (N, 3, 4) poses of one call."""
        raise NotImplementedError

    def infer(self, images: list[np.ndarray], intrinsics: np.ndarray | None = None) -> FF3DOutput:
        import torch

        if len(images) < self.min_views:
            raise FF3DFailure(f"{self.preset} needs at least {self.min_views} images, got {len(images)}")
        if len({im.shape for im in images}) != 1:
            raise FF3DFailure(f"{self.preset} needs images of one size, got {sorted({im.shape for im in images})}")
        model = self.model()
        mode = torch.inference_mode() if self.inference_mode else contextlib.nullcontext()
        with mode, self.autocast():
            native = np.asarray(self.predict(self.modules(), model, list(images)), np.float64)
        T = to_query_frame(native, self.native, min_views=self.min_views,
                           identity_is_failure=self.identity_is_failure, model=self.preset)
        return FF3DOutput(T, np.isfinite(T[:, 0, 0]).astype(np.float64))

    @property
    def fingerprint(self) -> dict[str, Any]:
        if self.random_init:
            return {"name": self.preset, "input_size": list(self.input_size), "weights_sha256": "random-init",
                    "config": self.network_config(), "code": 1}
        if self._sha is None:
            from topobench.plugins.weights import sha256_of

            self._sha = sha256_of(require_weights(self.spec, self.weights, section="ff3d"))
        return {"name": self.preset, "input_size": list(self.input_size), "weights_sha256": self._sha, "code": 1}

    @staticmethod
    def _tensor01(images: list[np.ndarray], size: tuple[int, int], resample: str = "bicubic"):
        """uint8 RGB → (N, 3, H, W) float in [0, 1] at ``size`` (W, H), resampled with PIL's ``resample`` filter
        ("bicubic": VGGT's and ZipMap's loaders; "lanczos": π³'s) — the upstream loaders' own resampler: cv2's
        cubic / Lanczos-4 (used before) differed from them by up to 20 grey levels (mean 0.4–0.7) upscaling
        320 × 240 views and up to ~110 (mean ~3) downscaling 1280 × 960 ones, as they do not low-pass
        (scripts/verify_upstream/resampling.py); with PIL the adapter's input equals the loader's exactly."""
        import torch

        arr = [im if (im.shape[1], im.shape[0]) == size else pil_resize(im, size, resample) for im in images]
        return torch.from_numpy(np.stack(arr)).permute(0, 3, 1, 2).float() / 255.0


