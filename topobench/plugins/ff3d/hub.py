"""FF3D adapters for the models whose code installs from GitHub (not on PyPI): VGGT, π³ / π³-X, MapAnything,
Fast3R, DUSt3R, ZipMap (``reference/ff3d.md`` §3–§8; paper ``tab:geometry_ablation``).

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
architecture is the constructor's own, the preset's documented default (:data:`RANDOM_CONFIG`); the torch
generator is seeded (0) so two random builds are the same network.

ZipMap has no ``from_pretrained`` flow: its model configuration is given in the official demo, and the demo
loads the checkpoint's ``model`` (or ``ema``) state dict with ``strict=False``. Here a checkpoint that leaves
any parameter of the configured network **missing** is refused (a missing head would run on random weights);
keys the network does not have (heads it was trained with but does not build) are dropped and reported (a
warning; ``bench weights verify`` counts them) — or refused with ``--set ff3d.unexpected=error``. They do not
enter the fingerprint: tensors the network does not hold cannot change its output.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import logging
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from topobench.harness.errors import UserError
from topobench.harness.specs import FF3DFailure, FF3DModel, FF3DOutput
from topobench.plugins.ff3d.common import TorchDevice
from topobench.plugins.ff3d.convert import to_query_frame
from topobench.plugins.weights import WeightSpec, require_weights

__all__ = ["HUB_PRESETS", "HubFF3D", "VGGTAdapter", "Pi3Adapter", "MapAnythingAdapter", "Fast3RAdapter",
           "DUSt3RAdapter", "ZipMapAdapter", "ZIPMAP_CONFIG", "RANDOM_CONFIG", "vggt_size", "pi3_size",
           "hub_weight_spec"]

log = logging.getLogger(__name__)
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


def _pip_git(family: str) -> str:
    repo, commit = UPSTREAM_COMMITS[family]
    return f"pip install git+https://github.com/{repo}@{commit}"


def _clone(family: str, then: str) -> str:
    repo, commit = UPSTREAM_COMMITS[family]
    name = repo.split("/")[1]
    return (f"git clone https://github.com/{repo} && git -C {name} checkout {commit} && "
            + then.replace("{dir}", name))


_ZIPMAP_INSTALL = _clone("zipmap", "pip install --no-deps -e {dir} (the code is in this fork; its pyproject pins "
                                   "torch==2.6.0 and a demo stack, so install what its imports report missing by hand)")

#: preset → (adapter class name, Hugging Face repository, licence, install command)
HUB_PRESETS: dict[str, tuple[str, str, str, str]] = {
    "vggt": ("VGGTAdapter", "facebook/VGGT-1B", "non-commercial (VGGT-1B-Commercial: gated)",
             _pip_git("vggt")),
    "pi3": ("Pi3Adapter", "yyfz233/Pi3", "CC BY-NC 4.0", _pip_git("pi3")),
    "pi3x": ("Pi3Adapter", "yyfz233/Pi3X", "CC BY-NC 4.0", _pip_git("pi3")),
    "mapanything": ("MapAnythingAdapter", "facebook/map-anything", "CC BY-NC 4.0 (map-anything-apache: Apache-2.0)",
                    _clone("mapanything", "pip install -e {dir}; offline: TORCH_HOME with "
                           "hub/facebookresearch_dinov2_main (see MapAnythingAdapter)")),
    "fast3r": ("Fast3RAdapter", "jedyang97/Fast3R_ViT_Large_512", "FAIR NC Research License",
               _clone("fast3r", "pip install -e {dir} (editable: its setup.py lists only the top-level package)")),
    "dust3r": ("DUSt3RAdapter", "naver/DUSt3R_ViTLarge_BaseDecoder_512_dpt", "CC BY-NC-SA 4.0",
               _clone("dust3r", "git -C {dir} submodule update --init (croco) and put {dir} on PYTHONPATH")),
    "zipmap": ("ZipMapAdapter", "coast01/ZipMap", "licence not stated (code Apache-2.0)", _ZIPMAP_INSTALL),
    "zipmap-ref": ("ZipMapAdapter", "coast01/ZipMap", "licence not stated (code Apache-2.0)", _ZIPMAP_INSTALL),
}

#: presets whose weights are one checkpoint file, not a ``from_pretrained`` folder (reference §8: ZipMap's main
#: checkpoint has no reference view; ``checkpoint_with_ref_view.pt`` runs with ``affine_invariant`` off)
HUB_FILES: dict[str, str] = {"zipmap": "checkpoint_aff_inv.pt", "zipmap-ref": "checkpoint_with_ref_view.pt"}

#: ZipMap's network configuration as given in the official demo (demo_gradio_zipmap.py at 845c0a2)
ZIPMAP_CONFIG: dict[str, Any] = {
    "img_size": 518, "patch_size": 14, "embed_dim": 1024,
    "enable_camera": True, "enable_local_point": True, "enable_depth": True,
    "ttt_config": {"ttt_mode": True, "params": {"bias": True, "head_dim": 1024, "inter_multi": 2, "base_lr": 0.01,
                                                 "muon_update_steps": 5, "use_gate_fn": True}},
    "other_config": {"use_gradient_checkpointing_local_point": False, "use_gradient_checkpointing_depth": False,
                     "affine_invariant": True},
}

#: random-init constructor arguments where the released architecture is known without its config.json:
#: VGGT-1B is ``VGGT()`` (the official demos load the published ``model.pt`` into it), π³ and π³-X are built as
#: ``Pi3()`` / ``Pi3X(use_multimodal=False)`` before their released checkpoints are loaded (official
#: benchmark_capacity.py); ZipMap from its demo configuration. The others need ``--set ff3d.config=config.json``
#: (the one of their Hugging Face folder).
RANDOM_CONFIG: dict[str, dict[str, Any]] = {
    "vggt": {},   # VGGT(img_size=518, patch_size=14, embed_dim=1024): the demos load model.pt into VGGT()
    "pi3": {}, "pi3x": {"use_multimodal": False},
    "zipmap": ZIPMAP_CONFIG,
    "zipmap-ref": {**ZIPMAP_CONFIG, "other_config": {**ZIPMAP_CONFIG["other_config"], "affine_invariant": False}},
}


def hub_weight_spec(preset: str) -> WeightSpec:
    _, repo, licence, _ = HUB_PRESETS[preset]
    if preset in HUB_FILES:
        name = HUB_FILES[preset]
        return WeightSpec(preset, name, f"https://huggingface.co/{repo}/resolve/main/{name}", licence, hf_repo=repo)
    return WeightSpec(preset, "model.safetensors", f"https://huggingface.co/{repo} (the whole folder)", licence,
                      hf_repo=repo)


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


class HubFF3D(TorchDevice, FF3DModel):
    """Shared machinery: lazy import, local-folder weights, device and autocast, conversion and validation."""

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
        if preset not in HUB_PRESETS:
            raise UserError(f"unknown FF3D preset {preset!r}; presets: {', '.join(HUB_PRESETS)}")
        self.name, self.preset = preset, preset
        _, self.repo, self.licence, self.install = HUB_PRESETS[preset]
        self.spec = hub_weight_spec(preset)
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
        if self.preset not in RANDOM_CONFIG:
            raise UserError(f"{self.preset}: random_init needs the network's configuration: pass --set "
                            f"ff3d.config=config.json (the config.json of https://huggingface.co/{self.repo})")
        return json.loads(json.dumps(RANDOM_CONFIG[self.preset]))   # a deep copy

    def build_random(self, mods: dict[str, Any]):
        """``cls(**config)`` on a seeded torch generator (latency checks only)."""
        import torch

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(0)
            model = mods[self.network](**self.network_config())
        return model.eval().to(self.device)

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


class VGGTAdapter(HubFF3D):
    """VGGT (facebook/VGGT-1B): input (1, S, 3, H, W) in [0, 1] (the aggregator normalises), width 518, height a
    multiple of 14 centre-cropped to ≤ 518; ``pose_enc`` decoded by the package's
    ``pose_encoding_to_extri_intri`` → **w2c** (B, S, 3, 4); the first image is VGGT's world frame. Weights: the
    Hugging Face folder (``from_pretrained``) or, with ``--set ff3d.weights=.../model.pt``, the demos' state dict
    loaded strictly into ``VGGT()``."""

    native = "w2c"
    input_size = (vggt_size(*REFERENCE_IMAGE)[0], vggt_size(*REFERENCE_IMAGE)[2])   # (518, 392)
    network = "VGGT"
    imports = {"VGGT": "vggt.models.vggt:VGGT", "decode": "vggt.utils.pose_enc:pose_encoding_to_extri_intri"}

    def load(self, mods, folder):
        path = require_weights(self.spec, self.weights, section="ff3d")
        if path.suffix == ".pt":
            # the official demos' file: the state dict of VGGT() (huggingface.co/facebook/VGGT-1B model.pt)
            from topobench.plugins.weights import load_strict

            model = mods["VGGT"]()
            self._sha = load_strict(model, path, None)
            return model.eval().to(self.device)
        return mods["VGGT"].from_pretrained(str(folder)).eval().to(self.device)

    def vggt_input(self, images: list[np.ndarray]):
        """(1, S, 3, H, W) in [0, 1]: width 518, height a multiple of 14 centre-cropped to ≤ 518 (VGGT's and
        ZipMap's ``load_and_preprocess_images``, crop mode)."""
        h, w = images[0].shape[:2]
        W, H, Hc = vggt_size(w, h)
        x = self._tensor01(images, (W, H))
        top = (H - Hc) // 2
        return x[:, :, top:top + Hc].to(self.device)[None]

    def predict(self, mods, model, images):
        x = self.vggt_input(images)
        pred = model(x)
        extri, _ = mods["decode"](pred["pose_enc"], x.shape[-2:])
        return extri[0].float().cpu().numpy()


class Pi3Adapter(HubFF3D):
    """π³ / π³-X (yyfz233/Pi3, yyfz233/Pi3X): input (1, N, 3, H, W) in [0, 1] at the largest multiple-of-14 grid
    under 255,000 pixels; ``camera_poses`` (B, N, 4, 4) **c2w**, no reference view (re-anchored); π³-X's
    translations are already scaled by its metric factor."""

    input_size = pi3_size(*REFERENCE_IMAGE)   # (574, 434); was (588, 434), which π³ resized again to (588, 420)

    @property
    def imports(self) -> dict[str, str]:  # type: ignore[override]
        return {"cls": "pi3.models.pi3x:Pi3X" if self.preset == "pi3x" else "pi3.models.pi3:Pi3"}

    def load(self, mods, folder):
        model = mods["cls"].from_pretrained(str(folder)).eval().to(self.device)
        if hasattr(model, "disable_multimodal"):   # π³-X: the optional multimodal branches are not used
            model.disable_multimodal()
        return model

    def predict(self, mods, model, images):
        h, w = images[0].shape[:2]
        x = self._tensor01(images, pi3_size(w, h), "lanczos").to(self.device)[None]
        return model(x)["camera_poses"][0].float().cpu().numpy()


class MapAnythingAdapter(HubFF3D):
    """MapAnything (facebook/map-anything): a list of views (``img`` H × W × 3 in [0, 255],
    ``data_norm_type`` dinov2) through the package's ``preprocess_inputs`` (518 aspect buckets), ``infer``
    with AMP; per view ``camera_poses`` (B, 4, 4) **c2w**, frame of view 0, metric.

    **Offline construction.** MapAnything's image encoder is uniception's DINOv2, which always builds its ViT
    with ``torch.hub.load("facebookresearch/dinov2", …)`` and, unless its ``torch_hub_pretrained`` is false,
    downloads the ViT weights too. Both the published-weights load and ``random_init`` pass
    ``torch_hub_pretrained=false`` in ``encoder_config`` (the checkpoint, or the random init, replaces those
    weights anyway), so no weights are downloaded. The hub *code* must be present: a machine without network
    needs, beforehand, ``$TORCH_HOME/hub/facebookresearch_dinov2_main/`` holding a checkout of
    facebookresearch/dinov2 (its ``hubconf.py`` at the top; verified with b8931f7), and ``TORCH_HOME`` set —
    torch.hub then loads it from that folder after its GitHub check fails. Without it construction fails
    with torch.hub's network error. ``random_init`` needs ``--set ff3d.config=FILE.json`` (the Hugging Face
    folder's ``config.json``, or the package's hydra ``model=mapanything`` composition)."""

    input_size = mapanything_size(*REFERENCE_IMAGE)   # (518, 392)
    network = "MapAnything"
    imports = {"MapAnything": "mapanything.models:MapAnything", "prep": "mapanything.utils.image:preprocess_inputs"}

    @staticmethod
    def offline_encoder(conf: dict[str, Any]) -> dict[str, Any]:
        """``encoder_config`` with ``torch_hub_pretrained`` off (uniception's DINOv2 downloads its weights
        otherwise); other encoders are left as they are."""
        enc = dict(conf.get("encoder_config") or {})
        if enc.get("uses_torch_hub") or enc.get("encoder_str") == "dinov2":
            enc["torch_hub_pretrained"] = False
        return enc

    def network_config(self) -> dict[str, Any]:
        conf = super().network_config()
        if "encoder_config" in conf:
            conf["encoder_config"] = self.offline_encoder(conf)
        return conf

    def load(self, mods, folder):
        cfg_path = Path(folder) / "config.json"
        kwargs: dict[str, Any] = {}
        if cfg_path.is_file():
            conf = json.loads(cfg_path.read_text())
            if "encoder_config" in conf:   # from_pretrained's keyword arguments override the folder's config
                kwargs["encoder_config"] = self.offline_encoder(conf)
        return mods["MapAnything"].from_pretrained(str(folder), **kwargs).eval().to(self.device)

    def predict(self, mods, model, images):
        import torch

        views = mods["prep"]([{"img": torch.from_numpy(np.ascontiguousarray(im)), "data_norm_type": ["dinov2"]}
                              for im in images])
        amp = self.dtype != "float32"
        preds = model.infer(views, memory_efficient_inference=False, use_amp=amp,
                            amp_dtype="bf16" if self.dtype == "bfloat16" else ("fp16" if amp else "fp32"),
                            apply_mask=True, mask_edges=True)
        return np.stack([np.asarray(p["camera_poses"][0].float().cpu()) for p in preds])


def _write_pngs(images: list[np.ndarray], directory: Path) -> list[str]:
    """The DUSt3R-family loaders read files: lossless PNGs named in order (their folder sort keeps it)."""
    import cv2

    paths = []
    for i, im in enumerate(images):
        p = directory / f"{i:04d}.png"
        cv2.imwrite(str(p), cv2.cvtColor(im, cv2.COLOR_RGB2BGR))
        paths.append(str(p))
    return paths


class Fast3RAdapter(HubFF3D):
    """Fast3R (jedyang97/Fast3R_ViT_Large_512): the vendored DUSt3R loader (long side 512, multiples of 16,
    [−1, 1]), ``inference`` on all views, camera poses by PnP on the global pointmap
    (``estimate_camera_poses``, focal from view 0's global head) → a list of **c2w** (4, 4), view 0's frame.
    A failed PnP comes back as the exact identity: that view is invalid."""

    identity_is_failure = True
    input_size = dust3r_size(*REFERENCE_IMAGE)   # (512, 384)
    network = "Fast3R"
    imports = {"Fast3R": "fast3r.models.fast3r:Fast3R",
               "Module": "fast3r.models.multiview_dust3r_module:MultiViewDUSt3RLitModule",
               "inference": "fast3r.dust3r.inference_multiview:inference",
               "load_images": "fast3r.dust3r.utils.image:load_images"}

    def load(self, mods, folder):
        model = mods["Fast3R"].from_pretrained(str(folder)).to(self.device)
        mods["Module"].load_for_inference(model)
        return model.eval()

    def build_random(self, mods):
        model = super().build_random(mods)
        mods["Module"].load_for_inference(model)
        return model.eval()

    def autocast(self):
        return contextlib.nullcontext()   # upstream's inference opens its own autocast from ``precision``

    def precision(self):
        """Upstream's ``inference(..., dtype)`` is a Lightning precision: only the string ``"32"`` disables its
        autocast (``torch.float32`` leaves it on at the device's default dtype, which fails in
        ``ManyAR_PatchEmbed``); bf16/fp16 map to "bf16-mixed" / "16-mixed"."""
        return {"float32": "32", "bfloat16": "bf16-mixed", "float16": "16-mixed"}[self.dtype]

    def predict(self, mods, model, images):
        import torch

        with tempfile.TemporaryDirectory() as tmp:
            views = mods["load_images"](_write_pngs(images, Path(tmp)), size=512, verbose=False)
        for i, v in enumerate(views):
            # Fast3R's forward prints view_name(view) (dataset/label/instance) when encoding takes over 20 s
            v.setdefault("dataset", "topobench")
            v.setdefault("label", "query" if i == 0 else "reference")
            v.setdefault("instance", str(i))
        # upstream reads device.type; without profiling=True it returns the output dict alone
        out = mods["inference"](views, model, torch.device(self.device), dtype=self.precision(), verbose=False,
                                profiling=False)
        if isinstance(out, tuple):
            out = out[0]
        poses, _ = mods["Module"].estimate_camera_poses(out["preds"], niter_PnP=100,
                                                        focal_length_estimation_method="first_view_from_global_head")
        return np.stack([np.asarray(p, np.float64) for p in poses[0]])


class DUSt3RAdapter(HubFF3D):
    """DUSt3R (naver/DUSt3R_ViTLarge_BaseDecoder_512_dpt): ``load_images(size=512)``, the complete symmetrised
    pair graph (90 pairs for 10 views), pairwise ``inference``, then global alignment (PointCloudOptimizer,
    MST init, 300 iterations, cosine schedule, lr 0.01); ``get_im_poses()`` (N, 4, 4) **c2w** in an arbitrary
    frame and scale (re-anchored). The optimisation runs in fp32."""

    input_size = dust3r_size(*REFERENCE_IMAGE)   # (512, 384)
    inference_mode = False
    network = "Model"
    imports = {"Model": "dust3r.model:AsymmetricCroCo3DStereo", "load_images": "dust3r.utils.image:load_images",
               "make_pairs": "dust3r.image_pairs:make_pairs", "inference": "dust3r.inference:inference",
               "global_aligner": "dust3r.cloud_opt:global_aligner", "Mode": "dust3r.cloud_opt:GlobalAlignerMode"}

    def autocast(self):
        return contextlib.nullcontext()

    def load(self, mods, folder):
        return mods["Model"].from_pretrained(str(folder)).eval().to(self.device)

    def predict(self, mods, model, images):
        import torch

        with tempfile.TemporaryDirectory() as tmp:
            views = mods["load_images"](_write_pngs(images, Path(tmp)), size=512, verbose=False)
        pairs = mods["make_pairs"](views, scene_graph="complete", prefilter=None, symmetrize=True)
        with torch.no_grad():
            out = mods["inference"](pairs, model, self.device, batch_size=1, verbose=False)
        with torch.enable_grad():
            scene = mods["global_aligner"](out, device=self.device, mode=mods["Mode"].PointCloudOptimizer,
                                           verbose=False)
            scene.compute_global_alignment(init="mst", niter=300, schedule="cosine", lr=0.01)
        return scene.get_im_poses().detach().float().cpu().numpy()


class ZipMapAdapter(VGGTAdapter):
    """ZipMap (coast01/ZipMap; reference §8): ``ZipMap(**ZIPMAP_CONFIG)`` (``affine_invariant`` off for
    ``zipmap-ref``), the checkpoint's ``model`` state dict (``ema`` with ``--set ff3d.ema=true``), VGGT-style
    input (1, S, 3, H, W) in [0, 1] at width 518; ``pose_enc`` → the package's ``pose_encoding_to_extri_intri``
    → **w2c** (B, S, 3, 4); no reference view in the main checkpoint (re-anchored on the query, as the demo's
    ``align_first_view``). Its test-time-training layers are ``torch.compile``d: ``compile`` "auto" compiles on
    CUDA only (the first calls are slow; ``bench perf ff3d`` discards a warm-up call) and runs them eagerly on
    CPU; "on" / "off" force it. ``--set ff3d.config=FILE.json`` replaces the demo configuration (for the real
    build too, e.g. a later checkpoint's)."""

    network = "ZipMap"
    imports = {"ZipMap": "zipmap.models.ZipMap:ZipMap", "decode": "zipmap.utils.pose_enc:pose_encoding_to_extri_intri"}
    default_conf: dict[str, Any] = {**HubFF3D.default_conf, "ema": False, "compile": "auto", "unexpected": "warn"}

    def __init__(self, preset: str, ema: bool = False, compile: str = "auto", unexpected: str = "warn",
                 **conf: Any) -> None:
        if compile not in ("auto", "on", "off"):
            raise UserError(f"{preset}: ff3d.compile is auto, on or off, not {compile!r}")
        if unexpected not in ("warn", "error"):
            raise UserError(f"{preset}: ff3d.unexpected is warn or error, not {unexpected!r}")
        self.ema, self.compile, self.unexpected = bool(ema), compile, unexpected
        self.dropped: list[str] = []
        super().__init__(preset, **conf)

    def load(self, mods, folder):
        from topobench.plugins.weights import load_strict, read_state

        path = require_weights(self.spec, self.weights, section="ff3d")
        model = mods["ZipMap"](**self.network_config())
        raw = read_state(path)
        pick = "ema" if self.ema else "model"
        if self.ema and not (isinstance(raw, dict) and isinstance(raw.get("ema"), dict)):
            raise UserError(f"{path}: ff3d.ema=true but the checkpoint has no 'ema' state dict")
        state = raw[pick] if isinstance(raw, dict) and isinstance(raw.get(pick), dict) else raw
        self.dropped = []
        self._sha = load_strict(model, path, self.spec, state=state,
                                drop_unexpected=None if self.unexpected == "error" else self.dropped)
        if self.dropped:
            log.warning("%s: %d checkpoint tensors the configured network does not have were ignored (e.g. %s)",
                        self.preset, len(self.dropped), ", ".join(self.dropped[:3]))
        return model.eval().to(self.device)

    def compiling(self) -> bool:
        return self.compile == "on" or (self.compile == "auto" and self.device.startswith("cuda"))

    def predict(self, mods, model, images):
        import torch

        eager = contextlib.nullcontext() if self.compiling() else torch.compiler.set_stance("force_eager")
        with eager:
            return super().predict(mods, model, images)

    @property
    def fingerprint(self) -> dict[str, Any]:
        out = super().fingerprint
        if not self.random_init:
            out.update(ema=self.ema, config=self.network_config())
        return out


def create(preset: str, **conf: Any) -> HubFF3D:
    """The registry factory: ``preset`` picks the adapter class."""
    if preset not in HUB_PRESETS:
        raise UserError(f"unknown FF3D preset {preset!r}; presets: {', '.join(HUB_PRESETS)}")
    return globals()[HUB_PRESETS[preset][0]](preset, **conf)


create.default_conf = HubFF3D.default_conf   # type: ignore[attr-defined]  # the registry reads it (hloc-style)

#: the top-level module each preset's package provides (status probes look for it without importing)
PACKAGE_OF = {"vggt": "vggt", "pi3": "pi3", "pi3x": "pi3", "mapanything": "mapanything", "fast3r": "fast3r",
              "dust3r": "dust3r", "zipmap": "zipmap", "zipmap-ref": "zipmap"}
